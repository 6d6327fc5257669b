"""Handoff planning: from a committed reference and a new lifted proposal to a validated new
reference, or a machine-readable rejection (paper sec:handoff).

    plan id check -> Phi at t_h (eq:prospective_state) -> proposal within limits (retimed if not)
    -> (ours) consensus with the previous proposal, its stop never nearer than the committed one's
    -> progress-aware covered prefix -> candidate (connection index, duration) pairs, each
    duration at least ruckig's time-optimal bound (ours: also the proposal delayed) -> transition
    QP per candidate (core)
    -> reversal checks per candidate (``reversal.turns_back``: refused behind the vehicle or flying
    backwards, sharp turns ranked last) -> best feasible -> transition + retained proposal
    -> acceptance checks on the assembly.

The retained proposal keeps its order and its own timing; only its start moves, by
``timing_shift_s`` = (t_h + T) - (the connection sample's nominal time), which the candidate cost
penalises. A prefix is skipped only as far as ``progress.covered_prefix`` allows. The options,
the outcome and the reasons are in ``handoff_config``, the reversal checks in ``reversal``.
"""

from __future__ import annotations

import math

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from diffwam_exec import core
from diffwam_exec.planning.consensus import consensus_with, no_retreat_after_rest, stop_not_pulled_back
from diffwam_exec.core import SAMPLE, Reference
from diffwam_exec.errors import CoreError, InvalidArgumentError
from diffwam_exec.planning.fallback import MotionState, brake_and_hold, minimum_duration
from diffwam_exec.planning.lifting import LiftedProposal, above_floor, below_ceiling
from diffwam_exec.planning.limits import MotionLimits
from diffwam_exec.planning.progress import covered_prefix
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import (
    ContinuityTolerance,
    PredictedState,
    TrackingModel,
    concatenate,
    phi,
    reference_from_lifted_proposal,
)
from diffwam_exec.planning.handoff_config import (
    BELOW_FLOOR,
    CAPTURE_UNCOVERED,
    CONTINUITY,
    ENSEMBLE_RAMP_S,
    HANDOFF_OUTSIDE_PLAN,
    HANDOFF_POLICIES,
    HandoffConfig,
    HandoffPlan,
    LIMITS,
    NO_CONNECTION,
    NO_FEASIBLE_TRANSITION,
    PLAN_SUPERSEDED,
    REVERSAL,
    TRACKING_ERROR,
)
from diffwam_exec.planning.reversal import first_sample_ahead, MotionAtHandoff, needless_reversal, turns_back


def _within_limits(reference: Reference, limits: MotionLimits, slack: float,
                   floor_down_m: float = math.inf) -> tuple[str, str]:
    """("", "") when ``reference`` keeps every limit and stays above ``floor_down_m`` (NED down),
    exactly, else the rejection reason (LIMITS or BELOW_FLOOR) and what broke it. Exactly:
    ``Reference.extrema`` in the core, at each polynomial piece's ends and the roots of the next
    derivative (a sampled grid misses a cubic spline's acceleration peaks, on its knots)."""
    peaks, _, lowest_down = reference.extrema()  # (3, 4): peak |v|, |a|, |j| per axis N, E, D, yaw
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


def _within_limits_factor(peaks: np.ndarray, limits: MotionLimits, scale: float = 1.0) -> float:
    """The speed factor (<= 1) that brings a reference with these peaks (``Reference.extrema``) inside ``scale`` x
    the limits when retimed."""
    with np.errstate(divide="ignore"):  # a zero peak allows any speed
        factors = [np.min(scale * limits.velocity / peaks[0]), np.sqrt(np.min(scale * limits.acceleration / peaks[1])),
                   np.cbrt(np.min(scale * limits.jerk / peaks[2]))]
    return float(min(1.0, *factors))


def tracking_mismatch(predicted: PredictedState, committed: Reference, config: HandoffConfig) -> str:
    """Why ``predicted`` (with its covariance) is incompatible with ``committed`` at its time, or
    "" when it is compatible: position and velocity within the tolerances plus k sigma, after the
    lag the tracking model expects (``PredictedState.lag``: a vehicle following its setpoints
    late is tracking them, not off them)."""
    reference_state = committed.evaluate(predicted.t_s)[SAMPLE.state] + predicted.lag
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
    return np.array([np.linalg.norm(a[SAMPLE.p] - b[SAMPLE.p]), np.linalg.norm(a[SAMPLE.v] - b[SAMPLE.v]), np.linalg.norm(a[SAMPLE.a] - b[SAMPLE.a])])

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


def ensembled(lifted: LiftedProposal, committed: Reference) -> LiftedProposal:
    """The "ensemble" policy's proposal: at each sample time inside the committed plan, the body
    position and yaw averaged with the committed plan's (ACT's weights exp(-m i) with m = 0.01 are
    an equal share for two chunks), the committed plan's weight ramped to zero over its last
    ``ENSEMBLE_RAMP_S``."""
    t = lifted.times_s
    inside = (t >= committed.start_s) & (t <= committed.expiry_s)
    weight = np.zeros_like(t)
    ramp = np.clip((committed.expiry_s - t) / ENSEMBLE_RAMP_S, 0.0, 1.0)
    weight[inside] = 0.5 * ramp[inside]
    old = committed.evaluate_many(np.clip(t, committed.start_s, committed.expiry_s))
    T_w_bk = np.array(lifted.T_w_bk, copy=True)
    T_w_bk[:, :3, 3] = (1.0 - weight[:, None]) * lifted.p_w_bk + weight[:, None] * old[:, SAMPLE.p]
    new_yaw = np.unwrap(lifted.yaw_ned_rad)
    old_yaw = new_yaw + np.angle(np.exp(1j * (old[:, SAMPLE.yaw] - new_yaw)))  # the committed yaw nearest each new one
    yaw = (1.0 - weight) * new_yaw + weight * old_yaw
    for array in (T_w_bk, yaw):
        array.setflags(write=False)
    return replace(lifted, T_w_bk=T_w_bk, yaw_ned_rad=yaw)


@dataclass(frozen=True)
class _Slowed:
    """A proposal as a reference within the limits: ``reference`` (None when it is more than
    ``max_velocity_ratio`` too fast), the ``speed_factor`` it was retimed by (<= 1), the
    ``times_s`` its samples are flown at, and its ``velocity_ratio`` to the limits before."""

    reference: Reference | None
    speed_factor: float
    times_s: np.ndarray
    velocity_ratio: float


def _slowed_to_limits(lifted: LiftedProposal, config: HandoffConfig) -> _Slowed:
    """The proposal as a reference, slowed down (path unchanged) if it asks for more than the limits."""
    proposal = reference_from_lifted_proposal(lifted)
    peaks, _, _ = proposal.extrema()
    velocity_ratio = float(np.max(peaks[0] / config.limits.velocity))
    if velocity_ratio > config.max_velocity_ratio:
        return _Slowed(None, 0.0, lifted.times_s, velocity_ratio)
    # Inside the QP's own margin: the transition must meet the proposal's velocity and acceleration
    # at the connection within bounds qp_limit_margin tighter than the limits.
    speed_factor = _within_limits_factor(peaks, config.limits, 1.0 - config.qp_limit_margin)
    times_s = lifted.times_s
    if speed_factor < 1.0:
        speed_factor *= 1.0 - 1e-9  # the peaks are exact: only rounding to keep inside
        proposal = proposal.retimed(speed_factor)
        times_s = lifted.t_capture_s + (lifted.times_s - lifted.t_capture_s) / speed_factor
    return _Slowed(proposal, speed_factor, times_s, velocity_ratio)


def _timing_terms(motion: MotionAtHandoff, lifted: LiftedProposal, config: HandoffConfig) -> tuple[float, tuple[float, ...]]:
    """Ours: the cost per s^2 of moving a moving proposal's timing, and the delays offered.

    A timing shift is worth what it puts between the vehicle's schedule and the proposal's: at
    speed v, v * shift metres along the path. So below ``timing_speed_m_s`` the cost scales with
    (v / timing_speed_m_s)^2, and a vehicle that is slow at t_h (just launched, or braking) need
    not surge to keep a timing it could not fly: in the square's perfect flight it did, 0 -> 1.4
    -> 0.7 m/s on every leg, most of the flight's integral of |j|^2. From rest (below the
    reversal speed) the launch delays are offered too: the proposal's timing then counts from a
    capture the vehicle waited through, not from anything the task asks. A proposal that does
    not move horizontally (a turn in place) keeps the plain cost and delays: slowing it would
    only cost time, not jerk."""
    if _mean_horizontal_speed_m_s(lifted) < config.reversal_speed_m_s:
        return config.timing_weight, config.delay_offsets_s
    weight = config.timing_weight
    if config.timing_speed_m_s > 0.0:
        speed = float(np.linalg.norm(motion.state[SAMPLE.v]))
        weight *= min(1.0, (speed / config.timing_speed_m_s) ** 2)
    delays = config.delay_offsets_s
    if motion.speed_m_s < config.reversal_speed_m_s:
        delays = delays + config.launch_delay_offsets_s
    return weight, delays


def _stop_jerk_energy(proposal: Reference, t_from: float, t_to: float, rest_speed_m_s: float) -> float:
    """The integral of |j|^2 (m^2/s^5) of ``proposal`` over [t_from, t_to] when it is at rest
    (slower than ``rest_speed_m_s``) by ``t_to`` or its expiry, else 0. Exact: Gauss-Legendre
    on each polynomial piece (degree 7 at most, so |j|^2 is of degree 8 and 5 nodes suffice)."""
    t_to = min(t_to, proposal.expiry_s)
    if t_to <= t_from + 1e-3 or float(np.linalg.norm(proposal.evaluate(t_to)[SAMPLE.v])) >= rest_speed_m_s:
        return 0.0
    knots, _ = proposal.polynomials()
    edges = np.concatenate([[t_from], knots[(knots > t_from) & (knots < t_to)], [t_to]])
    a, b = edges[:-1], edges[1:]
    t = 0.5 * (a + b)[:, None] + 0.5 * (b - a)[:, None] * _GAUSS_NODES[None, :]
    jerk = proposal.evaluate_many(t.ravel())[:, SAMPLE.j].reshape(len(a), len(_GAUSS_NODES), 3)
    return float(np.sum(0.5 * (b - a) * (np.sum(jerk * jerk, axis=2) @ _GAUSS_WEIGHTS)))


_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(5)


def _mean_horizontal_speed_m_s(lifted: LiftedProposal) -> float:
    """The proposal's horizontal path length over its span (m/s)."""
    p_bk = lifted.p_w_bk[:, 0:2]
    return float(np.sum(np.linalg.norm(np.diff(p_bk, axis=0), axis=1))) / max(
        float(lifted.times_s[-1] - lifted.times_s[0]), 1e-9)


def plan_handoff(committed: Reference, committed_plan_id: int, planned_against_id: int, lifted: LiftedProposal,
                 t_handoff_s: float, estimate: StateEstimate, model: TrackingModel,
                 config: HandoffConfig = HandoffConfig(), earlier_plans: Sequence[Reference] = (),
                 previous_proposal: Reference | None = None) -> HandoffPlan:
    """Plans the handoff at ``t_handoff_s`` from ``committed`` to ``lifted`` (see the module doc).

    ``earlier_plans``: the plans committed before ``committed`` (any order), which the vehicle
    flew between the capture time and ``committed``'s start when the capture predates it: the
    executed motion since capture is read from the plan in force at each time.
    ``previous_proposal``: the committed plan's ``retained_proposal`` when a proposal of the same
    mission stage made it; ours then keeps part of its path (``consensus``). None: no consensus."""
    t_h = float(t_handoff_s)
    if config.policy not in HANDOFF_POLICIES:
        raise InvalidArgumentError(f"HandoffConfig.policy must be one of {sorted(HANDOFF_POLICIES)}, got {config.policy!r}")
    ours = config.policy == "progress"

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

    if config.policy == "ensemble":
        lifted = ensembled(lifted, committed)

    # A stage that only descends: never above where the vehicle, descending at t_h on the committed
    # plan, stops going down (braking at half the limit), nor below the lowest the committed plan
    # goes or the floor: no climbing back to where it was. Nor into the floor's clearance.
    ceiling_down_m = None

    def in_descent_band(proposal: LiftedProposal) -> LiftedProposal:
        proposal = below_ceiling(proposal, ceiling_down_m)
        if float(np.max(proposal.p_w_bk[:, 2])) > config.floor_down_m + config.floor_raise_m:
            return proposal  # far into the ground: not a depth error but a bad proposal (refused)
        return above_floor(proposal, config.floor_down_m) if math.isfinite(config.floor_down_m) else proposal

    if lifted.descends_only:
        at_h = committed.evaluate(t_h)
        lowest = float(np.max(committed.evaluate_many(np.linspace(t_h, committed.expiry_s, 50))[:, 2]))
        ceiling_down_m = min(float(at_h[2] + max(at_h[5], 0.0) ** 2 / config.limits.acceleration[2]),
                             lowest, config.floor_down_m)
        lifted = in_descent_band(lifted)
    slowed = _slowed_to_limits(lifted, config)
    disagreement = None
    if ours and previous_proposal is not None and slowed.reference is not None:
        # Compared where it will be flown (slowed to the limits), then slowed again as corrected.
        agreed = consensus_with(lifted, slowed.times_s, previous_proposal, config.consensus)
        disagreement = agreed.disagreement_m
        if agreed.applied:
            corrected = agreed.lifted
            if ceiling_down_m is not None:  # the previous path may lie above the ceiling
                corrected = in_descent_band(corrected)
            slowed_corrected = _slowed_to_limits(corrected, config)
            if slowed_corrected.reference is not None:  # else the proposal as it came
                lifted, slowed = corrected, slowed_corrected
    # Held at its stop first: a proposal that stops short and creeps back then comes to rest
    # there, and the stop below can move up to the committed plan's.
    retreat_cut_m = 0.0
    if ours and slowed.reference is not None and config.rest_retreat_m > 0.0:
        held = no_retreat_after_rest(lifted, config.reversal_speed_m_s, config.rest_retreat_m)
        if held.moved_m > 0.0:
            slowed_held = _slowed_to_limits(held.lifted, config)
            if slowed_held.reference is not None:
                lifted, slowed, retreat_cut_m = held.lifted, slowed_held, held.moved_m
    stop_moved_m = 0.0
    if (ours and previous_proposal is not None and slowed.reference is not None and config.stop_pullback_m > 0.0
            and not lifted.descends_only):
        kept = stop_not_pulled_back(lifted, committed, t_h, config.reversal_speed_m_s, config.stop_pullback_m)
        if kept.moved_m > 0.0:
            slowed_stretched = _slowed_to_limits(kept.lifted, config)
            if slowed_stretched.reference is not None:
                lifted, slowed, stop_moved_m = kept.lifted, slowed_stretched, kept.moved_m
    if slowed.reference is None:
        # Far outside the limits: not a motion the model meant at a slower pace, but a bad proposal.
        return reject(LIMITS, f"the proposal is {slowed.velocity_ratio:.1f}x as fast as the velocity limits "
                      f"(refused beyond {config.max_velocity_ratio:g}x)", predicted_state=predicted)
    proposal, speed_factor, proposal_times = slowed.reference, slowed.speed_factor, slowed.times_s

    # Progress: what of the proposal the motion since the capture time has already covered.
    executed_t, executed = _executed_motion(committed, earlier_plans, lifted.t_capture_s, t_h)
    if executed_t[0] > lifted.t_capture_s + 1e-9:
        return reject(CAPTURE_UNCOVERED, f"capture at {lifted.t_capture_s:.3f} s, the plans kept start at "
                      f"{executed_t[0]:.3f} s", predicted_state=predicted)
    alignment = covered_prefix(executed_t, executed[:, 0:3], executed[:, 12], proposal_times, lifted.p_w_bk,
                               lifted.yaw_ned_rad, config.allow_prefix_skip, config.progress)
    covered = alignment.covered_index
    if config.policy == "replace":
        covered = 0
    elif config.policy in ("elapsed", "ensemble"):
        covered = max(0, int(np.searchsorted(proposal_times, t_h, side="right")) - 1)
    last = len(proposal_times) - 2  # keep at least one proposal segment after the connection
    # Spread out, so that one of them lies about where the vehicle's own motion carries it; and
    # the same offsets from the first sample ahead of the vehicle, for a proposal whose start the
    # vehicle has passed without the alignment seeing it (turns_back refuses those behind).
    motion = MotionAtHandoff.of(committed, t_h)
    ahead = first_sample_ahead(motion, lifted.p_w_bk, alignment, covered, config) if ours else covered
    # A proposal that disagrees with the previous one is also joined further on, with its own
    # timing: the transition spreads the correction over longer (its jerk grows as d^2 / T^5).
    # So is a stage's first proposal (nothing to agree with) of which the flown motion covers
    # nothing while the vehicle moves: the orbit's first, joined no further than sample 22,
    # surged to 1.7 m/s at the orbit's entry (two of ten model-like demo flights over 2x the
    # perfect flight's integral of |j|^2). Not from rest, nor into a hold (a turn in place): a
    # far join only starts late there, or bends the hold (0.22 m back at a square's corner).
    first_unaligned = (ours and disagreement is None and covered == 0
                       and motion.speed_m_s >= config.reversal_speed_m_s
                       and _mean_horizontal_speed_m_s(lifted) >= config.reversal_speed_m_s)
    disagrees = first_unaligned or (disagreement is not None and disagreement > config.disagreement_threshold_m)
    offsets = config.connection_offsets + (config.disagreement_connection_offsets if disagrees else ())
    candidates = sorted({base + offset for base in {covered, ahead} for offset in offsets
                         if base + offset <= last})
    if not candidates:
        return reject(NO_CONNECTION, f"the executed motion covers the proposal up to sample {covered}",
                      predicted_state=predicted, covered_index=covered, proposal_speed_factor=speed_factor)

    limits = config.limits
    inside = 1.0 - config.qp_limit_margin
    settings = core.transition_settings(inside * limits.velocity, inside * limits.acceleration, inside * limits.jerk,
                                        config.tracking_weight, config.bound_samples, config.continuous_acceleration)
    start = MotionState.from_reference(committed, t_h)
    timing_weight, delays = _timing_terms(motion, lifted, config) if ours else (config.timing_weight, ())
    best = None
    tried = 0
    last_failure = ""
    reversal_refused = False
    for k in candidates:
        t_connection = float(proposal_times[k])
        target = MotionState.from_reference(proposal, t_connection)
        try:
            t_min = minimum_duration(start, target, limits)
        except CoreError as error:
            last_failure = f"sample {k}: no time-optimal profile ({error})"
            continue
        # Durations: the one that keeps the proposal's own timing (no shift), multiples of the
        # physical lower bound longer than it (a shorter transition than the nominal one only
        # moves the proposal earlier), and (ours) the nominal one plus delays: a vehicle behind
        # the proposal's timing need not surge to catch up; never below the bound.
        nominal = t_connection - t_h
        durations = sorted({max(config.min_duration_s, t_min, d) for d in
                            [nominal, *(factor * t_min for factor in config.duration_factors if factor * t_min > nominal),
                             *(nominal + delay for delay in delays)]})
        for duration in durations:
            shift = t_h + duration - t_connection
            shifted = proposal.shifted(shift)
            tried += 1
            try:
                transition, info = core.plan_transition(committed, shifted, t_h, duration, settings)
            except CoreError as error:
                last_failure = f"sample {k}, {duration:.3f} s: {error.message}"
                continue
            # p+v-only joins rank after every fully continuous candidate (DESIGN.md: acceleration
            # continuity where feasible), sharp turns after every candidate without one; then cost.
            # Ours: a proposal that comes to rest soon also counts its own jerk up to its stop (a
            # scripted brake ends in an acceleration step, which a short join then flew as it is:
            # 1.9 m^2/s^5 at each of the square's corners, a longer one smooths it).
            stop_cost = (config.stop_jerk_weight * _stop_jerk_energy(shifted, t_h + duration, t_h + config.stop_horizon_s,
                                                                     config.reversal_speed_m_s)
                         if ours and config.stop_jerk_weight > 0.0 else 0.0)
            cost = (0 if info.acceleration_continuous else 1, info.objective + timing_weight * shift**2 + stop_cost)
            if not info.acceleration_continuous:
                jumps = [np.linalg.norm(motion.state[SAMPLE.a] - transition.evaluate(t_h)[SAMPLE.a]),
                         np.linalg.norm(transition.evaluate(t_h + duration)[SAMPLE.a] - shifted.evaluate(t_h + duration)[SAMPLE.a])]
                cost = (cost[0], cost[1] + config.acceleration_jump_weight * max(jumps) ** 2)
            if best is not None and (0, *cost) >= best[0]:
                continue  # cannot win even without a sharp turn: no need to look for one
            refused, sharp_turn = turns_back(motion, transition, shifted, t_h + duration, config.reversal_speed_m_s,
                                             config.reversal_behind_tolerance_m) if ours else ("", "")
            if refused:
                last_failure = f"sample {k}, {duration:.3f} s: {refused}"
                reversal_refused = True
                continue
            cost = (1 if sharp_turn else 0, *cost)
            if best is None or cost < best[0]:
                best = (cost, k, duration, t_min, shift, shifted, transition, info)
    if best is None:
        return reject(REVERSAL if reversal_refused else NO_FEASIBLE_TRANSITION, last_failure or "no candidate", predicted_state=predicted,
                      covered_index=covered, candidates_tried=tried, proposal_speed_factor=speed_factor)

    _, k, duration, t_min, shift, shifted, transition, info = best
    known = dict(predicted_state=predicted, covered_index=covered, connection_index=k, transition_duration_s=duration,
                 retained_proposal=shifted, disagreement_m=disagreement, stop_moved_m=stop_moved_m, retreat_cut_m=retreat_cut_m, minimum_duration_s=t_min, timing_shift_s=shift, proposal_speed_factor=speed_factor,
                 acceleration_continuous=info.acceleration_continuous, candidates_tried=tried, transition_info=info)
    t_connection = t_h + duration
    retained = shifted.sliced(t_connection, shifted.expiry_s)
    acceleration_tolerance = config.continuity_tolerance if info.acceleration_continuous else np.inf
    try:
        new_reference = concatenate(transition, retained, ContinuityTolerance(
            config.continuity_tolerance, config.continuity_tolerance, acceleration_tolerance, 1e-9, np.inf))
    except CoreError as error:
        return reject(CONTINUITY, f"at the connection: {error.message}", **known)

    tail_start_s = None
    if config.terminal_tail:  # the plan's own brake to hover, from its state at the proposal's end
        tail_start_s = new_reference.expiry_s
        try:
            tail = brake_and_hold(MotionState.from_reference(new_reference, tail_start_s), tail_start_s, limits,
                                  config.tail_hold_s)
            new_reference = concatenate(new_reference, tail.reference, ContinuityTolerance(
                config.continuity_tolerance, config.continuity_tolerance, config.continuity_tolerance, 1e-9, np.inf))
        except CoreError as error:
            return reject(CONTINUITY, f"terminal tail at {tail_start_s:.3f} s: {error.message}", **known)
        known["tail_start_s"] = tail_start_s

    # Acceptance: continuity at t_h and at the connection, limits everywhere on the new plan (its tail too).
    at_handoff = _continuity_residuals(committed, new_reference, t_h)
    at_connection = _continuity_residuals(transition, retained, t_connection)
    residuals = {"handoff": at_handoff.tolist(), "connection": at_connection.tolist()}
    derivatives = 3 if info.acceleration_continuous else 2
    for where, values in (("t_h", at_handoff), ("connection", at_connection)):
        if np.any(values[:derivatives] > config.continuity_tolerance):
            return reject(CONTINUITY, f"residual at {where}: {values[:derivatives].tolist()}", residuals=residuals, **known)
    reason, detail = _within_limits(new_reference, limits, config.limit_slack, config.floor_down_m)
    if reason:
        return reject(reason, detail, residuals=residuals, **known)
    if ours and (why := needless_reversal(committed, new_reference, t_h, config)):
        return reject(REVERSAL, why, residuals=residuals, **known)
    return HandoffPlan(True, None, "accepted", t_h, reference=new_reference, residuals=residuals, **known)
