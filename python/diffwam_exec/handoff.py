"""Handoff planning: from a committed reference and a new lifted proposal to a validated new
reference, or a machine-readable rejection (paper sec:handoff).

    plan id check -> Phi at t_h (eq:prospective_state) -> proposal within limits (retimed if not)
    -> progress-aware covered prefix -> candidate (connection index, duration) pairs, each
    duration at least ruckig's time-optimal bound -> transition QP per candidate (core)
    -> best feasible -> transition + retained proposal -> acceptance checks on the assembly.

The retained proposal keeps its order and its own timing; only its start moves, by
``timing_shift_s`` = (t_h + T) - (the connection sample's nominal time), which the candidate cost
penalises. A prefix is skipped only as far as ``progress.covered_prefix`` allows.
"""

from __future__ import annotations

import math

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from diffwam_exec import core
from diffwam_exec.core import Reference
from diffwam_exec.errors import CoreError
from diffwam_exec.fallback import MotionState, minimum_duration
from diffwam_exec.lifting import LiftedProposal
from diffwam_exec.limits import MotionLimits
from diffwam_exec.progress import ProgressConfig, covered_prefix
from diffwam_exec.state_estimation import StateEstimate
from diffwam_exec.trajectory import (
    ContinuityTolerance,
    PredictedState,
    TrackingModel,
    concatenate,
    phi,
    reference_from_lifted_proposal,
)

# Machine-readable rejection reasons.
PLAN_SUPERSEDED = "plan_superseded"                # the plan it was built on is no longer committed
HANDOFF_OUTSIDE_PLAN = "handoff_outside_committed"  # t_h (or the estimate's t_s) not inside the committed plan
TRACKING_ERROR = "tracking_error"                  # predicted state incompatible with tau^-(t_h)
NO_CONNECTION = "no_connection"                    # nothing of the proposal left to connect to
NO_FEASIBLE_TRANSITION = "no_feasible_transition"  # every candidate's QP infeasible or unsolved
CONTINUITY = "continuity"                          # residual at t_h or the connection above tolerance
LIMITS = "limits"                                  # the assembled reference exceeds a limit
CAPTURE_UNCOVERED = "capture_before_known_plans"   # the capture predates every plan kept: progress unknown
BELOW_FLOOR = "below_floor"                        # the assembled reference goes below the ground's clearance


@dataclass(frozen=True)
class HandoffConfig:
    """Options of handoff planning (SI units)."""

    limits: MotionLimits = field(default_factory=MotionLimits)
    tracking_weight: float = 1.0             # 1/s^6: distance to the blend against jerk energy
    bound_samples: int = 20                  # limit checks per axis inside the QP
    continuous_acceleration: bool = True
    connection_offsets: tuple[int, ...] = (1, 4, 9, 15)  # connection samples tried after the covered prefix
    duration_factors: tuple[float, ...] = (1.3,)  # times ruckig's lower bound, besides the nominal
    min_duration_s: float = 0.2
    qp_limit_margin: float = 0.03            # the QP bounds limits at samples only: keep this much inside
    timing_weight: float = 2.0               # cost per s^2 of moving the proposal's timing
    acceleration_jump_weight: float = 20.0   # cost per (m/s^2)^2 of a p+v-only join's acceleration jump
    tracking_tolerance_m: float = 1.0        # |p~_h - p^-(t_h)| allowed beyond 3 sigma
    tracking_tolerance_m_s: float = 1.0
    tracking_sigmas: float = 3.0
    estimate_age_tolerance_s: float = 0.1    # how far the estimate may predate the committed plan
    continuity_tolerance: float = 1e-9       # m, m/s, m/s^2 at t_h and at the connection
    validation_step_s: float = 0.01          # dense check of the assembled reference
    floor_down_m: float = math.inf           # NED down no plan may go below (the ground less a clearance)
    limit_slack: float = 1e-6                # relative
    allow_prefix_skip: bool = True           # the task context allows skipping a covered prefix
    max_velocity_ratio: float = 3.0          # a proposal faster than this x the velocity limits is refused, not slowed
    progress: ProgressConfig = field(default_factory=ProgressConfig)


@dataclass(frozen=True)
class HandoffPlan:
    """The outcome: ``accepted`` with ``reference`` (the new plan from t_h: transition then the
    retained proposal), or a rejection ``reason`` (one of the module's constants) and ``detail``."""

    accepted: bool
    reason: str | None
    detail: str
    t_handoff_s: float
    reference: Reference | None = None
    predicted_state: PredictedState | None = None
    covered_index: int = 0
    connection_index: int | None = None
    transition_duration_s: float | None = None
    minimum_duration_s: float | None = None
    timing_shift_s: float | None = None
    proposal_speed_factor: float = 1.0
    acceleration_continuous: bool | None = None
    candidates_tried: int = 0
    transition_info: dict | None = None
    residuals: dict = field(default_factory=dict)


def _peaks(reference: Reference, step_s: float) -> tuple[np.ndarray, float]:
    """(3, 4): peak |v|, |a|, |j| (rows) per axis north, east, down, yaw (columns) over the span,
    sampled every ``step_s`` and at the expiry; and the largest NED down (m) of those samples."""
    # arange's last value can round past the expiry: clip it back inside the span.
    times = np.minimum(np.append(np.arange(reference.start_s, reference.expiry_s, step_s), reference.expiry_s),
                       reference.expiry_s)
    samples = reference.evaluate_many(times)
    lowest_down = float(samples[:, 2].max())
    samples = np.abs(samples)
    yaw = np.abs(reference.axis_derivatives_many(times, 3))
    peaks = np.empty((3, 4))
    peaks[:, :3] = [samples[:, 3:6].max(0), samples[:, 6:9].max(0), samples[:, 9:12].max(0)]
    peaks[:, 3] = yaw[:, 1:4].max(0)
    return peaks, lowest_down


def _within_limits(reference: Reference, limits: MotionLimits, step_s: float, slack: float,
                   floor_down_m: float = math.inf) -> tuple[str, str]:
    """("", "") when ``reference`` keeps every limit and stays above ``floor_down_m`` (NED down),
    else the rejection reason (LIMITS or BELOW_FLOOR) and what broke it."""
    peaks, lowest_down = _peaks(reference, step_s)
    if lowest_down > floor_down_m:
        return BELOW_FLOOR, f"the plan goes down to NED z {lowest_down:.3f} m, below the floor at {floor_down_m:.3f} m"
    bounds = np.array([limits.velocity, limits.acceleration, limits.jerk])
    over = peaks > bounds * (1.0 + slack)
    if not over.any():
        return "", ""
    kind, axis = np.argwhere(over)[0]
    names = (("velocity", "m/s"), ("acceleration", "m/s^2"), ("jerk", "m/s^3"))
    return LIMITS, (f"{('north', 'east', 'down', 'yaw')[axis]} {names[kind][0]} peaks at {peaks[kind, axis]:.6g} "
                    f"{names[kind][1]}, limit {bounds[kind, axis]:.6g}")


def _within_limits_factor(peaks: np.ndarray, limits: MotionLimits) -> float:
    """The speed factor (<= 1) that brings a reference with these ``_peaks`` inside the limits
    when retimed."""
    with np.errstate(divide="ignore"):  # a zero peak allows any speed
        factors = [np.min(limits.velocity / peaks[0]), np.sqrt(np.min(limits.acceleration / peaks[1])),
                   np.cbrt(np.min(limits.jerk / peaks[2]))]
    return float(min(1.0, *factors))


def tracking_mismatch(predicted: PredictedState, committed: Reference, config: HandoffConfig) -> str:
    """Why ``predicted`` (with its covariance) is incompatible with ``committed`` at its time, or
    "" when it is compatible: position and velocity within the tolerances plus k sigma."""
    reference_state = committed.evaluate(predicted.t_s)
    for name, rows, tolerance, unit in (("position", slice(0, 3), config.tracking_tolerance_m, "m"),
                                        ("velocity", slice(3, 6), config.tracking_tolerance_m_s, "m/s")):
        error = np.linalg.norm(predicted.s[rows] - reference_state[rows])
        sigma = np.sqrt(max(np.linalg.eigvalsh(predicted.P[rows, rows]).max(), 0.0))
        allowed = tolerance + config.tracking_sigmas * sigma
        if error > allowed:
            return f"predicted {name} error {error:.3g} {unit} at t_h exceeds {allowed:.3g} {unit}"
    return ""


def _continuity_residuals(before: Reference, after: Reference, t_s: float) -> np.ndarray:
    """|p|, |v|, |a| jumps (3,) between two references at t_s (NED axes)."""
    a, b = before.evaluate(t_s), after.evaluate(t_s)
    return np.array([np.linalg.norm(a[0:3] - b[0:3]), np.linalg.norm(a[3:6] - b[3:6]), np.linalg.norm(a[6:9] - b[6:9])])


def _executed_motion(committed: Reference, earlier_plans: Sequence[Reference], t_capture_s: float,
                     t_h: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples (times, core samples) of the motion flown on [t_n, t_h]: each time from the plan
    in force then (the latest-starting one that covers it). Times before every plan's start are
    dropped, so the samples start at t_n only when the plans reach back to it."""
    plans = sorted([committed, *earlier_plans], key=lambda plan: plan.start_s)
    t_from = max(t_capture_s, plans[0].start_s)
    times = np.linspace(t_from, t_h, 50) if t_h > t_from else np.array([t_from, t_from + 1e-6])
    samples = np.empty((times.shape[0], 14))
    for plan in plans:  # later plans overwrite earlier ones from their start on
        inside = times >= plan.start_s
        if np.any(inside):
            samples[inside] = plan.evaluate_many(np.minimum(times[inside], plan.expiry_s))
    return times, samples


def plan_handoff(committed: Reference, committed_plan_id: int, planned_against_id: int, lifted: LiftedProposal,
                 t_handoff_s: float, estimate: StateEstimate, model: TrackingModel,
                 config: HandoffConfig = HandoffConfig(), earlier_plans: Sequence[Reference] = ()) -> HandoffPlan:
    """Plans the handoff at ``t_handoff_s`` from ``committed`` to ``lifted`` (see the module doc).

    ``earlier_plans``: the plans committed before ``committed`` (any order), which the vehicle
    flew between the capture time and ``committed``'s start when the capture predates it: the
    executed motion since capture is read from the plan in force at each time."""
    t_h = float(t_handoff_s)

    def reject(reason: str, detail: str, **known) -> HandoffPlan:
        return HandoffPlan(False, reason, detail, t_h, **known)

    if planned_against_id != committed_plan_id:
        return reject(PLAN_SUPERSEDED, f"planned against plan {planned_against_id}, plan {committed_plan_id} is committed")
    # An estimate a little older than a just-activated plan is propagated from the plan's start.
    t_s = max(estimate.t_s, committed.start_s)
    if estimate.t_s < committed.start_s - config.estimate_age_tolerance_s or not (t_s <= t_h <= committed.expiry_s):
        return reject(HANDOFF_OUTSIDE_PLAN, f"need start {committed.start_s:.3f} <= t_s {estimate.t_s:.3f} <= "
                      f"t_h {t_h:.3f} <= expiry {committed.expiry_s:.3f}")
    predicted = phi(estimate.s, estimate.P, t_s, committed, model, t_h)
    mismatch = tracking_mismatch(predicted, committed, config)
    if mismatch:
        return reject(TRACKING_ERROR, mismatch, predicted_state=predicted)

    # The proposal as a reference, slowed down (path unchanged) if it asks for more than the limits.
    proposal = reference_from_lifted_proposal(lifted)
    peaks, _ = _peaks(proposal, config.validation_step_s)
    velocity_ratio = float(np.max(peaks[0] / config.limits.velocity))
    if velocity_ratio > config.max_velocity_ratio:
        # Far outside the limits: not a motion the model meant at a slower pace, but a bad proposal.
        return reject(LIMITS, f"the proposal is {velocity_ratio:.1f}x as fast as the velocity limits "
                      f"(refused beyond {config.max_velocity_ratio:g}x)", predicted_state=predicted)
    speed_factor = _within_limits_factor(peaks, config.limits)
    proposal_times = lifted.times_s
    if speed_factor < 1.0:
        speed_factor *= 0.98  # margin for peaks between the dense samples
        proposal = proposal.retimed(speed_factor)
        proposal_times = lifted.t_capture_s + (lifted.times_s - lifted.t_capture_s) / speed_factor

    # Progress: what of the proposal the motion since the capture time has already covered.
    executed_t, executed = _executed_motion(committed, earlier_plans, lifted.t_capture_s, t_h)
    if executed_t[0] > lifted.t_capture_s + 1e-9:
        return reject(CAPTURE_UNCOVERED, f"capture at {lifted.t_capture_s:.3f} s, the plans kept start at "
                      f"{executed_t[0]:.3f} s", predicted_state=predicted)
    alignment = covered_prefix(executed_t, executed[:, 0:3], executed[:, 12], proposal_times, lifted.p_w_bk,
                               lifted.yaw_ned_rad, config.allow_prefix_skip, config.progress)
    covered = alignment.covered_index
    last = len(proposal_times) - 2  # keep at least one proposal segment after the connection
    # Spread out, so that one of them lies about where the vehicle's own motion carries it.
    candidates = [covered + offset for offset in config.connection_offsets if covered + offset <= last]
    if not candidates:
        return reject(NO_CONNECTION, f"the executed motion covers the proposal up to sample {covered}",
                      predicted_state=predicted, covered_index=covered, proposal_speed_factor=speed_factor)

    limits = config.limits
    inside = 1.0 - config.qp_limit_margin
    settings = core.transition_settings(inside * limits.velocity, inside * limits.acceleration, inside * limits.jerk,
                                        config.tracking_weight, config.bound_samples, config.continuous_acceleration)
    start = MotionState.from_reference(committed, t_h)
    best = None
    tried = 0
    last_failure = ""
    for k in candidates:
        t_connection = float(proposal_times[k])
        target = MotionState.from_reference(proposal, t_connection)
        try:
            t_min = minimum_duration(start, target, limits)
        except CoreError as error:
            last_failure = f"sample {k}: no time-optimal profile ({error})"
            continue
        # Durations: the one that keeps the proposal's own timing (no shift), and multiples of the
        # physical lower bound longer than it (a shorter transition than the nominal one only
        # moves the proposal earlier); never below the bound.
        nominal = t_connection - t_h
        durations = sorted({max(config.min_duration_s, t_min, d) for d in
                            [nominal, *(factor * t_min for factor in config.duration_factors if factor * t_min > nominal)]})
        for duration in durations:
            shift = t_h + duration - t_connection
            shifted = proposal.shifted(shift)
            tried += 1
            try:
                transition, info = core.plan_transition(committed, shifted, t_h, duration, settings)
            except CoreError as error:
                last_failure = f"sample {k}, {duration:.3f} s: {error.message}"
                continue
            cost = info["objective"] + config.timing_weight * shift**2
            if not info["acceleration_continuous"]:
                jumps = [np.linalg.norm(committed.evaluate(t_h)[6:9] - transition.evaluate(t_h)[6:9]),
                         np.linalg.norm(transition.evaluate(t_h + duration)[6:9] - shifted.evaluate(t_h + duration)[6:9])]
                cost += config.acceleration_jump_weight * max(jumps) ** 2
            if best is None or cost < best[0]:
                best = (cost, k, duration, t_min, shift, shifted, transition, info)
    if best is None:
        return reject(NO_FEASIBLE_TRANSITION, last_failure or "no candidate", predicted_state=predicted,
                      covered_index=covered, candidates_tried=tried, proposal_speed_factor=speed_factor)

    _, k, duration, t_min, shift, shifted, transition, info = best
    known = dict(predicted_state=predicted, covered_index=covered, connection_index=k, transition_duration_s=duration,
                 minimum_duration_s=t_min, timing_shift_s=shift, proposal_speed_factor=speed_factor,
                 acceleration_continuous=info["acceleration_continuous"], candidates_tried=tried, transition_info=info)
    t_connection = t_h + duration
    retained = shifted.sliced(t_connection, shifted.expiry_s)
    acceleration_tolerance = config.continuity_tolerance if info["acceleration_continuous"] else np.inf
    try:
        new_reference = concatenate(transition, retained, ContinuityTolerance(
            config.continuity_tolerance, config.continuity_tolerance, acceleration_tolerance, 1e-9, np.inf))
    except CoreError as error:
        return reject(CONTINUITY, f"at the connection: {error.message}", **known)

    # Acceptance: continuity at t_h and at the connection, limits everywhere on the new plan.
    at_handoff = _continuity_residuals(committed, new_reference, t_h)
    at_connection = _continuity_residuals(transition, retained, t_connection)
    residuals = {"handoff": at_handoff.tolist(), "connection": at_connection.tolist()}
    derivatives = 3 if info["acceleration_continuous"] else 2
    for where, values in (("t_h", at_handoff), ("connection", at_connection)):
        if np.any(values[:derivatives] > config.continuity_tolerance):
            return reject(CONTINUITY, f"residual at {where}: {values[:derivatives].tolist()}", residuals=residuals, **known)
    reason, detail = _within_limits(new_reference, limits, config.validation_step_s, config.limit_slack,
                                    config.floor_down_m)
    if reason:
        return reject(reason, detail, residuals=residuals, **known)
    return HandoffPlan(True, None, "accepted", t_h, reference=new_reference, residuals=residuals, **known)
