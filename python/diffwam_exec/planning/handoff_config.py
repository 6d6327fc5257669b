"""Handoff planning's options (``HandoffConfig``), its outcome (``HandoffPlan``), the
machine-readable rejection reasons, and the handoff policies the flight-quality benchmark compares."""

from __future__ import annotations

import math

from dataclasses import dataclass, field

from diffwam_exec import core
from diffwam_exec.planning.consensus import ConsensusConfig
from diffwam_exec.core import Reference
from diffwam_exec.planning.limits import MotionLimits
from diffwam_exec.planning.progress import ProgressConfig
from diffwam_exec.planning.trajectory import PredictedState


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
    # Every plan ends in its own brake to hover (ruckig, from its state at the proposal's end, then a
    # hover of tail_hold_s), checked with the rest: its deadline is then the tail's start, R = 0.
    terminal_tail: bool = True
    tail_hold_s: float = 2.0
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
    tail_start_s: float | None = None        # where its terminal brake-to-hover tail starts (None: no tail; HandoffConfig.terminal_tail)
