#!/usr/bin/env python3
"""Soak: an hour of simulated flight through the executor core, with faults, checked throughout.

``MissionFlight`` (the ``MissionExecutor`` on a simulated clock, a vehicle that flies the
committed reference exactly) flies an endless mission of repeating stage cycles (approach, pass,
forward, lateral, s-shape, orbit, rotate, forward turn, land, climb; see ``mission_cycle``) for
``--duration`` seconds of simulated time (tick 0.02 s) while

* the proposal source (``FaultInjectingSource``) answers with a random latency trace (regimes
  of a lognormal around 1.1 s with a Pareto tail and occasional 2-4 s answers, ``REGIMES``) and
  injected faults (``FaultRates``): exceptions raised by the source, a return value that is
  not a ``ProposalResult``, failed results, timeouts (``STATUS_TIMEOUT``), hangs (answers after
  the scheduler's 5 s request timeout) and source outages of 5-45 s (``OutageRates``), all on
  model-like proposals (``Imperfections.model_like``);
* the telemetry drops out now and then (``DropoutRates``: the shell declares the estimate lost,
  the executor brakes and launches nothing until it is restored 0.5-3 s later);
* every event goes to an MCAP flight record (``McapRecorder``), counted and hashed per channel
  on the way in (``CountingRecorder``).

Checks (any failure makes the exit status 1):

* the flight ran to the end without an exception (the executor raises when the committed plan
  does not cover the present; the soak also checks it after every tick), the mission never
  completed (it is meant to be endless) and kept progressing (no stage active > 600 s);
* ordering: for every accepted request t_capture <= t_launch <= t_ready <= t_handoff <=
  t_activated < t_handoff + tick and t_handoff <= t_expiry - reserve; every request launched
  ends in exactly one outcome; every injected fault ends as that failure;
* no superseded activation: each handoff plan is committed directly on top of the plan its
  request was planned against, at its activation, for the stage active then;
* continuity: consecutive setpoints differ by at most limits x tick (x 1.01) in position,
  velocity and yaw, and stay within the velocity, acceleration and yaw-rate limits;
* no lost records: the record read back (``read_record``) holds exactly the events written,
  channel by channel (count and a BLAKE2 digest of log time and JSON), with its footer, in
  time order;
* at least 700 handoffs (accepted requests) per simulated hour;
* memory flat: the process RSS, sampled every simulated minute, grows by less than
  ``--rss-slope-limit`` MB per simulated 10 minutes over the second half of the run.

``MissionFlight.log.setpoints`` (one sample per tick, ~0.7 kB each, kept for the tests' plots)
is replaced by a ``SetpointMonitor`` that checks each setpoint against the previous one and
keeps only the last 5 s, so the RSS reflects the executor, the recorder and the source, not
that log. The executor itself keeps one ``RequestRecord`` and one ``Condition`` per request
(``scheduler.records``, ``executor.conditions``), about 1.1 kB per request: that growth is in
the curve, and ``rss.csv`` lists both counts beside the RSS.

    DIFFWAM_CORE_LIBRARY=build PYTHONPATH=python .venv/bin/python tools/soak.py --duration 3600 --seed 0

writes ``rss.csv``, ``rss.png`` and ``summary.json`` into ``--out`` (default runs/soak-seed<N>,
relative to the working directory), prints a summary table and exits 0 if every check passed.
``--record PATH`` keeps the MCAP record (otherwise a temporary file, removed).
"""

from __future__ import annotations

import argparse
import collections
import hashlib
from array import array
import json
import math
import os
import re
import resource
import sys
import tempfile
import time
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from diffwam_exec.errors import OutOfRangeError
from diffwam_exec.record.flight_record import FlightRecord, McapRecorder, read_record
from diffwam_exec.scheduling.latency import BACKBONE
from diffwam_exec.planning.limits import MotionLimits
from diffwam_exec.mission.manager import ScriptedStageSource, Stage
from diffwam_exec.sim.mission_flight import MissionFlight
from diffwam_exec.record.recorder import CHANNELS, LAUNCH, PLAN, REQUEST, STAGE, Recorder, to_json_compatible
from diffwam_exec.scheduling.scheduler import ACCEPTED, MISSED_HANDOFF, REJECTED, SUPERSEDED, UNFINISHED, SchedulerConfig
from diffwam_exec.sources import (
    SOURCE_STAGES,
    STATUS_FAILED,
    STATUS_OK,
    STATUS_TIMEOUT,
    Condition,
    Imperfections,
    LatencyDistribution,
    ProposalResult,
    ProposalSource,
    ScriptedSource,
    inference_critical_path_s,
)
from diffwam_exec.planning.trajectory import ReferenceSample

TICK_S = 0.02
"""Control tick (s)."""
RSS_PERIOD_S = 60.0
"""RSS sampling period in simulated seconds."""
HANDOFFS_PER_HOUR = 700
"""Required accepted requests per simulated hour (scaled for shorter runs)."""
RSS_SLOPE_LIMIT_MB_PER_10_MIN = 1.0
"""Largest RSS growth over the second half of the run that counts as flat (MB per simulated 10 min)."""
LIMIT_SLACK = 1.01
"""Setpoint steps and magnitudes may exceed the motion limits by this factor (sampling)."""
TIME_TOLERANCE_S = 1e-9
"""Slack of the timestamp-order checks (s)."""
OUTCOMES = (ACCEPTED, REJECTED, MISSED_HANDOFF, UNFINISHED, SUPERSEDED)

# --------------------------------------------------------------------------------------------
# The endless mission
#
# World NED, metres; the vehicle starts hovering at HOME heading north. Each cycle re-anchors the
# vehicle (approach the south mark, the gate and home, all on the line south of home: near home,
# heading roughly north, 2 m up), passes the tree ahead, runs the stages measured along the
# heading (forward, lateral, s-shape), orbits the tree, turns (rotate,
# forward turn), lands on the pad and climbs back to 2 m. Sides and directions alternate from
# cycle to cycle, so the vehicle stays within ~25 m of home however long the mission runs.
#
# Order matters (the mission must keep progressing for the soak to cover stage changes):
# * a pass needs the object ahead: it comes after three approaches along the same line, each of
#   which turns the heading further towards its target;
# * a forward/lateral/s-shape stage measures its progress along the vehicle's heading as it
#   flies (it used to fix the heading at activation, and one started mid-turn could never
#   complete); they come after the pass, which keeps the heading, so that they fly straight legs;
# * model-like proposals make the altitude random-walk (~0.1-0.3 m per handoff), and this world
#   has no ground: "ascend to 2 m" then "descend to 2 m" puts the vehicle back between 1.9 and
#   2.1 m before the orbit and before the landing (a vehicle below the pad's height beside it
#   would be stuck: the scripted land refuses a pad above the camera);
# * orbit, rotate, forward turn, land, ascend/descend and approach complete from any heading.

HOME_NED = (0.0, 0.0, -2.0)
SOUTH_MARK_NED = (-8.0, 0.0, -2.0)
GATE_NED = (-3.0, 0.0, -2.0)
TREE_NED = (3.5, 0.0, -2.0)
PAD_NED = (6.0, 8.0, 0.0)
CYCLE_MIN_S = 30.0
"""A lower bound on one cycle's flight time (s): enough cycles are generated that the mission
cannot complete within the soak (a cycle takes about 100 s)."""
MAX_STAGE_S = 600.0
"""The mission keeps progressing: no stage may stay active longer than this (s)."""


def back_to_flight_altitude() -> list[Stage]:
    """Two stages that leave the vehicle 1.9-2.1 m up: at least 1.9 m, then at most 2.1 m (one
    of them is complete at once)."""
    return [Stage("ascend", {"altitude_m": 2.0}), Stage("descend", {"altitude_m": 2.0})]


def mission_cycle(k: int) -> list[Stage]:
    """The stages of cycle ``k`` (sides and directions alternate with k)."""
    side = "left" if k % 2 == 0 else "right"
    other = "right" if side == "left" else "left"
    return [
        Stage("approach", {"target_w": SOUTH_MARK_NED, "target_id": "south mark", "standoff_m": 1.0}),
        Stage("approach", {"target_w": GATE_NED, "target_id": "gate", "standoff_m": 1.0}),
        Stage("approach", {"target_w": HOME_NED, "target_id": "home", "standoff_m": 1.0}),
        Stage("pass_object", {"target_w": TREE_NED, "target_id": "tree", "side": side, "clearance_m": 2.0}),
        Stage("forward", {"distance_m": 3.0}),
        Stage("lateral", {"distance_m": 2.0, "direction": side}),
        Stage("s_shape", {"distance_m": 4.0, "direction": other}),
        *back_to_flight_altitude(),
        Stage("orbit", {"target_w": TREE_NED, "target_id": "tree", "direction": other}),
        Stage("rotate_in_place", {"direction": side, "angle_rad": math.pi / 2.0}),
        Stage("forward_turn", {"direction": other, "angle_rad": math.pi / 2.0}),
        *back_to_flight_altitude(),
        # Descending only once within 0.5 m (as the proposal sees the pad), done within 1.5 m.
        Stage("land", {"target_w": PAD_NED, "target_id": "pad", "pad_radius_m": 1.5, "descend_within_m": 0.5}),
        Stage("ascend", {"altitude_m": 2.0}),
    ]


def endless_mission(duration_s: float) -> list[Stage]:
    """Enough cycles that the mission outlasts ``duration_s`` of flight (s)."""
    cycles = int(math.ceil(duration_s / CYCLE_MIN_S)) + 2
    return [stage for k in range(cycles) for stage in mission_cycle(k)]


# --------------------------------------------------------------------------------------------
# Random latency traces and injected faults


@dataclass(frozen=True)
class LatencyRegime:
    """One regime of the latency trace: lognormal answers with median ``median_s`` (s) and
    log-standard deviation ``sigma_log``; with ``tail_probability`` a heavy-tail answer
    median x (1 + Pareto(``tail_alpha``)); with ``slow_probability`` a 2-4 s answer (uniform).
    Every ok answer is capped at ``max_ok_s`` (below the scheduler's request timeout, so only
    injected hangs time out there)."""

    name: str
    median_s: float
    sigma_log: float
    tail_probability: float
    slow_probability: float
    tail_alpha: float = 2.5
    max_ok_s: float = 4.5


REGIMES = (
    LatencyRegime("nominal", 1.1, 0.08, 0.03, 0.02),
    LatencyRegime("congested", 1.35, 0.2, 0.08, 0.05),
    LatencyRegime("bursty", 1.1, 0.12, 0.05, 0.20),
)
REGIME_WEIGHTS = (0.6, 0.25, 0.15)
REGIME_MEAN_DWELL_S = 90.0
"""Mean time a regime lasts (s, exponential)."""


class LatencyTrace:
    """A random latency trace on the simulated clock: a regime (``REGIMES``) is drawn for an
    exponential dwell of mean ``REGIME_MEAN_DWELL_S``, then the next; ``sample(t_s)`` draws one
    answer's latency (s) in the regime active at ``t_s`` (times must not go backwards)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.regime = REGIMES[0]
        self.t_switch_s = float(rng.exponential(REGIME_MEAN_DWELL_S))
        self.time_in_regime_s: Counter = Counter()
        self._t_regime_start_s = 0.0
        self.draws: Counter = Counter()  # per kind: "lognormal", "tail", "slow"

    def _advance(self, t_s: float) -> None:
        while t_s >= self.t_switch_s:
            self.time_in_regime_s[self.regime.name] += self.t_switch_s - self._t_regime_start_s
            self._t_regime_start_s = self.t_switch_s
            self.regime = REGIMES[int(self.rng.choice(len(REGIMES), p=REGIME_WEIGHTS))]
            self.t_switch_s += float(self.rng.exponential(REGIME_MEAN_DWELL_S))

    def sample(self, t_s: float) -> float:
        self._advance(t_s)
        regime, u = self.regime, float(self.rng.random())
        if u < regime.slow_probability:
            kind, latency = "slow", float(self.rng.uniform(2.0, 4.0))
        elif u < regime.slow_probability + regime.tail_probability:
            kind, latency = "tail", regime.median_s * (1.0 + float(self.rng.pareto(regime.tail_alpha)))
        else:
            kind, latency = "lognormal", regime.median_s * math.exp(regime.sigma_log * float(self.rng.standard_normal()))
        self.draws[kind] += 1
        return min(latency, regime.max_ok_s)

    def finish(self, t_s: float) -> dict[str, float]:
        """Seconds spent in each regime up to ``t_s``."""
        self._advance(t_s)
        spent = dict(self.time_in_regime_s)
        spent[self.regime.name] = spent.get(self.regime.name, 0.0) + t_s - self._t_regime_start_s
        return spent


# Fault kinds, one per request (the code is what ``SoakFlight`` stores per request id).
OK_ANSWER = "ok"                 # an answer with the trace's latency (may still be slow)
RAISE = "raise"                  # the source raises
GARBAGE = "garbage"              # the source returns something that is not a ProposalResult
FAILED = "failed"                # STATUS_FAILED after the trace's latency
TIMEOUT = "timeout"              # STATUS_TIMEOUT: the caller gave up after TIMEOUT_GIVE_UP_S
HANG = "hang"                    # an ok answer only after the scheduler's request timeout
OUTAGE = "outage"                # STATUS_TIMEOUT while the source is down (``OutageRates``)
SCRIPT_ERROR = "script_error"    # not injected: the scripted source itself raised (bad condition)
FAULT_KINDS = (OK_ANSWER, RAISE, GARBAGE, FAILED, TIMEOUT, HANG, OUTAGE, SCRIPT_ERROR)
INJECTED_MESSAGE = "soak: injected"
TIMEOUT_GIVE_UP_S = 2.5
HANG_LATENCY_S = (5.5, 9.0)
"""Range of a hung answer's latency (s), beyond ``SchedulerConfig.request_timeout_s`` (5 s)."""


@dataclass(frozen=True)
class FaultRates:
    """Per-request probabilities of each injected fault; the rest answer normally."""

    raise_probability: float = 0.02
    garbage_probability: float = 0.005
    failed_probability: float = 0.03
    timeout_probability: float = 0.03
    hang_probability: float = 0.01


@dataclass(frozen=True)
class OutageRates:
    """Source outages: one every ``mean_interval_s`` on average (exponential, s, of capture
    time), each lasting uniformly ``duration_s`` (s); every request captured during one times
    out. The default reaches past the fallback's hold (``SchedulerConfig.hold_s``, 30 s) on
    purpose: a hold that runs out with nothing valid is extended by a new brake-and-hold from
    where the vehicle is, and the soak checks that a committed plan covers every tick."""

    mean_interval_s: float = 600.0
    duration_s: tuple[float, float] = (5.0, 45.0)


class FaultInjectingSource:
    """A proposal source around a scripted stage source (``ScriptedStageSource`` of a
    ``ScriptedSource`` with model-like imperfections and no faults of its own): every request
    is answered by it first (its random stream advances the same whatever happens next), then
    its latency is replaced by a draw from ``trace`` (stage timings scaled to match) and a
    fault may be injected (``FaultRates``), and during an outage (``OutageRates``, on the
    capture clock) every request times out. ``last_fault`` is the kind of the latest request;
    ``counts`` counts them. Exceptions are raised out of ``request``: the caller (MissionFlight,
    via ``executor.ask_source``) must turn them into failed results."""

    def __init__(self, seed: int, rates: FaultRates | None = None, outages: OutageRates | None = None,
                 imperfections: Imperfections | None = None) -> None:
        self.rng = np.random.default_rng([seed, 1])
        self.trace = LatencyTrace(np.random.default_rng([seed, 2]))
        self.rates = FaultRates() if rates is None else rates
        self.outages = OutageRates() if outages is None else outages
        self._outage_rng = np.random.default_rng([seed, 4])
        self.outage_spans_s: list[tuple[float, float]] = []  # (start, end), simulated s
        self._draw_outage(0.0)
        scripted = ScriptedSource(seed, LatencyDistribution(timeout_s=1e6),
                                  Imperfections.model_like() if imperfections is None else imperfections)
        self.inner: ProposalSource = ScriptedStageSource(scripted)
        self.counts: Counter = Counter()
        self.levelled_landings = 0
        self.last_fault = OK_ANSWER
        self.latencies_s = array("d")  # latency of each ok answer (s), 8 bytes each, for the summary

    def _pick(self) -> str:
        r, u = self.rates, float(self.rng.random())
        for kind, p in ((RAISE, r.raise_probability), (GARBAGE, r.garbage_probability),
                        (FAILED, r.failed_probability), (TIMEOUT, r.timeout_probability), (HANG, r.hang_probability)):
            if u < p:
                return kind
            u -= p
        return OK_ANSWER

    def _level_landing(self, condition: Condition) -> Condition:
        """The scripted land refuses a pad above the camera (it raises), so a vehicle that sank
        below the pad's height beside it (this world has no ground, and model-like proposals
        overshoot the descent) would never land: such a landing is asked as a level move over
        the pad (target_c y = 0), which completes the stage. Counted in ``levelled_landings``."""
        target = condition.params.get("target_c")
        if condition.maneuver != "land" or not isinstance(target, tuple) or target[1] >= 0.0:
            return condition
        self.levelled_landings += 1
        params = dict(condition.params, target_c=(target[0], 0.0, target[2]))
        return Condition(condition.maneuver, params, condition.mission_id, condition.stage_index)

    def _draw_outage(self, after_s: float) -> None:
        start = after_s + float(self._outage_rng.exponential(self.outages.mean_interval_s))
        self.outage_spans_s.append((start, start + float(self._outage_rng.uniform(*self.outages.duration_s))))

    def _in_outage(self, t_s: float) -> bool:
        while t_s >= self.outage_spans_s[-1][1]:
            self._draw_outage(self.outage_spans_s[-1][1])
        return self.outage_spans_s[-1][0] <= t_s

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult:
        self.last_fault = SCRIPT_ERROR  # until the scripted source has answered
        inner = self.inner.request(image, t_capture_s, self._level_landing(condition))
        kind = OUTAGE if self._in_outage(t_capture_s) else self._pick()
        latency_s = self.trace.sample(t_capture_s)
        self.last_fault = kind
        self.counts[kind] += 1
        if kind == OUTAGE:
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, TIMEOUT_GIVE_UP_S,
                                  error=f"{INJECTED_MESSAGE} outage")
        if kind == RAISE:
            error = (RuntimeError, ValueError, OSError, KeyError)[self.counts[RAISE] % 4]
            raise error(f"{INJECTED_MESSAGE} crash of the proposal source")
        if kind == GARBAGE:
            return None  # type: ignore[return-value]
        if kind == TIMEOUT:
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, TIMEOUT_GIVE_UP_S,
                                  error=f"{INJECTED_MESSAGE} timeout")
        if kind == HANG:
            latency_s = float(self.rng.uniform(*HANG_LATENCY_S))
        timings = _scaled_timings(inner.stage_timings_s, latency_s)
        latency_s = inference_critical_path_s(timings)
        if kind == FAILED:
            return ProposalResult(STATUS_FAILED, None, t_capture_s, latency_s, timings,
                                  error=f"{INJECTED_MESSAGE} model failure")
        if inner.status != STATUS_OK:  # the inner source injects nothing; keep whatever it said
            return inner
        if kind == OK_ANSWER:
            self.latencies_s.append(latency_s)
        return ProposalResult(STATUS_OK, inner.proposal, t_capture_s, latency_s, timings)


def _scaled_timings(timings: Mapping[str, float], latency_s: float) -> dict[str, float]:
    """``timings`` scaled so that their critical path is ``latency_s`` (the path is linear in
    a common scale factor); all in the backbone when there are none."""
    if not timings:
        return {name: (latency_s if name == BACKBONE else 0.0) for name in SOURCE_STAGES}
    scale = latency_s / inference_critical_path_s(timings)
    return {name: value * scale for name, value in timings.items()}


# --------------------------------------------------------------------------------------------
# Telemetry dropouts


@dataclass(frozen=True)
class DropoutRates:
    """Telemetry dropouts: one every ``mean_interval_s`` on average (exponential, s), each
    lasting uniformly ``duration_s`` (s)."""

    mean_interval_s: float = 240.0
    duration_s: tuple[float, float] = (0.5, 3.0)


# --------------------------------------------------------------------------------------------
# Setpoint continuity


@dataclass
class Violation:
    """One failed check: where (simulated s) and what."""

    t_s: float
    what: str


class SetpointMonitor:
    """Stands in for ``FlightLog.setpoints``: ``append`` checks each setpoint against the
    previous one (|dp| <= v_max dt, |dv| <= a_max dt, |dyaw| <= yaw_rate_max dt per axis, with
    dt the time between them, x ``LIMIT_SLACK``) and against the limits (|v| <= v_max,
    |a| <= a_max, |yaw rate| <= its max), and keeps the last ``keep`` setpoints only.
    ``worst`` holds the largest ratio of each quantity to what it may be (<= LIMIT_SLACK is a pass)."""

    def __init__(self, limits: MotionLimits, first: ReferenceSample, keep: int = 250,
                 max_kept_violations: int = 50) -> None:
        self.v_max = np.asarray(limits.max_velocity_m_s)
        self.a_max = np.asarray(limits.max_acceleration_m_s2)
        self.yaw_rate_max = float(limits.max_yaw_rate_rad_s)
        self.recent: deque[ReferenceSample] = deque([first], maxlen=keep)
        self.count = 1
        self.violation_count = 0
        self.violations: list[Violation] = []
        self.max_kept_violations = max_kept_violations
        self.worst = {"dp": 0.0, "dv": 0.0, "dyaw": 0.0, "v": 0.0, "a": 0.0, "yaw_rate": 0.0}

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        return iter(self.recent)

    def __getitem__(self, index: int) -> ReferenceSample:
        return self.recent[index]

    def _ratio(self, name: str, value: float, t_s: float) -> None:
        if value > self.worst[name]:
            self.worst[name] = value
        if value > LIMIT_SLACK:
            self.violation_count += 1
            if len(self.violations) < self.max_kept_violations:
                self.violations.append(Violation(t_s, f"setpoint {name} at {value:.3f} x its limit"))

    def append(self, sample: ReferenceSample) -> None:
        previous = self.recent[-1]
        dt = sample.t_s - previous.t_s
        if not dt > 0.0:
            self.violation_count += 1
            if len(self.violations) < self.max_kept_violations:
                self.violations.append(Violation(sample.t_s, f"setpoint time {sample.t_s} not after {previous.t_s}"))
            dt = TICK_S
        tolerance = 1e-9
        dyaw = abs((sample.yaw_rad - previous.yaw_rad + math.pi) % (2.0 * math.pi) - math.pi)
        dp = np.abs(sample.p_ned - previous.p_ned) - tolerance
        dv = np.abs(sample.v_ned - previous.v_ned) - tolerance
        self._ratio("dp", float(np.max(dp / (self.v_max * dt))), sample.t_s)
        self._ratio("dv", float(np.max(dv / (self.a_max * dt))), sample.t_s)
        self._ratio("dyaw", (dyaw - tolerance) / (self.yaw_rate_max * dt), sample.t_s)
        self._ratio("v", float(np.max(np.abs(sample.v_ned) / self.v_max)), sample.t_s)
        self._ratio("a", float(np.max(np.abs(sample.a_ned) / self.a_max)), sample.t_s)
        self._ratio("yaw_rate", abs(sample.yaw_rate_rad_s) / self.yaw_rate_max, sample.t_s)
        self.recent.append(sample)
        self.count += 1


# --------------------------------------------------------------------------------------------
# Counting what is written


class CountingRecorder:
    """Passes every event to ``inner`` and keeps, per channel, the count and a BLAKE2b digest
    of (log time in ns, JSON text) exactly as ``McapRecorder`` writes them, so the record read
    back can be compared without keeping the events in memory."""

    def __init__(self, inner: Recorder) -> None:
        self.inner = inner
        self.counts: Counter = Counter()
        self.digests = {channel: hashlib.blake2b(digest_size=16) for channel in CHANNELS}

    def write(self, channel: str, t_s: float, message: Mapping[str, object]) -> None:
        text = json.dumps(to_json_compatible(message))
        self.inner.write(channel, t_s, message)
        self.counts[channel] += 1
        _digest(self.digests[channel], t_s, text)

    def hexdigests(self) -> dict[str, str]:
        return {channel: d.hexdigest() for channel, d in self.digests.items()}


def _digest(digest, t_s: float, text: str) -> None:
    digest.update(max(0, int(round(t_s * 1e9))).to_bytes(8, "little"))
    digest.update(text.encode())
    digest.update(b"\0")


# --------------------------------------------------------------------------------------------
# The flight


def rss_mb() -> float:
    """This process's resident set size (MB, 1e6 bytes) from /proc/self/status, or the peak from
    getrusage where /proc is missing."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024 / 1e6
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6


@dataclass
class RssSample:
    """RSS (MB) at simulated time ``t_s`` (s), with the executor's by-design growing lists:
    requests so far (``scheduler.records``) and conditions sent (``executor.conditions``)."""

    t_s: float
    wall_s: float
    rss_mb: float
    requests: int
    conditions: int


class SoakFlight(MissionFlight):
    """``MissionFlight`` with the soak's instruments: the setpoint log replaced by a
    ``SetpointMonitor``, telemetry dropouts (``DropoutRates``: the shell calls
    ``on_estimate_lost`` / ``on_estimate_restored``; the simulated estimate stream itself keeps
    coming, as MissionFlight feeds it every tick), a check after every tick that the committed
    plan covers the present, the fault kind of every request (one byte per request id) and the
    RSS every ``rss_period_s`` simulated seconds."""

    def __init__(self, stages: Sequence[Stage], source: FaultInjectingSource, seed: int,
                 dropouts: DropoutRates | None = None, rss_period_s: float = RSS_PERIOD_S, **kwargs) -> None:
        super().__init__(stages, source, **kwargs)
        self.fault_source = source
        self.monitor = SetpointMonitor(self.executor.config.handoff.limits, self.log.setpoints[0])
        self.log.setpoints = self.monitor  # type: ignore[assignment]  # MissionFlight only appends
        self.log.stage_indices = collections.deque(maxlen=1)  # type: ignore[assignment]  # bounded memory
        self.fault_codes = bytearray()  # FAULT_KINDS index per request id
        self.coverage_violations: list[Violation] = []
        self.dropouts = DropoutRates() if dropouts is None else dropouts
        self._dropout_rng = np.random.default_rng([seed, 3])
        self._next_dropout_s = self._draw_dropout_start(0.0)
        self._dropout_end_s: float | None = None
        self.dropouts_injected = 0
        self.rss_every = max(1, round(rss_period_s / self.tick_s))
        self._t_wall0 = time.perf_counter()
        self.rss: list[RssSample] = []
        self._sample_rss()

    def _draw_dropout_start(self, after_s: float) -> float:
        return after_s + float(self._dropout_rng.exponential(self.dropouts.mean_interval_s))

    def _sample_rss(self) -> None:
        self.rss.append(RssSample(self.now_s, time.perf_counter() - self._t_wall0, rss_mb(),
                                  len(self.executor.scheduler.records), len(self.executor.conditions)))

    def step(self) -> None:
        t_next = (self._step + 1) * self.tick_s
        if self._dropout_end_s is None and t_next >= self._next_dropout_s:
            self.executor.on_estimate_lost(t_next, "soak: injected telemetry dropout")
            self._dropout_end_s = t_next + float(self._dropout_rng.uniform(*self.dropouts.duration_s))
            self.dropouts_injected += 1
        elif self._dropout_end_s is not None and t_next >= self._dropout_end_s:
            self.executor.on_estimate_restored(t_next)
            self._next_dropout_s = self._draw_dropout_start(t_next)
            self._dropout_end_s = None
        super().step()
        committed = self.executor.scheduler.committed
        if not committed.start_s - 1e-9 <= self.now_s <= committed.expiry_s:
            self.coverage_violations.append(Violation(self.now_s, f"committed plan covers "
                                                      f"[{committed.start_s}, {committed.expiry_s}] s only"))
        if self._step % self.rss_every == 0:
            self._sample_rss()

    def _launch(self, now_s: float, request) -> None:
        super()._launch(now_s, request)
        if request.request_id != len(self.fault_codes):
            raise AssertionError(f"request {request.request_id} launched after {len(self.fault_codes)} requests")
        self.fault_codes.append(FAULT_KINDS.index(self.fault_source.last_fault))


# --------------------------------------------------------------------------------------------
# Checks over the record


@dataclass
class Check:
    name: str
    passed: bool
    detail: str


def _first(violations: list, limit: int = 5) -> str:
    return "; ".join(v if isinstance(v, str) else f"t={v.t_s:.2f} s: {v.what}" for v in violations[:limit])


def check_requests(requests: list[dict], launches: list[dict], fault_codes: bytes, n_requests: int,
                   tick_s: float) -> list[Check]:
    """Ordering, one outcome per request and fault accounting, from the REQUEST and LAUNCH records."""
    checks = []
    ids = sorted(r["request_id"] for r in requests)
    launched = [m["request_id"] for m in launches]
    one_outcome = (ids == list(range(n_requests)) and launched == list(range(n_requests))
                   and all(r["outcome"] in OUTCOMES for r in requests))
    duplicates = [i for i, c in Counter(ids).items() if c > 1]
    checks.append(Check("one outcome per request", one_outcome,
                        f"{n_requests} launched, {len(requests)} outcomes recorded"
                        + (f", duplicated ids {duplicates[:5]}" if duplicates else "")))
    bad = []
    eps = TIME_TOLERANCE_S
    for r in requests:
        if r["outcome"] == ACCEPTED:
            ordered = (r["t_capture_s"] <= r["t_launch_s"] <= r["t_ready_s"] <= r["t_handoff_s"] + eps
                       and r["t_handoff_s"] <= r["t_activated_s"] + eps
                       and r["t_activated_s"] < r["t_handoff_s"] + tick_s + eps
                       and r["t_handoff_s"] <= r["t_expiry_s"] - r["reserve_s"] + eps)
        else:
            ordered = r["t_capture_s"] <= r["t_launch_s"] and (r["t_ready_s"] is None or r["t_launch_s"] <= r["t_ready_s"])
        if not ordered:
            bad.append(f"request {r['request_id']} ({r['outcome']}): capture {r['t_capture_s']}, launch {r['t_launch_s']}, "
                       f"ready {r['t_ready_s']}, handoff {r['t_handoff_s']}, activated {r['t_activated_s']}, "
                       f"expiry {r['t_expiry_s']} - reserve {r['reserve_s']}")
    checks.append(Check("timestamp order", not bad, f"{len(bad)} violations" + (f": {_first(bad)}" if bad else "")))
    # Every injected fault ends as that failure; answered requests never end as a source failure.
    wrong = []
    for r in requests:
        i = r["request_id"]
        kind = FAULT_KINDS[fault_codes[i]] if i < len(fault_codes) else None
        reason = r["reason"] or ""
        ended = reason.startswith("flight ended")
        if kind == RAISE:
            fine = r["outcome"] == UNFINISHED and (reason.startswith(f"{STATUS_FAILED}: source raised") or ended)
        elif kind == GARBAGE:
            fine = r["outcome"] == UNFINISHED and ("not a ProposalResult" in reason or ended)
        elif kind == FAILED:
            fine = r["outcome"] == UNFINISHED and (reason == f"{STATUS_FAILED}: {INJECTED_MESSAGE} model failure" or ended)
        elif kind == TIMEOUT:
            fine = r["outcome"] == UNFINISHED and (reason == f"{STATUS_TIMEOUT}: {INJECTED_MESSAGE} timeout" or ended)
        elif kind == HANG:
            fine = r["outcome"] == UNFINISHED and reason in ("timeout", "flight ended")
        elif kind == OUTAGE:
            fine = r["outcome"] == UNFINISHED and (reason == f"{STATUS_TIMEOUT}: {INJECTED_MESSAGE} outage" or ended)
        elif kind == SCRIPT_ERROR:
            fine = r["outcome"] == UNFINISHED and (reason.startswith(f"{STATUS_FAILED}: source raised") or ended)
        elif kind == OK_ANSWER:
            fine = not (r["outcome"] == UNFINISHED and not ended)
        else:  # launched but never asked (the flight stopped in between)
            fine = ended
        if not fine:
            wrong.append(f"request {i} injected {kind}: {r['outcome']} ({reason})")
    checks.append(Check("faults end as failures", not wrong,
                        f"{len(wrong)} mismatches" + (f": {_first(wrong)}" if wrong else "")))
    return checks


def check_plans(plans: list[tuple[float, dict]], requests: list[dict], stages: list[tuple[float, dict]]) -> list[Check]:
    """No superseded activation: plan ids 0, 1, 2, ... in order; each handoff plan's request was
    accepted, planned against the plan committed just before it, at its activation time, for
    the stage active then."""
    by_id = {r["request_id"]: r for r in requests}
    completions = [t for t, m in stages if m["event"] == "completed"]
    bad = []
    ids = [m["plan_id"] for _, m in plans]
    if ids != list(range(len(ids))):
        bad.append(f"plan ids not consecutive: {ids[:10]}...")
    handoff_requests = []
    for k, (t_s, plan) in enumerate(plans):
        if plan["why"] != "handoff":
            continue
        request = by_id.get(plan["request_id"])
        handoff_requests.append(plan["request_id"])
        previous = plans[k - 1][1]["plan_id"] if k > 0 else None
        if request is None or request["outcome"] != ACCEPTED:
            bad.append(f"plan {plan['plan_id']} from request {plan['request_id']} not accepted")
            continue
        if request["planned_against_plan_id"] != previous:
            bad.append(f"plan {plan['plan_id']}: request {request['request_id']} planned against "
                       f"{request['planned_against_plan_id']}, committed on top of {previous}")
        if abs(request["t_activated_s"] - t_s) > 1e-6:
            bad.append(f"plan {plan['plan_id']} committed at {t_s}, request activated at {request['t_activated_s']}")
        stage_at_activation = int(np.searchsorted(completions, request["t_activated_s"], side="right"))
        if request["stage_index"] != stage_at_activation:
            bad.append(f"request {request['request_id']} for stage {request['stage_index']} activated in stage "
                       f"{stage_at_activation}")
    accepted = [r["request_id"] for r in sorted(requests, key=lambda r: r["t_activated_s"] or 0.0)
                if r["outcome"] == ACCEPTED]
    if sorted(handoff_requests) != sorted(accepted):
        bad.append(f"{len(handoff_requests)} handoff plans, {len(accepted)} accepted requests")
    return [Check("no superseded activation", not bad, f"{len(handoff_requests)} handoff plans checked"
                  + (f"; {len(bad)} violations: {_first(bad)}" if bad else ""))]


def compare_record(recorder: CountingRecorder, record: FlightRecord) -> tuple[list[Check], Counter]:
    """The record read back against what ``recorder`` passed on: per channel the same number of
    events with the same digest, the MCAP footer there, and log times never going backwards.
    Returns the checks and the counts read per channel."""
    read_counts: Counter = Counter()
    read_digests = {channel: hashlib.blake2b(digest_size=16) for channel in CHANNELS}
    t_previous, out_of_order = -math.inf, 0
    for channel, t_s, message in record.events:
        read_counts[channel] += 1
        _digest(read_digests[channel], t_s, json.dumps(message))
        if t_s < t_previous - 1e-9:
            out_of_order += 1
        t_previous = max(t_previous, t_s)
    written = recorder.hexdigests()
    lost = {channel: recorder.counts[channel] - read_counts[channel] for channel in CHANNELS
            if recorder.counts[channel] != read_counts[channel]}
    differing = [channel for channel in CHANNELS if read_digests[channel].hexdigest() != written[channel]]
    checks = [Check("no lost records", not lost and not differing and record.complete,
                    f"{sum(recorder.counts.values())} written, {len(record.events)} read back"
                    + (f"; count differences {lost}" if lost else "")
                    + (f"; content differs on {differing}" if differing else "")
                    + ("" if record.complete else "; no MCAP footer")),
              Check("record in time order", out_of_order == 0, f"{out_of_order} events earlier than one before")]
    return checks, read_counts


def rss_slope_mb_per_10_min(samples: Sequence[RssSample]) -> float:
    """Least-squares slope of RSS over the second half of the run (MB per simulated 10 min)."""
    t_end = samples[-1].t_s
    half = [s for s in samples if s.t_s >= t_end / 2.0]
    if len(half) < 2:
        return 0.0
    t = np.array([s.t_s for s in half])
    rss = np.array([s.rss_mb for s in half])
    return float(np.polyfit(t, rss, 1)[0] * 600.0)


# --------------------------------------------------------------------------------------------
# The soak


@dataclass
class SoakReport:
    """What a soak found: ``checks`` (all must pass), ``metrics`` (figures for the summary) and
    the RSS curve."""

    checks: list[Check]
    metrics: dict
    rss: list[RssSample] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(check.passed for check in self.checks)


@dataclass(frozen=True)
class SoakConfig:
    """One soak: ``duration_s`` simulated seconds with ``seed``; RSS every ``rss_period_s``
    simulated seconds, flat if its second-half slope is below ``rss_slope_limit_mb_per_10_min``;
    at least ``handoffs_per_hour`` accepted requests per simulated hour; the faults."""

    duration_s: float = 3600.0
    seed: int = 0
    rss_period_s: float = RSS_PERIOD_S
    rss_slope_limit_mb_per_10_min: float = RSS_SLOPE_LIMIT_MB_PER_10_MIN
    handoffs_per_hour: float = HANDOFFS_PER_HOUR
    faults: FaultRates = field(default_factory=FaultRates)
    outages: OutageRates = field(default_factory=OutageRates)
    dropouts: DropoutRates = field(default_factory=DropoutRates)


def run_soak(config: SoakConfig = SoakConfig(), record_path: str | None = None, progress: bool = False) -> SoakReport:
    """Fly the soak of ``config`` and check it (see the module docstring). ``record_path``:
    where the MCAP record goes (kept); None: a temporary file, removed afterwards.
    ``progress``: a line on stderr every 10 simulated minutes."""
    temporary = None
    if record_path is None:
        temporary = tempfile.TemporaryDirectory(prefix="diffwam-soak-")
        record_path = os.path.join(temporary.name, "soak.mcap")
    try:
        return _soak(config, record_path, progress)
    finally:
        if temporary is not None:
            temporary.cleanup()


def _soak(config: SoakConfig, record_path: str, progress: bool) -> SoakReport:
    wall0 = time.perf_counter()
    duration_s, seed = config.duration_s, config.seed
    mcap = McapRecorder(record_path, metadata={"soak_seed": str(seed), "soak_duration_s": str(duration_s)})
    recorder = CountingRecorder(mcap)
    source = FaultInjectingSource(seed, config.faults, config.outages)
    flight = SoakFlight(endless_mission(duration_s), source, seed, config.dropouts, config.rss_period_s,
                        start_ned=HOME_NED, tick_s=TICK_S, config=SchedulerConfig(tick_period_s=TICK_S),
                        recorder=recorder, mission_id=f"soak-{seed}")
    checks: list[Check] = []
    crash = None
    summary: dict = {}
    next_progress_s = 600.0
    try:
        while flight.now_s < duration_s - 1e-9:
            flight.step()
            if progress and flight.now_s >= next_progress_s:
                print(f"  {flight.now_s:6.0f} s simulated, {time.perf_counter() - wall0:6.1f} s wall, "
                      f"{flight.rss[-1].rss_mb:.1f} MB RSS, {len(flight.executor.scheduler.records)} requests",
                      file=sys.stderr, flush=True)
                next_progress_s += 600.0
    except Exception as error:  # noqa: BLE001 - a crash is a finding, reported with the rest
        crash = f"{type(error).__name__} at t={flight.now_s:.2f} s: {error}"
        if INJECTED_MESSAGE in str(error):
            crash += " (an exception of the source escaped MissionFlight: it must become a failed result)"
        if isinstance(error, OutOfRangeError):
            flight.coverage_violations.append(Violation(flight.now_s, str(error)))
    t_end_s = flight.now_s
    if flight.rss[-1].t_s < t_end_s:
        flight._sample_rss()
    try:
        summary = flight.executor.finish(t_end_s)
    except Exception as error:  # noqa: BLE001
        crash = crash or f"finish raised {type(error).__name__}: {error}"
    wall_flight_s = time.perf_counter() - wall0
    mcap.close()
    wall_record_s = time.perf_counter() - wall0

    checks.append(Check("flight ran to the end", crash is None, crash or f"{t_end_s:.1f} s simulated"))
    checks.append(Check("mission endless", not flight.mission.completed,
                        f"stage {flight.mission.active_index} of {len(flight.mission.stages)} active at the end"))
    checks.append(Check("committed plan covers the present", not flight.coverage_violations,
                        f"{len(flight.coverage_violations)} ticks uncovered" +
                        (f": {_first(flight.coverage_violations)}" if flight.coverage_violations else "")))
    monitor = flight.monitor
    checks.append(Check("setpoint continuity and limits", monitor.violation_count == 0,
                        f"{monitor.count} setpoints, {monitor.violation_count} violations; worst ratio to the limit "
                        + ", ".join(f"{k} {v:.3f}" for k, v in monitor.worst.items())
                        + (f": {_first(monitor.violations)}" if monitor.violations else "")))

    # The record read back, against what was written.
    record = read_record(record_path)
    wall_read_s = time.perf_counter() - wall0
    record_checks, read_counts = compare_record(recorder, record)
    checks += record_checks

    requests = [m for _, m in record.on(REQUEST)]
    launches = [m for _, m in record.on(LAUNCH)]
    n_requests = summary.get("requests", len(flight.executor.scheduler.records))
    checks += check_requests(requests, launches, bytes(flight.fault_codes), n_requests, TICK_S)
    checks += check_plans(record.on(PLAN), requests, record.on(STAGE))

    outcomes = Counter(r["outcome"] for r in requests)
    handoffs = outcomes[ACCEPTED]
    required = int(math.ceil(config.handoffs_per_hour * t_end_s / 3600.0))
    checks.append(Check(f"handoffs >= {required}", handoffs >= required, f"{handoffs} accepted"))
    slope = rss_slope_mb_per_10_min(flight.rss)
    limit = config.rss_slope_limit_mb_per_10_min
    checks.append(Check("memory flat", slope < limit,
                        f"RSS {flight.rss[0].rss_mb:.1f} -> {flight.rss[-1].rss_mb:.1f} MB; second-half slope "
                        f"{slope:+.3f} MB / 10 min (limit {limit})"))

    stage_times = [t for t, m in record.on(STAGE) if m["event"] == "completed"]
    stage_gaps = np.diff([0.0, *stage_times, t_end_s])
    longest = int(np.argmax(stage_gaps))
    checks.append(Check("mission keeps progressing", stage_gaps[longest] <= MAX_STAGE_S,
                        f"{len(stage_times)} stages completed; longest stage {longest} "
                        f"({flight.mission.stages[longest].maneuver}) {stage_gaps[longest]:.0f} s "
                        f"(limit {MAX_STAGE_S:.0f} s)"))
    reasons = Counter(_reason_class(r) for r in requests if r["outcome"] != ACCEPTED)
    latencies = np.array(source.latencies_s) if source.latencies_s else np.zeros(1)
    metrics = {
        "seed": seed, "simulated_s": t_end_s, "tick_s": TICK_S,
        "wall_flight_s": round(wall_flight_s, 1), "wall_record_close_s": round(wall_record_s - wall_flight_s, 1),
        "wall_read_s": round(wall_read_s - wall_record_s, 1), "wall_total_s": round(time.perf_counter() - wall0, 1),
        "requests": n_requests, "handoffs": handoffs, "handoffs_required": required,
        "outcomes": {name: outcomes[name] for name in OUTCOMES},
        "accepted_rescheduled": sum(1 for r in requests if r["outcome"] == ACCEPTED and r["rescheduled"]),
        "non_accepted_reasons": dict(reasons.most_common()),
        "faults_injected": {kind: source.counts[kind] for kind in FAULT_KINDS},
        "latency_draws": dict(source.trace.draws),
        "latency_ok_answers_s": {"p50": float(np.percentile(latencies, 50)), "p95": float(np.percentile(latencies, 95)),
                                 "p99": float(np.percentile(latencies, 99)), "max": float(latencies.max())},
        "latency_regime_time_s": {k: round(v, 1) for k, v in source.trace.finish(t_end_s).items()},
        "telemetry_dropouts": flight.dropouts_injected,
        "levelled_landings": source.levelled_landings,
        "source_outages": [(round(a, 1), round(b, 1)) for a, b in source.outage_spans_s if a < t_end_s],
        "fallbacks_entered": sum(1 for _, m in record.on("fallback") if m["event"] == "entered"),
        "waiting_fraction": summary.get("waiting_fraction"),
        "preparation_p50_s": summary.get("preparation_p50_s"), "preparation_p95_s": summary.get("preparation_p95_s"),
        "stages_completed": len(stage_times), "longest_stage_s": float(stage_gaps.max()),
        "setpoints": monitor.count, "setpoint_worst_ratio": monitor.worst,
        "records_written": dict(recorder.counts), "records_read": dict(read_counts),
        "record_bytes": os.path.getsize(record_path), "record_complete": record.complete,
        "rss_start_mb": flight.rss[0].rss_mb, "rss_end_mb": flight.rss[-1].rss_mb,
        "rss_max_mb": max(s.rss_mb for s in flight.rss), "rss_slope_second_half_mb_per_10_min": slope,
        "rss_peak_after_read_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6,
    }
    return SoakReport(checks, metrics, flight.rss)


def _reason_class(request: dict) -> str:
    """A request's outcome with the first words of its reason (for the summary)."""
    reason = request["reason"] or ""
    if reason.startswith(f"{STATUS_FAILED}: source raised"):
        reason = "failed: source raised"
    elif reason.startswith((f"{STATUS_FAILED}: ", f"{STATUS_TIMEOUT}: ")):
        reason = reason.split(":")[0] + " (source)"
    else:
        reason = re.sub(r"-?\d+(\.\d+)?", "N", reason.split(":")[0])
    return f"{request['outcome']}: {reason}"


# --------------------------------------------------------------------------------------------
# Output


def write_outputs(report: SoakReport, out_dir: str) -> list[str]:
    """``rss.csv``, ``rss.png`` (if matplotlib is there) and ``summary.json`` into ``out_dir``;
    returns the paths written."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    csv_path = os.path.join(out_dir, "rss.csv")
    with open(csv_path, "w") as csv:
        csv.write("simulated_s,wall_s,rss_mb,requests,conditions\n")
        for s in report.rss:
            csv.write(f"{s.t_s:.2f},{s.wall_s:.2f},{s.rss_mb:.3f},{s.requests},{s.conditions}\n")
    paths.append(csv_path)
    summary_path = os.path.join(out_dir, "summary.json")
    with open(summary_path, "w") as handle:
        json.dump({"passed": report.passed, "checks": [vars(c) for c in report.checks], "metrics": report.metrics},
                  handle, indent=2, default=float)
    paths.append(summary_path)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return paths
    t_min = np.array([s.t_s for s in report.rss]) / 60.0
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t_min, [s.rss_mb for s in report.rss], marker=".", label="RSS")
    ax.set_xlabel("simulated time (min)")
    ax.set_ylabel("RSS (MB)")
    ax2 = ax.twinx()
    ax2.plot(t_min, [s.requests for s in report.rss], color="tab:gray", linestyle="--", label="requests")
    ax2.set_ylabel("requests so far")
    m = report.metrics
    ax.set_title(f"soak seed {m['seed']}: {m['handoffs']} handoffs, second-half slope "
                 f"{m['rss_slope_second_half_mb_per_10_min']:+.2f} MB / 10 min")
    ax.grid(True, alpha=0.3)
    lines = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    ax.legend(lines, [line.get_label() for line in lines], loc="lower right")
    fig.tight_layout()
    png_path = os.path.join(out_dir, "rss.png")
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    paths.append(png_path)
    return paths


def print_summary(report: SoakReport, out=sys.stdout) -> None:
    m = report.metrics
    width = max(len(c.name) for c in report.checks)
    print(f"soak: {m['simulated_s']:.0f} s simulated (seed {m['seed']}) in {m['wall_total_s']:.0f} s wall "
          f"(flight {m['wall_flight_s']:.0f} s, record read-back {m['wall_read_s']:.0f} s)", file=out)
    for check in report.checks:
        print(f"  {'PASS' if check.passed else 'FAIL'}  {check.name:<{width}}  {check.detail}", file=out)
    print(f"  requests {m['requests']}: " + ", ".join(f"{k} {v}" for k, v in m["outcomes"].items()), file=out)
    print("  faults injected: " + ", ".join(f"{k} {v}" for k, v in m["faults_injected"].items())
          + f"; telemetry dropouts {m['telemetry_dropouts']}; fallbacks {m['fallbacks_entered']}", file=out)
    lat = m["latency_ok_answers_s"]
    print(f"  ok-answer latency P50 {lat['p50']:.2f} s, P95 {lat['p95']:.2f} s, P99 {lat['p99']:.2f} s, "
          f"max {lat['max']:.2f} s; waiting fraction {m['waiting_fraction']:.3f}", file=out)
    print(f"  stages completed {m['stages_completed']} (longest {m['longest_stage_s']:.0f} s); "
          f"records {sum(m['records_written'].values())} written / {sum(m['records_read'].values())} read, "
          f"{m['record_bytes'] / 1e6:.0f} MB", file=out)
    print(f"  RSS {m['rss_start_mb']:.1f} -> {m['rss_end_mb']:.1f} MB (max {m['rss_max_mb']:.1f}), "
          f"slope {m['rss_slope_second_half_mb_per_10_min']:+.3f} MB / 10 min; "
          f"{'PASSED' if report.passed else 'FAILED'}", file=out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=3600.0, metavar="S", help="simulated seconds (default 3600)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--record", metavar="PATH", help="keep the MCAP record here (default: a temporary file)")
    parser.add_argument("--out", metavar="DIR", help="rss.csv, rss.png, summary.json (default runs/soak-seed<N>)")
    parser.add_argument("--rss-period", type=float, default=RSS_PERIOD_S, metavar="S",
                        help=f"RSS sampling period, simulated s (default {RSS_PERIOD_S:g})")
    parser.add_argument("--rss-slope-limit", type=float, default=RSS_SLOPE_LIMIT_MB_PER_10_MIN, metavar="MB",
                        help=f"flat: second-half RSS slope below this, MB / 10 simulated min (default "
                             f"{RSS_SLOPE_LIMIT_MB_PER_10_MIN:g})")
    parser.add_argument("--outage-max", type=float, default=OutageRates().duration_s[1], metavar="S",
                        help="longest source outage, s (default %(default)g: past the 30 s hold, so that the "
                             "hold's extension is flown too)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = parser.parse_args(argv)
    if not (args.duration > 0 and args.rss_period > 0 and args.outage_max >= OutageRates().duration_s[0]):
        parser.error("--duration and --rss-period must be > 0, --outage-max >= the shortest outage")
    outages = OutageRates(duration_s=(OutageRates().duration_s[0], args.outage_max))
    config = SoakConfig(args.duration, args.seed, args.rss_period, args.rss_slope_limit, outages=outages)
    report = run_soak(config, args.record, progress=not args.quiet)
    out_dir = args.out or os.path.join("runs", f"soak-seed{args.seed}")
    write_outputs(report, out_dir)
    print_summary(report)
    print(f"  outputs in {out_dir}" + (f", record {args.record}" if args.record else ""))
    return 0 if report.passed else 1


if __name__ == "__main__":
    sys.exit(main())
