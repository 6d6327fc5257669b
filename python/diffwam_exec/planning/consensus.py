"""Consistency between consecutive proposals (ours: smooth flight under imperfect proposals).

A learned model's consecutive proposals disagree by a few decimetres about the path (DiffWAM's
trajectory RMSE is about 0.35 m), independently each time. Following each new proposal exactly
moves the plan by that much at every handoff, every 1-2 s, and the transitions that absorb it
carry most of a flight's integral of |j|^2. Averaging overlapping chunks in time (ACT's temporal
ensembling) smooths that but also averages speeds, and lags whenever the speed changes (from a
hover it halves the first cruise). Here the new proposal keeps its own timing and speed; only
its offset *across* the path, measured against the previous proposal where both cover the same
ground, is kept in part:

    p'_k = p_k + w d(t_k),   d = the straight-line fit in time of (closest point of the previous
                              proposal's path) - p_k, over the samples that have one, no longer
                              than the largest offset measured

* Across, not along: the closest point of a path lies across it from the sample, so a proposal
  that is only early or late along the same path (the vehicle's progress, the proposal's own
  timing) gets no correction at all; samples whose closest point is an end of the compared
  stretch (past where the previous proposal ends, or beyond its +- ``window_s`` around the same
  time, so that an orbit's far side never counts) compare nothing and take the fit's value.
* A straight line in time: the correction adds at most a constant velocity, never an acceleration
  or jerk that would push the proposal against its limits (and slow it when retimed to them).
  Over a compared stretch shorter than ``min_span_s`` its mean instead; extrapolated past the
  stretch, shortened where it would move a sample further than the largest offset measured
  (the only place it bends).
* With w = 0.7 each new proposal moves the path 30 % as far as it disagrees: an exponential
  average of the proposals' offsets over the last few (for independent errors of variance
  sigma^2, the step between plans has variance (1 - w)^2 2 / (1 + w) sigma^2: sigma^2 / 9.4,
  against 2 sigma^2 uncorrected and sigma^2 / 3 at w = 0.5), without a time lag along the
  path. The price: a real shift of the model's estimate (under ``max_disagreement_m``) is
  followed w / (1 - w) = 2.3 proposals late on average, about 2.8 s at DiffWAM-Flash's
  cadence. Why 0.7, measured: docs/DESIGN.md section 6.
* Only within one mission stage (a new stage is a new intention) and only while the two disagree
  by less than ``max_disagreement_m``: a larger disagreement is a change of mind, not corrected.
  ``weight`` 0 turns the correction and the measurement off.

The measured disagreement also tells the handoff planner how far to spread the transition
(``HandoffConfig.disagreement_threshold_m``): the jerk of absorbing an offset d over T grows as
d^2 / T^5, so a proposal that disagrees, a change of mind included, is also offered joins further
along, with its timing unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diffwam_exec.core import SAMPLE, Reference
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.planning.lifting import LiftedProposal, translated


MIN_STEP_S = 0.01
"""The finest sampling of the previous path (each new sample is compared with every segment
within +- ``window_s``: 39 x 600 at this step)."""


@dataclass(frozen=True)
class ConsensusConfig:
    """How much of the previous proposal's path a new one keeps (SI units); ``weight`` 0 turns it off."""

    weight: float = 0.7               # w: share of the cross-path offset to the previous proposal kept
    max_disagreement_m: float = 1.5   # a larger offset anywhere is a change of mind: no correction
    window_s: float = 3.0             # a sample is compared with the previous path within this of its time
    step_s: float = 0.05              # the previous path is sampled this finely (at least MIN_STEP_S)
    min_span_s: float = 1.0           # a compared stretch shorter than this gets its mean offset, not a line

    def __post_init__(self) -> None:
        if not (0.0 <= self.weight < 1.0):
            raise InvalidArgumentError(f"ConsensusConfig.weight must be in [0, 1), got {self.weight}")
        for name in ("max_disagreement_m", "window_s", "step_s", "min_span_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidArgumentError(f"ConsensusConfig.{name} must be finite and positive, got {value}")
        if self.step_s < MIN_STEP_S:
            raise InvalidArgumentError(f"ConsensusConfig.step_s must be at least {MIN_STEP_S} s, got {self.step_s}")


@dataclass(frozen=True)
class Consensus:
    """The outcome: ``lifted`` (the corrected proposal, or the one given when nothing applied),
    ``disagreement_m`` (the largest cross-path offset measured; 0 when nothing was compared, the
    weight is 0 or the two do not overlap in time) and ``applied``."""

    lifted: LiftedProposal
    disagreement_m: float
    applied: bool


def closest_on_polyline(points: np.ndarray, polyline: np.ndarray, first: np.ndarray,
                        last: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point (N, 3), the closest point on the polyline (M, 3) among segments
    ``first[i] <= j < last[i]``: (closest points (N, 3), segment index (N,), fraction along it (N,))."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    u = np.clip(np.einsum("nmj,mj->nm", points[:, None, :] - a[None], ab) / length2, 0.0, 1.0)
    closest = a[None] + u[..., None] * ab[None]
    distance2 = np.sum((closest - points[:, None, :]) ** 2, axis=2)
    j = np.arange(a.shape[0])[None, :]
    distance2 = np.where((j >= first[:, None]) & (j < last[:, None]), distance2, np.inf)
    best = np.argmin(distance2, axis=1)
    rows = np.arange(points.shape[0])
    return closest[rows, best], best, u[rows, best]


def consensus_with(lifted: LiftedProposal, times_s: np.ndarray, previous: Reference,
                   config: ConsensusConfig = ConsensusConfig()) -> Consensus:
    """``lifted`` corrected towards ``previous`` (the proposal the committed plan retained, as
    flown: shifted and retimed) by the module's rule. ``times_s`` (N,): the times the samples will
    be flown at (``lifted.times_s``, or later where the proposal was slowed to the limits).
    Positions change; times and yaws do not."""
    times_s = np.asarray(times_s, dtype=np.float64)
    if times_s.shape != lifted.times_s.shape:
        raise InvalidArgumentError(f"times_s must be {lifted.times_s.shape}, got {times_s.shape}")
    unchanged = Consensus(lifted, 0.0, False)
    if config.weight == 0.0 or times_s[-1] < previous.start_s or times_s[0] > previous.expiry_s:
        return unchanged
    count = max(2, int(math.ceil((previous.expiry_s - previous.start_s) / config.step_s)) + 1)
    path_t = np.linspace(previous.start_s, previous.expiry_s, count)
    path = previous.evaluate_many(path_t)[:, SAMPLE.p]
    window = max(1, int(round(config.window_s / config.step_s)))
    centre = np.searchsorted(path_t, times_s)
    first = np.clip(centre - window, 0, count - 2)
    last = np.clip(centre + window, first + 1, count - 1)
    p = lifted.p_w_bk
    closest, segment, fraction = closest_on_polyline(p, path, first, last)
    offset = closest - p
    # At an end of the compared stretch the closest point is not across the path: no comparison.
    compared = ~(((segment == last - 1) & (fraction >= 1.0)) | ((segment == first) & (fraction <= 0.0)))
    if not compared.any():
        return unchanged
    disagreement = float(np.max(np.linalg.norm(offset[compared], axis=1)))
    if disagreement > config.max_disagreement_m:
        return Consensus(lifted, disagreement, False)
    t = times_s[compared]
    if t[-1] - t[0] < config.min_span_s:  # too short a stretch to fit a rate: its mean offset
        fitted = np.repeat(np.mean(offset[compared], axis=0)[None, :], times_s.shape[0], axis=0)
    else:
        design = np.stack([np.ones_like(t), t - t.mean()], axis=1)
        (constant, rate), *_ = np.linalg.lstsq(design, offset[compared], rcond=None)
        fitted = constant[None, :] + (times_s - t.mean())[:, None] * rate[None, :]
    # Extrapolated beyond the compared stretch the line must not move the path further than the
    # disagreement measured: each sample's correction is at most the largest offset compared.
    # (Scaling the line's rate down instead, to stay a line, kept less of the consensus: over 10
    # seeds 7 reversals on the demo against 3.)
    length = np.linalg.norm(fitted, axis=1)
    fitted *= np.minimum(1.0, disagreement / np.maximum(length, 1e-12))[:, None]
    shift = config.weight * fitted
    return Consensus(translated(lifted, shift), disagreement, True)


@dataclass(frozen=True)
class StopKept:
    """The outcome of ``stop_not_pulled_back``: ``lifted`` (stretched, or the one given) and
    ``moved_m``, how far its stop was moved forward (0: unchanged)."""

    lifted: LiftedProposal
    moved_m: float


def stop_not_pulled_back(lifted: LiftedProposal, committed: Reference, t_h: float, min_speed_m_s: float,
                         max_pullback_m: float) -> StopKept:
    """``lifted`` stretched along its path so that it stops no nearer than the committed plan
    does, when both come to rest and the new stop lies behind the committed one by less than
    ``max_pullback_m`` along the vehicle's horizontal motion at ``t_h``.

    A model's proposals disagree by a few decimetres about where a leg or a landing ends (each
    one estimates what is left). When the new stop lies behind where the vehicle, still braking,
    was already going to stop, following it turns the vehicle back at the end of every leg and
    over every pad (the flight-quality reversals of the square's corners and the landings with
    model-like proposals). The committed plan's stop was validated and is reachable smoothly, so
    the new proposal is made to end there instead:

        p'_k = p_k + d s_k u,   d = (stop of the committed plan - stop of the new one) . u,
                                s_k = the new path's horizontal arc length to sample k / in all

    with u the horizontal direction of motion at t_h. The start stays where the model put it,
    the stop moves by d along u, and the velocity scales along the path: it is still zero where
    the proposal comes to rest (no constant velocity added to a stop). Across the motion nothing
    changes (``consensus_with`` handles that). Only while the vehicle moves (at least
    ``min_speed_m_s`` at t_h) towards a committed stop ahead of it; a stop further on, or one
    much further back (a change of mind), is left alone. Positions change; times and yaws do not."""
    unchanged = StopKept(lifted, 0.0)
    at_h = committed.evaluate(t_h)
    end = committed.evaluate(committed.expiry_s)
    speed = float(np.linalg.norm(at_h[SAMPLE.v_horizontal]))
    p = lifted.p_w_bk
    if speed < min_speed_m_s or float(np.linalg.norm(end[SAMPLE.v_horizontal])) >= min_speed_m_s or len(lifted) < 2:
        return unchanged
    u = at_h[SAMPLE.v_horizontal] / speed
    # It comes to rest: at its end along the motion (a model's error may still move it across),
    # or somewhere on the way, though its error then moves it on slowly (one such stopped a
    # square's last leg 0.8 m behind the committed stop and turned the vehicle back 0.3 m).
    end_step_s = float(lifted.times_s[-1] - lifted.times_s[-2])
    if (abs(float((p[-1, 0:2] - p[-2, 0:2]) @ u)) >= min_speed_m_s * end_step_s
            and _first_stop(lifted, min_speed_m_s) is None):
        return unchanged  # the proposal does not come to rest
    if float((end[SAMPLE.p_horizontal] - at_h[SAMPLE.p_horizontal]) @ u) <= 0.0:
        return unchanged  # the committed stop is not ahead of the vehicle
    moved_m = float((end[SAMPLE.p_horizontal] - p[-1, 0:2]) @ u)
    if not (0.0 < moved_m < max_pullback_m):
        return unchanged
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p[:, 0:2], axis=0), axis=1))])
    fraction = arc / arc[-1] if arc[-1] > 1e-9 else np.ones_like(arc)
    shift = np.zeros((len(lifted), 3))
    shift[:, 0:2] = moved_m * fraction[:, None] * u[None, :]
    return StopKept(translated(lifted, shift), moved_m)


APPROACH_S = 1.0
"""``no_retreat_after_rest`` takes the direction of approach from up to this long before the stop (s)."""


def _first_stop(lifted: LiftedProposal, min_speed_m_s: float) -> int | None:
    """The sample that begins the first step slower than ``min_speed_m_s`` (horizontal) after
    one at least that fast; None if there is none."""
    if len(lifted) < 3:
        return None
    p = lifted.p_w_bk[:, 0:2]
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(lifted.times_s)  # over each step
    moving = np.nonzero(speed >= min_speed_m_s)[0]
    if moving.size == 0:
        return None
    slow = np.nonzero(speed[moving[0]:] < min_speed_m_s)[0]
    return None if slow.size == 0 else int(moving[0] + slow[0])


def no_retreat_after_rest(lifted: LiftedProposal, min_speed_m_s: float, max_retreat_m: float) -> StopKept:
    """``lifted`` held from creeping back where it comes to rest: after the first sample at
    which its horizontal speed falls below ``min_speed_m_s`` (having been at least that), no
    sample lies behind that stop along the direction it approached it from,

        p'_k = p_k - min(0, (p_k - p_stop) . u) u     for every k after the stop,

    with u the horizontal direction from ``APPROACH_S`` before the stop to the stop. Only when
    the proposal would go back by less than ``max_retreat_m``: further is a motion the model
    means (a leg flown back), not the drift of its error.

    A model's proposal that ends a leg does not come to rest exactly: its error (smooth in time,
    growing to the horizon) moves it on after the stop, and half the time back. Flown, that is a
    reversal at 0.2-0.3 m/s at a square's corner (one of ten model-like flights). Across the
    approach, and onwards along it, nothing changes; times and yaws do not. ``moved_m``: the
    largest distance a sample was moved (0: unchanged)."""
    unchanged = StopKept(lifted, 0.0)
    t, p = lifted.times_s, lifted.p_w_bk
    stop = _first_stop(lifted, min_speed_m_s)
    if stop is None:
        return unchanged  # it never comes to rest
    before = min(int(np.searchsorted(t, t[stop] - APPROACH_S)), stop)  # up to APPROACH_S before
    approach = p[stop, 0:2] - p[before, 0:2]
    if float(np.linalg.norm(approach)) < 1e-6:
        return unchanged
    u = approach / np.linalg.norm(approach)
    along = (p[stop + 1:, 0:2] - p[stop, 0:2]) @ u
    retreat_m = float(-np.min(along))
    if not (0.0 < retreat_m < max_retreat_m):
        return unchanged
    shift = np.zeros((len(lifted), 3))
    shift[stop + 1:, 0:2] = -np.minimum(along, 0.0)[:, None] * u[None, :]
    return StopKept(translated(lifted, shift), retreat_m)
