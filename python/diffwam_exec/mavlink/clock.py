"""Clocks: the executor's and the simulated vehicle's notion of time, injectable.

``MonotonicClock`` reads ``time.monotonic()`` (CLOCK_MONOTONIC: one clock for every process on
the machine), optionally run ``speedup`` times faster than real time from ``epoch_s``, so that
two processes given the same epoch and speedup agree on the time without talking.
``sleep_until`` sleeps, then spins the last ``spin_s`` (wall) seconds: a plain sleep wakes 0.1 to
0.5 ms late on a loaded machine (timer slack), the spin brings that to tens of microseconds.
"""

from __future__ import annotations

import math
import time
from typing import Protocol, runtime_checkable

from diffwam_exec.errors import InvalidArgumentError

DEFAULT_SPIN_S = 0.0005
"""Wall seconds ``sleep_until`` spins instead of sleeping before its deadline."""


@runtime_checkable
class Clock(Protocol):
    def now_s(self) -> float:
        """Seconds on this clock."""

    def sleep_until(self, t_s: float) -> None:
        """Return at (or just after) clock time ``t_s``; at once if it has passed."""

    def spin_until(self, t_s: float) -> None:
        """As ``sleep_until``, without ever sleeping: busy-waits, keeping the CPU (and its
        caches) with this thread."""


class MonotonicClock:
    """Clock time = (monotonic() - ``epoch_s``) x ``speedup``. ``epoch_s`` defaults to now, so the
    clock starts at 0."""

    def __init__(self, speedup: float = 1.0, epoch_s: float | None = None, spin_s: float = DEFAULT_SPIN_S) -> None:
        if not (isinstance(speedup, (int, float)) and math.isfinite(speedup) and speedup > 0.0):
            raise InvalidArgumentError(f"speedup must be a finite number > 0, got {speedup!r}")
        if not (math.isfinite(spin_s) and spin_s >= 0.0):
            raise InvalidArgumentError(f"spin_s must be finite and >= 0, got {spin_s!r}")
        self.speedup = float(speedup)
        self.epoch_s = time.monotonic() if epoch_s is None else float(epoch_s)
        self.spin_s = float(spin_s)

    def now_s(self) -> float:
        return (time.monotonic() - self.epoch_s) * self.speedup

    def wall_s(self, t_s: float) -> float:
        """The monotonic() reading at which this clock reads ``t_s``."""
        return self.epoch_s + t_s / self.speedup

    def from_monotonic_s(self, monotonic_s: float) -> float:
        """This clock's reading at the monotonic() reading ``monotonic_s`` (``wall_s``'s inverse):
        how a CLOCK_MONOTONIC timestamp, such as a V4L2 buffer's, maps onto the clock."""
        return (monotonic_s - self.epoch_s) * self.speedup

    def sleep_until(self, t_s: float) -> None:
        deadline = self.wall_s(t_s)
        remaining = deadline - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        self.spin_until(t_s)

    def spin_until(self, t_s: float) -> None:
        deadline = self.wall_s(t_s)
        while time.monotonic() < deadline:
            pass
