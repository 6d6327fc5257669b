"""Handoff planning: from a committed reference and a new lifted proposal to a validated new
reference, or a machine-readable rejection (paper sec:handoff).

    plan id check -> Phi at t_h (eq:prospective_state) -> proposal within limits (retimed if not)
    -> (ours) consensus with the previous proposal, its stop never nearer than the committed one's
    -> progress-aware covered prefix -> candidate (connection index, duration) pairs, each
    duration at least ruckig's time-optimal bound (ours: also the proposal delayed) -> transition
    QP per candidate (core)
    -> reversal checks per candidate (``turns_back``: refused behind the vehicle or flying
    backwards, sharp turns ranked last) -> best feasible -> transition + retained proposal
    -> acceptance checks on the assembly.

The retained proposal keeps its order and its own timing; only its start moves, by
``timing_shift_s`` = (t_h + T) - (the connection sample's nominal time), which the candidate cost
penalises. A prefix is skipped only as far as ``progress.covered_prefix`` allows.
"""

from __future__ import annotations

import math

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from diffwam_exec import core
from diffwam_exec.planning.consensus import ConsensusConfig, consensus_with, no_retreat_after_rest, stop_not_pulled_back
from diffwam_exec.core import SAMPLE, Reference
from diffwam_exec.errors import CoreError, InvalidArgumentError
from diffwam_exec.planning.fallback import MotionState, minimum_duration
from diffwam_exec.record.flight_quality import REVERSAL_ANGLE_RAD, REVERSAL_WINDOW_S, reversal_episodes
from diffwam_exec.planning.lifting import LiftedProposal, above_floor, below_ceiling
from diffwam_exec.planning.limits import MotionLimits
from diffwam_exec.planning.progress import ProgressConfig, covered_prefix
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import (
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
REVERSAL = "reversal"                              # every feasible transition turns back while the proposal goes on


HANDOFF_POLICIES = {
    "progress": "ours: the prefix the vehicle's progress covered (progress.covered_prefix), candidates also "
                "from the first sample ahead of it, no connection behind it and no transition flying backwards",
    "replace": "replace at arrival: the new proposal from its start, joined by the transition (FUEL, "
               "EGO-Planner's traj_server)",
    "elapsed": "drop the time-elapsed prefix: skip (t_h - t_n) / delta samples (RTC, LeRobot's real-time chunking)",
    "ensemble": "ACT-style temporal ensembling: the new proposal averaged with the committed plan where they "
                "overlap (the old weight ramped out over the overlap's last second, so the reference stays "
                "continuous), then the time-elapsed prefix dropped",
}
"""Handoff policies by name: ours and the peers' that the flight-quality benchmark compares on the
same proposals (tools/bench/bench_flight_quality.py). Only "progress" is meant for flight."""

ENSEMBLE_RAMP_S = 1.0
"""Over the last this many seconds of the committed plan, the "ensemble" policy ramps its weight
from an equal share down to zero, so that the averaged proposal has no step where the overlap ends."""


@dataclass(frozen=True)
class HandoffConfig:
    """Options of handoff planning (SI units)."""

    limits: MotionLimits = field(default_factory=MotionLimits)
    tracking_weight: float = core.TRANSITION_DEFAULTS.tracking_weight  # 1/s^6: distance to the blend against jerk energy
    bound_samples: int = core.TRANSITION_DEFAULTS.bound_samples        # limit checks per axis inside the QP
    continuous_acceleration: bool = core.TRANSITION_DEFAULTS.continuous_acceleration
    connection_offsets: tuple[int, ...] = (1, 4, 9, 15, 22)  # connection samples tried after the covered prefix
    duration_factors: tuple[float, ...] = (1.3,)  # times ruckig's lower bound, besides the nominal
    delay_offsets_s: tuple[float, ...] = (0.4, 0.8, 1.2)  # ours: also this much longer than the nominal (the proposal delayed)
    launch_delay_offsets_s: tuple[float, ...] = (1.8, 2.4)  # ours, from rest into a moving proposal: these delays too
    min_duration_s: float = 0.2
    qp_limit_margin: float = 0.03            # the QP bounds limits at samples only: keep this much inside
    timing_weight: float = 2.0               # cost per s^2 of moving the proposal's timing...
    timing_speed_m_s: float = 1.0            # ours: ... times (speed at t_h / this)^2 below it, for a moving proposal (0: off)
    stop_jerk_weight: float = 1.0            # ours: the retained proposal's integral of |j|^2 to a stop within...
    stop_horizon_s: float = 3.0              # ... this long after t_h counts in the candidate's cost (weight 0: off)
    acceleration_jump_weight: float = 20.0   # cost per (m/s^2)^2 of a p+v-only join's acceleration jump
    tracking_tolerance_m: float = 1.0        # |p~_h - p^-(t_h)| allowed beyond 3 sigma
    tracking_tolerance_m_s: float = 1.0
    tracking_sigmas: float = 3.0
    estimate_age_tolerance_s: float = 0.1    # how far the estimate may predate the committed plan
    continuity_tolerance: float = 1e-9       # m, m/s, m/s^2 at t_h and at the connection
    floor_down_m: float = math.inf           # NED down no plan may go below (the ground less a clearance)
    floor_raise_m: float = 0.5               # a landing's proposal at most this far below the floor is raised above it
    limit_slack: float = 1e-6                # relative
    allow_prefix_skip: bool = True           # the task context allows skipping a covered prefix
    max_velocity_ratio: float = 3.0          # a proposal faster than this x the velocity limits is refused, not slowed
    progress: ProgressConfig = field(default_factory=ProgressConfig)
    policy: str = "progress"                 # which prefix to skip and how to join: HANDOFF_POLICIES
    reversal_speed_m_s: float = 0.2          # below this horizontal speed a direction is not a motion
    reversal_behind_tolerance_m: float = 0.25  # a connection further behind the vehicle turns it back
    reversal_retreat_m: float = 1.5          # ours: a plan turning back less far than this, where the committed one does not, is refused
    reversal_horizon_s: float = 2.5          # ... looked for over this long from t_h (what the next handoffs leave flown)
    reversal_keep_s: float = 3.0             # ... and only while the committed plan lasts this long after t_h (no fallback for it)
    reversal_end_speed_m_s: float = 0.5      # ... or while it ends slower than this (a fallback from it is a gentle stop)
    consensus: ConsensusConfig = field(default_factory=ConsensusConfig)  # ours: keep part of the previous path
    disagreement_threshold_m: float = 0.25   # ours: a proposal further off the previous one than this...
    disagreement_connection_offsets: tuple[int, ...] = (28, 34)  # ... is also joined this far on
    stop_pullback_m: float = 1.5             # ours: a stop this much nearer than the committed one is moved up to it (0: off)
    rest_retreat_m: float = 1.5              # ours: a proposal creeping back less than this after it comes to rest is held at its stop (0: off)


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
    transition_info: core.TransitionResult | None = None
    residuals: dict = field(default_factory=dict)
    retained_proposal: Reference | None = None  # the whole proposal (covered prefix included) as shifted and retimed for this plan: the next one's consensus
    disagreement_m: float | None = None      # its cross-path offset to the previous proposal (None: no previous one; consensus.Consensus)
    stop_moved_m: float = 0.0                # how far its stop was moved up to the committed plan's (consensus.stop_not_pulled_back)
    retreat_cut_m: float = 0.0               # how far it would have crept back after coming to rest (consensus.no_retreat_after_rest)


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


@dataclass(frozen=True)
class MotionAtHandoff:
    """The committed plan around t_h, as every candidate's reversal check needs it (computed once
    per handoff, not per candidate): the state at t_h (14,), and the horizontal velocities of the
    last ``REVERSAL_WINDOW_S`` before t_h (every ``step_s``)."""

    t_h: float
    state: np.ndarray
    before_t: np.ndarray
    before_v: np.ndarray
    step_s: float

    @property
    def v_h(self) -> np.ndarray:
        """Horizontal velocity (2,) at t_h, m/s."""
        return self.state[SAMPLE.v_horizontal]

    @property
    def speed_m_s(self) -> float:
        return float(np.linalg.norm(self.state[SAMPLE.v_horizontal]))

    @classmethod
    def of(cls, committed: Reference, t_h: float, step_s: float = 0.05) -> MotionAtHandoff:
        state = committed.evaluate(t_h)
        before_t = np.arange(max(committed.start_s, t_h - REVERSAL_WINDOW_S), t_h, step_s)
        before_v = committed.evaluate_many(before_t)[:, SAMPLE.v_horizontal].reshape(-1, 2)
        return cls(t_h, state, before_t, before_v, step_s)


def turns_back(motion: MotionAtHandoff, transition: Reference, proposal: Reference, t_connection: float,
               min_speed_m_s: float, behind_tolerance_m: float = 0.25) -> tuple[str, str]:
    """(why the candidate transition is refused, why it is a sharp turn): "" for no. ``motion``:
    the committed plan around t_h (``MotionAtHandoff.of``).

    Only while the vehicle moves (horizontal speed at t_h at least ``min_speed_m_s``) and the
    proposal goes on forward from the connection (its horizontal velocity there within 120 degrees
    of the vehicle's); following a proposal that itself turns back is no reversal of ours.
    Refused (the issue's two impossibilities):
      * the connection lies more than ``behind_tolerance_m`` behind the vehicle, along the
        proposal's own direction of motion there: the vehicle has passed it (a point a little
        behind, where the proposal turns across the vehicle's path at an orbit's start, is joined
        by turning);
      * the transition's horizontal velocity points against the proposal's at the same time
        (more than 96 degrees apart, both faster than ``min_speed_m_s``): it flies backwards. Against the proposal's, not the
        vehicle's at t_h: along a curve the heading turns by right.
    A sharp turn: the horizontal velocity of the committed plan's last second, the transition
    and the proposal's first second after the connection turns by more than 120 degrees within
    1 s where the transition is involved: the flight-quality definition of a reversal
    (``diffwam_exec.record.flight_quality``). The planner takes such a candidate only when no other is
    feasible: a sharp turn is better than losing the update and braking to a hover.
    """
    state_h, v_h, speed, t_h, step_s = motion.state, motion.v_h, motion.speed_m_s, motion.t_h, motion.step_s
    if speed < min_speed_m_s:
        return "", ""
    target = proposal.evaluate(t_connection)
    v_c = target[SAMPLE.v_horizontal]
    speed_c = float(np.linalg.norm(v_c))
    if float(v_c @ v_h) < math.cos(REVERSAL_ANGLE_RAD) * speed_c * speed:
        return "", ""  # the proposal itself turns back: following it is not a reversal of ours
    if speed_c >= min_speed_m_s:
        behind = float((state_h[SAMPLE.p_horizontal] - target[SAMPLE.p_horizontal]) @ v_c) / speed_c
        if behind > behind_tolerance_m:
            return f"the connection lies {behind:.3f} m behind the vehicle", ""
    before = motion.before_t
    during = np.linspace(t_h, t_connection, max(2, int(math.ceil((t_connection - t_h) / step_s)) + 1))
    after = np.arange(t_connection + step_s, min(proposal.expiry_s, t_connection + REVERSAL_WINDOW_S), step_s)
    v_during = transition.evaluate_many(during)[:, SAMPLE.v_horizontal]
    v_proposal = proposal.evaluate_many(np.clip(during, proposal.start_s, proposal.expiry_s))[:, SAMPLE.v_horizontal]
    against = np.einsum("ij,ij->i", v_during, v_proposal)
    speeds = np.linalg.norm(v_during, axis=1) * np.linalg.norm(v_proposal, axis=1)
    # Against: more than 96 degrees apart (cos < -0.1), not a perpendicular join at the start.
    backwards = ((against < -0.1 * speeds) & (np.linalg.norm(v_during, axis=1) >= min_speed_m_s)
                 & (np.linalg.norm(v_proposal, axis=1) >= min_speed_m_s))
    if np.any(backwards):
        i = int(np.argmax(backwards))
        return (f"the transition flies backwards at {during[i]:.2f} s "
                f"({float(against[i] / np.linalg.norm(v_proposal[i])):.3f} m/s along the proposal)"), ""
    times = np.concatenate([before, during, after])
    v = np.concatenate([motion.before_v, v_during,
                        proposal.evaluate_many(after)[:, SAMPLE.v_horizontal].reshape(-1, 2)])
    moving = np.linalg.norm(v, axis=1) >= min_speed_m_s
    heading = np.arctan2(v[:, 1], v[:, 0])
    involved = np.zeros(times.shape[0], dtype=bool)
    involved[before.shape[0]:before.shape[0] + during.shape[0]] = True
    # Every pair (i earlier, j later) within the window, both moving, the transition in it.
    later = times[None, :] - times[:, None]
    pairs = ((later > 0.0) & (later <= REVERSAL_WINDOW_S) & moving[:, None] & moving[None, :]
             & (involved[:, None] | involved[None, :]))
    turn = np.abs((heading[None, :] - heading[:, None] + np.pi) % (2.0 * np.pi) - np.pi)
    sharp = pairs & (turn > REVERSAL_ANGLE_RAD)
    if np.any(sharp):
        i, j = np.argwhere(sharp)[0]
        return "", (f"the velocity turns by {math.degrees(turn[i, j]):.0f} deg between {times[i]:.2f} s and "
                    f"{times[j]:.2f} s")
    return "", ""


def needless_reversal(committed: Reference, new_reference: Reference, t_h: float, config: HandoffConfig) -> str:
    """Why the new plan turns back needlessly ("" if it does not): over ``reversal_horizon_s``
    from t_h (with the committed plan's second before), its horizontal velocity reverses (the
    flight-quality definition: more than 120 degrees within 1 s, faster than
    ``reversal_speed_m_s``), the committed plan does not over the same span, and the retreat (how
    far the new plan goes back, along the direction the vehicle moved in when the reversal began,
    from the furthest point it reached) is under ``reversal_retreat_m``. That is a model
    disagreeing by a few decimetres about where to stop (a corner, a pad): the committed plan
    already stops about there, and flying it is smoother than chasing the stop backwards. A
    target really behind (a longer retreat) is flown back to, and so is any when the committed
    plan has less than ``reversal_keep_s`` left after t_h and ends faster than
    ``reversal_end_speed_m_s``: a reversal is better than a fallback that brakes. (A committed
    plan that ends slower, as one that stops at a leg's end or over a pad does, is kept to its
    end: a fallback from it is hardly a motion.) A committed plan that turns back itself excuses
    the new one only if it does so as soon (its reversal starts before the new one's ends); one
    that turns back later may still be spared by the next handoff.
    (Stopping the new plan where it would turn back, with a time-optimal brake, was tried
    instead: its jerk doubled the flights' integral of |j|^2.)"""
    slow_at_end = float(np.linalg.norm(committed.evaluate(committed.expiry_s)[SAMPLE.v_horizontal])) < config.reversal_end_speed_m_s
    if committed.expiry_s - t_h < config.reversal_keep_s and not slow_at_end:
        return ""  # refusing would leave too little of the committed plan for the next request: a fallback
    step = 0.05
    t_from = max(committed.start_s, t_h - REVERSAL_WINDOW_S)
    t_to = min(new_reference.expiry_s, t_h + config.reversal_horizon_s)
    before = np.arange(t_from, t_h, step)
    after = np.append(np.arange(t_h, t_to, step), t_to)
    v_before = committed.evaluate_many(before)[:, SAMPLE.v] if before.size else np.empty((0, 3))
    new = new_reference.evaluate_many(after)
    times = np.concatenate([before, after])
    velocities = np.concatenate([v_before, new[:, SAMPLE.v]])
    turned = [episode for episode in reversal_episodes(times, velocities, REVERSAL_WINDOW_S, config.reversal_speed_m_s,
                                                       REVERSAL_ANGLE_RAD) if episode[1] >= t_h]
    if not turned:
        return ""
    t_start, t_end = turned[0]
    old_times = np.append(np.arange(t_from, min(committed.expiry_s, t_to), step), min(committed.expiry_s, t_to))
    if any(old_start <= t_end for old_start, _ in reversal_episodes(
            old_times, committed.evaluate_many(old_times)[:, SAMPLE.v], REVERSAL_WINDOW_S, config.reversal_speed_m_s,
            REVERSAL_ANGLE_RAD)):
        return ""  # the committed plan turns back as well, as soon: the new one is no worse
    v_start = velocities[int(np.searchsorted(times, t_start)), 0:2]
    along = (new[:, SAMPLE.p_horizontal] - new[0, 0:2]) @ (v_start / np.linalg.norm(v_start))
    retreat = float(np.max(np.maximum.accumulate(along) - along))
    if retreat >= config.reversal_retreat_m:
        return ""
    return (f"the plan turns back between {t_start:.2f} s and {t_end:.2f} s, {retreat:.2f} m "
            f"(under {config.reversal_retreat_m:g} m), where the committed plan does not")


def first_sample_ahead(motion: MotionAtHandoff, p_w_bk: np.ndarray, alignment, covered: int,
                       config: HandoffConfig) -> int:
    """The first proposal sample after ``covered`` that does not lie behind the vehicle at t_h
    (along its horizontal velocity), searched no further than the progress the vehicle can have
    made (``projection_window`` x the executed progress): ``covered`` when the vehicle hovers or
    none qualifies. Proximity beyond the distance flown never counts."""
    state, speed = motion.state, motion.speed_m_s
    if speed < config.reversal_speed_m_s:
        return covered
    forward = motion.v_h / speed
    limit = (config.progress.projection_window * alignment.executed_progress + config.progress.progress_tolerance_m)
    window = int(np.searchsorted(alignment.proposal_progress, limit, side="right"))
    for k in range(covered + 1, window):
        if float((p_w_bk[k, 0:2] - state[SAMPLE.p_horizontal]) @ forward) >= 0.0:
            return k - 1
    return covered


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

    # Acceptance: continuity at t_h and at the connection, limits everywhere on the new plan.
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
