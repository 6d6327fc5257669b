"""FastDreamer's latency model and admission test (sec:direct, sec:rewrite). Times in seconds.

* ``critical_path_s``: one request's preparation time from its measured stage durations. The
  prediction branch (eq:predictive_branch_latency) and the geometry branch
  (eq:geometry_branch_latency) run concurrently, so the proposal takes
  input + max(T_pred, T_geo) + head + output (eq:criticalpath); planner, validation and extra
  communication follow it in series (eq:estimated_prepare_latency).
* ``LatencyModel``: a sliding window of recent requests. L̂ is a quantile of the per-request
  critical paths, never a sum of per-stage quantiles: sec:rewrite says the estimate "follows the
  measured critical path instead of summing overlapping intervals or stage-wise latency quantiles",
  and stages that are slow in different requests would otherwise be budgeted as if all were slow
  at once. The margin M is a conformal quantile of the same samples' residuals, for a target
  miss rate ε, adapted online (adaptive conformal inference, Gibbs & Candès 2021): each
  result ready after its t_h lowers the quantile's α by γ(1 − ε), each in time raises it by γε.
* ``admit``: the admission condition L̂ + M + R <= B with B = e − u (eq:budget,
  eq:flight_time_budget) and the window u + L̂ + M <= t_h <= e − R for the handoff time.
* ``uncovered_time_s``: the overrun g = max(0, d − B) of a completed preparation
  (eq:uncovered_time).

The reserve R is not estimated here: it is ``diffwam_exec.planning.fallback.reserve_s`` (the time to brake
to rest), or 0 when the committed plan already ends at rest (sec:rewrite: "A zero reserve is
admissible only when the committed trajectory already provides the required terminal behavior").
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from diffwam_exec.checks import count, finite, non_negative, probability
from diffwam_exec.errors import InvalidArgumentError

# Stage names: the terms of eq:criticalpath, eq:predictive_branch_latency,
# eq:geometry_branch_latency and eq:estimated_prepare_latency.
INPUT = "input"
"""T_input: request-side input handling (eq:criticalpath)."""
REWRITE = "rewrite"
"""T_rewrite: shared-weight prompt rewriting c_n = Q(I_n, mission, h_n) (eq:prompt_rewrite)."""
CONDITIONING = "conditioning"
"""T_video condition: image-language conditioning from (I_n, c_n)."""
BACKBONE = "backbone"
"""T_video DiT: the predictive-backbone evaluations, up to the deepest retained feature layer."""
FEATURE_TRANSFER = "feature_transfer"
"""T_feature transfer: moving the backbone features to the head (eq:predictive_branch_latency)."""
GEOMETRY = "geometry"
"""T_MoGe2: first-image geometry; starts with the request, it does not wait for c_n."""
GEOMETRY_TRANSFER = "geometry_transfer"
"""T_geometry transfer: moving the geometry features to the head (eq:geometry_branch_latency)."""
HEAD = "head"
"""T_head: the trajectory decoder; waits for both branches."""
OUTPUT = "output"
"""T_output: delivery of the proposal to the planning interface (eq:criticalpath)."""
PLANNER = "planner"
"""L_planner: transition planning (eq:estimated_prepare_latency)."""
VALIDATION = "validation"
"""L_validation: validation and activation checks, budgeted explicitly, not hidden in M."""
COMMUNICATION = "communication"
"""L_communication^extra: only communication not already in input, the transfers, or output."""

PREDICTION_BRANCH = (REWRITE, CONDITIONING, BACKBONE, FEATURE_TRANSFER)
"""T_pred, including rewriting (eq:predictive_branch_latency)."""
GEOMETRY_BRANCH = (GEOMETRY, GEOMETRY_TRANSFER)
"""T_geo (eq:geometry_branch_latency)."""
SERIAL_STAGES = (INPUT, HEAD, OUTPUT, PLANNER, VALIDATION, COMMUNICATION)
"""Stages on the critical path whatever the branches do."""
STAGES = (INPUT, *PREDICTION_BRANCH, *GEOMETRY_BRANCH, HEAD, OUTPUT, PLANNER, VALIDATION, COMMUNICATION)
"""Every stage a measured request must report, in pipeline order."""

_COLUMN = {name: i for i, name in enumerate(STAGES)}
_PREDICTION_COLUMNS = [_COLUMN[name] for name in PREDICTION_BRANCH]
_GEOMETRY_COLUMNS = [_COLUMN[name] for name in GEOMETRY_BRANCH]
_SERIAL_COLUMNS = [_COLUMN[name] for name in SERIAL_STAGES]

THOR_FLASH_P50_S = 1.080
"""DiffWAM-Flash on AGX Thor, BF16, model-pipeline P50 (tab:runtime_archived)."""
THOR_FLASH_P95_S = 1.101
"""DiffWAM-Flash on AGX Thor, BF16, model-pipeline P95 (tab:runtime_archived)."""
THOR_FLASH_SAMPLES = 45
"""The measurements behind those quantiles: 15 requests x 3 timed passes (sec:efficiency)."""

DEFAULT_WINDOW = 64
DEFAULT_MIN_SAMPLES = 20
"""Requests needed before the window replaces the prior: with fewer than 1 / (1 − 0.95) = 20
samples not even one is expected above the P95, so the margin's P95 would only be an
interpolation of the largest sample or two."""
DEFAULT_MISS_RATE = 0.05
"""ε: the share of requests whose result may be ready after the t_h chosen for it (L̂ + M late)."""
DEFAULT_ADAPTATION_RATE = 0.05
"""γ of adaptive conformal inference: how far one miss, or one request in time, moves α."""
CONFORMAL_MIN_SAMPLES = 3
"""Requests needed before the window's L̂ and conformal M replace the prior."""
DEFAULT_MARGIN_FLOOR_S = 0.010
"""Smallest margin (s): a window of near-identical samples does not prove zero uncertainty. 10 ms is
about 1 % of the Thor latency and half its P95 − P50 spread (21 ms); a judgement call, configurable."""


def _stage_row(timings: Mapping[str, float]) -> np.ndarray:
    """A request's stage durations (s) as a (len(STAGES),) array in STAGES order, validated."""
    if not isinstance(timings, Mapping):
        raise InvalidArgumentError(f"timings: expected a mapping of stage name to seconds, got {type(timings).__name__}")
    unknown = sorted(str(name) for name in timings if name not in _COLUMN)
    if unknown:
        raise InvalidArgumentError(f"timings: unknown stages {unknown}; the stages are {list(STAGES)}")
    missing = [name for name in STAGES if name not in timings]
    if missing:
        # A missing stage is not a zero: it would silently shorten the critical path.
        raise InvalidArgumentError(f"timings: missing stages {missing} (report 0.0 for a stage that took no time)")
    return np.array([non_negative(f"timings[{name!r}]", timings[name]) for name in STAGES])


def _critical_paths(rows: np.ndarray) -> np.ndarray:
    """Critical path (s) of each row of an (n, len(STAGES)) array (eq:criticalpath, then the
    serial stages of eq:estimated_prepare_latency)."""
    t_pred = rows[:, _PREDICTION_COLUMNS].sum(axis=1)
    t_geo = rows[:, _GEOMETRY_COLUMNS].sum(axis=1)
    return rows[:, _SERIAL_COLUMNS].sum(axis=1) + np.maximum(t_pred, t_geo)


def critical_path_s(timings: Mapping[str, float]) -> float:
    """One request's preparation time (s) from its measured stage durations (s):

        T_input + max(T_pred, T_geo) + T_head + T_output + T_planner + T_validation + T_communication

    with T_pred = rewrite + conditioning + backbone + feature_transfer
    (eq:predictive_branch_latency) and T_geo = geometry + geometry_transfer
    (eq:geometry_branch_latency): the two branches overlap (eq:criticalpath). ``timings`` must
    name every stage of ``STAGES`` and no other; each value finite and >= 0."""
    return float(_critical_paths(_stage_row(timings)[np.newaxis, :])[0])


@dataclass(frozen=True)
class LatencyEstimate:
    """An estimate of the preparation latency L̂ (eq:estimated_prepare_latency) and its margin M.

    ``L_hat_s``: L̂ (s). ``margin_s``: M >= 0 (s). ``p50_s``, ``p95_s``: quantiles of the
    critical path (s). ``stage_quantiles_s``: stage name -> (P50, P95) of that stage alone (s),
    for diagnosis only (they do not add up to L̂); empty when unknown. ``samples``: how many
    measured requests the estimate rests on. ``from_prior``: True when it is the configured prior,
    not the window."""

    L_hat_s: float
    margin_s: float
    p50_s: float
    p95_s: float
    stage_quantiles_s: Mapping[str, tuple[float, float]] = field(default_factory=dict, hash=False)
    samples: int = 0
    from_prior: bool = False
    alpha: float | None = None  # the adaptive conformal level's α when M is conformal

    def __post_init__(self) -> None:
        for name in ("L_hat_s", "margin_s", "p50_s", "p95_s"):
            object.__setattr__(self, name, non_negative(f"LatencyEstimate.{name}", getattr(self, name)))
        if self.p50_s > self.p95_s:
            raise InvalidArgumentError(f"LatencyEstimate: p50_s {self.p50_s} > p95_s {self.p95_s}")
        if isinstance(self.samples, bool) or not isinstance(self.samples, numbers.Integral) or self.samples < 0:
            raise InvalidArgumentError(f"LatencyEstimate.samples must be an integer >= 0, got {self.samples!r}")
        if not isinstance(self.stage_quantiles_s, Mapping):
            raise InvalidArgumentError("LatencyEstimate.stage_quantiles_s must be a mapping")
        quantiles = {}
        for name, pair in self.stage_quantiles_s.items():
            if name not in _COLUMN:
                raise InvalidArgumentError(f"LatencyEstimate.stage_quantiles_s: unknown stage {name!r}")
            if not isinstance(pair, (tuple, list)) or len(pair) != 2:
                raise InvalidArgumentError(f"LatencyEstimate.stage_quantiles_s[{name!r}] must be (p50_s, p95_s)")
            quantiles[name] = (non_negative(f"stage_quantiles_s[{name!r}][0]", pair[0]),
                               non_negative(f"stage_quantiles_s[{name!r}][1]", pair[1]))
        # Read-only, so that a frozen estimate cannot be changed through its mapping.
        object.__setattr__(self, "stage_quantiles_s", MappingProxyType(quantiles))
        object.__setattr__(self, "samples", int(self.samples))
        object.__setattr__(self, "from_prior", bool(self.from_prior))


def thor_flash_prior(margin_floor_s: float = DEFAULT_MARGIN_FLOOR_S) -> LatencyEstimate:
    """The default prior: DiffWAM-Flash on AGX Thor (tab:runtime_archived), L̂ = P50 = 1.080 s and
    M = (P95 − P50) + ``margin_floor_s``, so L̂ + M is the P95 plus the floor, the same rule as
    ``LatencyModel.estimate`` with its defaults. Only P50 and P95 are published, so the prior does
    not follow ``estimate_quantile``; no per-stage values are published either.

    Caveat: these are model-pipeline latencies from a prepared image and model-ready instruction
    (sec:efficiency); rewriting, external communication, planning and validation are excluded, so
    the prior under-estimates the full preparation latency of eq:estimated_prepare_latency. Pass a
    measured prior to ``LatencyModel`` where one exists."""
    floor = non_negative("margin_floor_s", margin_floor_s)
    return LatencyEstimate(
        L_hat_s=THOR_FLASH_P50_S,
        margin_s=(THOR_FLASH_P95_S - THOR_FLASH_P50_S) + floor,
        p50_s=THOR_FLASH_P50_S,
        p95_s=THOR_FLASH_P95_S,
        samples=THOR_FLASH_SAMPLES,
        from_prior=True,
    )


class LatencyModel:
    """Online estimate of the preparation latency from the last ``window`` measured requests.

    ``estimate()`` gives L̂ = the ``estimate_quantile`` quantile (numpy's default linear
    interpolation) of the per-request critical paths (``critical_path_s``), not a sum of
    per-stage quantiles (sec:rewrite), and the margin M:

    * with ``miss_rate`` ε (default ``DEFAULT_MISS_RATE``): M = the conformal quantile of the
      residuals (critical path − L̂) at level (1 − α)(1 + 1/n) (their largest where that is 1 or
      more), plus ``margin_floor_s``. α starts at ε and follows ``observe``: a result ready after
      its t_h lowers it by γ(1 − ε), one in time raises it by γε (``adaptation_rate`` γ), so the
      long-run share of late results is ε whatever the latencies do (Gibbs & Candès 2021, whose
      bound is (1 + γ) / (γ T) after T requests);
    * with ``miss_rate`` None: M = max(0, Q_margin − L̂) + ``margin_floor_s``, Q_margin the
      ``margin_quantile`` quantile of the critical paths (P95 − P50 + floor with the defaults),
      from ``min_samples`` requests on (default ``DEFAULT_MIN_SAMPLES``, capped at ``window``;
      with a ``miss_rate``, ``CONFORMAL_MIN_SAMPLES``).

    Before that it returns ``prior`` (default ``thor_flash_prior(margin_floor_s)``) marked
    ``from_prior=True``."""

    def __init__(
        self,
        window: int = DEFAULT_WINDOW,
        prior: LatencyEstimate | None = None,
        estimate_quantile: float = 0.5,
        margin_quantile: float = 0.95,
        margin_floor_s: float = DEFAULT_MARGIN_FLOOR_S,
        min_samples: int | None = None,
        miss_rate: float | None = DEFAULT_MISS_RATE,
        adaptation_rate: float = DEFAULT_ADAPTATION_RATE,
    ) -> None:
        self.window = count("window", window, 1)
        self.estimate_quantile = probability("estimate_quantile", estimate_quantile)
        self.margin_quantile = probability("margin_quantile", margin_quantile)
        if self.margin_quantile < self.estimate_quantile:
            # M would always be just the floor: almost certainly swapped arguments.
            raise InvalidArgumentError(
                f"margin_quantile {self.margin_quantile} must be >= estimate_quantile {self.estimate_quantile}")
        self.margin_floor_s = non_negative("margin_floor_s", margin_floor_s)
        if miss_rate is not None:
            miss_rate = probability("miss_rate", miss_rate)
            if not 0.0 < miss_rate < 1.0:
                raise InvalidArgumentError(f"miss_rate must be in (0, 1), got {miss_rate}")
        if min_samples is None:
            min_samples = min(DEFAULT_MIN_SAMPLES if miss_rate is None else CONFORMAL_MIN_SAMPLES, self.window)
        self.min_samples = count("min_samples", min_samples, 1, self.window)
        self.miss_rate = miss_rate
        self.adaptation_rate = probability("adaptation_rate", adaptation_rate)
        self.alpha = miss_rate  # the conformal level's α, moved by observe()
        # Residuals (critical path - the L̂ before it) over at least 10 / ε requests: a 1 % quantile
        # needs more than the L̂ window's 64 to be more than its largest sample.
        residual_window = self.window if miss_rate is None else max(self.window, math.ceil(10.0 / miss_rate))
        self._residuals: deque[float] = deque(maxlen=residual_window)
        self.observed = 0
        self.missed = 0
        if prior is None:
            prior = thor_flash_prior(self.margin_floor_s)
        elif not isinstance(prior, LatencyEstimate):
            raise InvalidArgumentError(f"prior: expected a LatencyEstimate, got {type(prior).__name__}")
        self.prior = dataclasses.replace(prior, from_prior=True)
        self._rows: deque[np.ndarray] = deque(maxlen=self.window)

    def __len__(self) -> int:
        """Requests in the window now."""
        return len(self._rows)

    def record(self, timings: Mapping[str, float]) -> None:
        """Add one completed request's stage durations (s); the oldest drops out of a full window.
        Every stage of ``STAGES`` must be present, finite and >= 0, and no other name; a rejected
        request leaves the window unchanged."""
        row = _stage_row(timings)
        if self.miss_rate is not None and len(self._rows) >= self.min_samples:  # against the L̂ before it
            paths = _critical_paths(np.stack(self._rows))
            l_hat = float(np.quantile(paths, self.estimate_quantile))
            self._residuals.append(float(_critical_paths(row[np.newaxis, :])[0]) - l_hat)
        self._rows.append(row)

    def observe(self, missed: bool) -> None:
        """One request's result was ready after its t_h (``missed``) or in time: the adaptive
        conformal update of α (nothing without a ``miss_rate``)."""
        self.observed += 1
        self.missed += bool(missed)
        if self.miss_rate is not None:
            self.alpha += self.adaptation_rate * (self.miss_rate - float(bool(missed)))

    def _conformal_margin_s(self, paths: np.ndarray, l_hat: float) -> float:
        residuals = np.asarray(self._residuals) if len(self._residuals) >= len(paths) else paths - l_hat
        level = (1.0 - self.alpha) * (1.0 + 1.0 / len(residuals))
        quantile = float(np.max(residuals)) if level >= 1.0 else float(np.quantile(residuals, max(level, 0.0)))
        return max(0.0, quantile) + self.margin_floor_s

    def estimate(self) -> LatencyEstimate:
        """L̂, M and the quantiles from the window, or the prior while it holds fewer than
        ``min_samples`` requests."""
        if len(self._rows) < self.min_samples:
            return self.prior
        rows = np.stack(self._rows)
        paths = _critical_paths(rows)
        l_hat, q_margin, p50, p95 = np.quantile(paths, [self.estimate_quantile, self.margin_quantile, 0.5, 0.95])
        stage_p50, stage_p95 = np.quantile(rows, [0.5, 0.95], axis=0)
        if self.miss_rate is None:
            margin = max(0.0, float(q_margin - l_hat)) + self.margin_floor_s
        else:
            margin = self._conformal_margin_s(paths, float(l_hat))
        return LatencyEstimate(
            L_hat_s=float(l_hat),
            margin_s=margin,
            p50_s=float(p50),
            p95_s=float(p95),
            stage_quantiles_s={name: (float(stage_p50[i]), float(stage_p95[i])) for i, name in enumerate(STAGES)},
            samples=len(self._rows),
            from_prior=False,
            alpha=None if self.miss_rate is None else float(self.alpha),
        )


def flight_time_budget_s(u_s: float, e_s: float) -> float:
    """B = e − u (s), the remaining duration of the committed plan at request launch u
    (eq:flight_time_budget). ``e_s`` >= ``u_s``: a request launched after expiry has no budget."""
    u, e = finite("u_s", u_s), finite("e_s", e_s)
    if e < u:
        raise InvalidArgumentError(f"expiry e_s {e} is before launch u_s {u}")
    return e - u


def admit(
    L_hat_s: float, margin_s: float, reserve_s: float, u_s: float, e_s: float
) -> tuple[bool, tuple[float, float] | None]:
    """The admission test of eq:budget: admit iff L̂ + M + R <= B with B = e − u
    (eq:flight_time_budget). Returns (True, (u + L̂ + M, e − R)), the window for the handoff time
    t_h, or (False, None).

    ``L_hat_s``, ``margin_s``, ``reserve_s``: L̂, M, R >= 0 (s); R from
    ``diffwam_exec.planning.fallback.reserve_s``, or 0 only when the committed plan already ends at rest.
    ``u_s``, ``e_s``: request launch and committed-plan expiry on the executor's clock (s), e >= u.

    In exact arithmetic eq:budget and u + L̂ + M <= e − R are the same condition; in floating point
    they can differ by an ulp, so both must hold and an admitted window is never empty."""
    l_hat = non_negative("L_hat_s", L_hat_s)
    margin = non_negative("margin_s", margin_s)
    reserve = non_negative("reserve_s", reserve_s)
    budget = flight_time_budget_s(u_s, e_s)
    u, e = float(u_s), float(e_s)
    earliest, latest = u + l_hat + margin, e - reserve
    if l_hat + margin + reserve <= budget and earliest <= latest:
        return True, (earliest, latest)
    return False, None


def uncovered_time_s(d_s: float, B_s: float) -> float:
    """g = max(0, d − B) (s), how far a completed preparation of duration d = r − u overran the
    committed plan's expiry (eq:uncovered_time). g = 0 says only that preparation ended by e, not
    that the handoff was met or the proposal accepted. ``d_s``, ``B_s`` >= 0 (B = e − u with
    e >= u, as ``flight_time_budget_s`` gives it)."""
    d = non_negative("d_s", d_s)
    budget = non_negative("B_s", B_s)
    return max(0.0, d - budget)
