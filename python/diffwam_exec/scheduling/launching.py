"""How many requests the scheduler keeps in flight, and when the next may launch: k, fixed or
chosen from L̂ and the proposal horizon (``requests_in_flight``), launches spaced evenly by L̂ / k
(``spacing_s``), and the deadline a launch is admitted against while others are in flight
(``expected_deadline``). Pure functions of what the scheduler knows; times in seconds."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from diffwam_exec.errors import InvalidArgumentError

AUTO = "auto"
AUTO_MAX_IN_FLIGHT = 4
"""The most requests ``auto`` keeps in flight: 4 cover the paper's pipelines up to 3.8 s with
5 s proposals (docs/BENCHMARKS.md); beyond, a server with that many slots is rare."""
MAX_IN_FLIGHT = 8
AUTO_ROOM_SHARE = 0.75
"""The share of the room H - L̂ - M - R that "auto" spaces its launches within: the rest absorbs a
frame's wait, a margin that grows and the planner, which otherwise push a launch just past its
budget, and every later one with it (docs/BENCHMARKS.md)."""


def checked_max_in_flight(value, name: str = "max_in_flight") -> int | str:
    """``value`` if it is an integer in 1..MAX_IN_FLIGHT (or "auto" for ``max_in_flight``), else
    a clear error naming ``name``."""
    if value == AUTO and name == "max_in_flight":
        return AUTO
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 1 <= value <= MAX_IN_FLIGHT:
        allowed = f"an integer in 1..{MAX_IN_FLIGHT}" + (' or "auto"' if name == "max_in_flight" else "")
        raise InvalidArgumentError(f"{name} must be {allowed}, got {value!r}")
    return int(value)


def source_workers(max_in_flight: int | str) -> int:
    """How many source processes serve ``max_in_flight``: one per request that may be in flight."""
    return AUTO_MAX_IN_FLIGHT if max_in_flight == AUTO else int(max_in_flight)


def requests_in_flight(configured: int | str, L_hat_s: float, margin_s: float, reserve_s: float,
                       horizon_s: float, tick_s: float) -> int:
    """k: ``configured``, or for "auto" the fewest requests in flight whose launches, spaced by
    L̂ / k, capture often enough that each proposal is ready before the one flown runs out:

        L̂ / k <= s (H - L̂ - M - R - tick),   k = ceil(L̂ / (s (H - L̂ - M - R - tick)))

    with H (``horizon_s``) what a proposal covers after its capture, R the reserve and s
    ``AUTO_ROOM_SHARE``. At most
    ``AUTO_MAX_IN_FLIGHT``; 1 where H - L̂ - M - R - tick <= 0: a proposal has then run out before
    it can be activated, and no number of requests in flight changes that."""
    if configured != AUTO:
        return int(configured)
    room_s = horizon_s - L_hat_s - margin_s - reserve_s - tick_s
    if room_s <= 0.0:
        return 1
    return int(min(AUTO_MAX_IN_FLIGHT, max(1, math.ceil(L_hat_s / (AUTO_ROOM_SHARE * room_s) - 1e-9))))


def spacing_s(L_hat_s: float, k: int) -> float:
    """The least time between two launches while a request is in flight: L̂ / k, so that k
    requests in flight return evenly spaced results, one every L̂ / k. (A launch driven by the
    handoff it must meet would launch as late as it can and make updates as rare as the horizon
    allows; docs/BENCHMARKS.md compares the update intervals.)"""
    return L_hat_s / k


@dataclass(frozen=True)
class Deadline:
    """What a launch is admitted against: ``expiry_s`` e, ``reserve_s`` R (e - R the deadline)
    and the ``rule`` that found R (``requests.RESERVE`` or ``requests.TERMINAL_TAIL``)."""

    expiry_s: float
    reserve_s: float
    rule: str


def expected_deadline(committed: Deadline, newest_capture_s: float | None, newest_plan: Deadline | None,
                      horizon_s: float) -> Deadline:
    """The deadline of the plan a request launched now is expected to be planned against: the
    committed plan's with nothing in flight (``newest_capture_s`` None); else that of the newest
    capture in flight, its own plan's when it is planned already (``newest_plan``), or its capture
    plus the horizon with the committed plan's reserve rule. Never earlier than the committed one."""
    if newest_capture_s is None:
        return committed
    expected = newest_plan or Deadline(newest_capture_s + horizon_s, committed.reserve_s, committed.rule)
    if expected.expiry_s - expected.reserve_s < committed.expiry_s - committed.reserve_s:
        return committed
    return expected
