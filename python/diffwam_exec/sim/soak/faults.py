"""What the soak throws at the executor: random latency traces (``LatencyTrace``), a source that
injects faults and outages (``FaultInjectingSource``) and telemetry dropouts (``DropoutRates``)."""

from __future__ import annotations

from array import array
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from diffwam_exec.scheduling.latency import BACKBONE
from diffwam_exec.mission.rewriter import ScriptedStageSource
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
