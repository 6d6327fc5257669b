"""A request's record and the scheduler's answers: the outcomes a request ends in (exactly one
each), its timestamps in the paper's notation (``RequestRecord``), and the actions a shell carries
out (``Launch``, ``Activated``, ``FallbackEntered``, ``HeldAtEnd``)."""

from __future__ import annotations

from dataclasses import dataclass

from diffwam_exec.core import Reference


# Request outcomes (exactly one per request).
ACCEPTED = "accepted"            # activated; t_activated_s recorded beside t_h
REJECTED = "rejected"            # the handoff planner refused it; reason = "<its code>: <detail>"
MISSED_HANDOFF = "missed_handoff"  # ready too late to hand off before e - R
UNFINISHED = "unfinished"        # failed, timed out, or still open when the flight ended
SUPERSEDED = "superseded"        # a plan from a later capture is committed or pending (superseded_by_capture_s),
                                 # the plan it was planned against went before t_h, or the stage changed

# How the deadline e_n - R_n of a request's budget was found.
RESERVE = "reserve"              # R_n: the brake to rest from the plan's state at its expiry e_n
TERMINAL_TAIL = "terminal_tail"  # the plan ends in its own validated brake to hover: R_n = 0, e_n its start

# Rejection reason of the scheduler's own recheck at activation (the planner has its own).
STATE_MISMATCH = "state_mismatch_at_activation"
# The proposal could not be lifted or planned at all (bad poses, capture outside the pose history).
PLANNING_ERROR = "planning_error"
@dataclass
class RequestRecord:
    """One request's timestamps (executor clock, s) and outcome, in the paper's notation."""

    request_id: int
    mission_id: str
    planned_against_plan_id: int        # the plan committed at launch; at r_n, the one committed then
    stage_index: int
    t_capture_s: float                  # t_n
    t_launch_s: float                   # u_n
    t_expiry_s: float                   # e_n: the committed plan's expiry at launch
    t_handoff_s: float                  # t_h (rescheduled for a late result)
    budget_s: float                     # B_n = e_n - u_n
    L_hat_s: float
    margin_s: float                     # M_n
    reserve_s: float                    # R_n
    t_ready_s: float | None = None      # r_n
    preparation_s: float | None = None  # d_n = r_n - u_n
    delta_s: float | None = None        # Delta_n = t_h - t_n
    uncovered_s: float | None = None    # g_n = max(0, d_n - B_n)
    outcome: str | None = None
    reason: str | None = None
    t_activated_s: float | None = None  # the actual activation time, >= t_h
    rescheduled: bool = False
    planning_s: float | None = None     # its handoff planning, wall s (re-plans included): the planner stage
    launched_on_plan_id: int | None = None  # the plan committed at launch (u_n)
    in_flight_at_launch: int = 1        # requests holding a place against k right after its launch, itself included
    reserve_rule: str = RESERVE         # how e_n - R_n was found: RESERVE (R_n > 0) or TERMINAL_TAIL (R_n = 0)
    superseded_by_capture_s: float | None = None  # the capture (t_n) of the plan that beat it
    late: bool | None = None            # r_n + planning after its t_h: L̂ + M missed (None: no result)


@dataclass(frozen=True)
class Launch:
    request_id: int
    t_capture_s: float


@dataclass(frozen=True)
class Activated:
    plan_id: int
    reference: Reference
    t_s: float
    request_id: int


@dataclass(frozen=True)
class FallbackEntered:
    plan_id: int
    reference: Reference
    t_s: float
    reason: str


@dataclass(frozen=True)
class HeldAtEnd:
    """The mission is complete and its last plan ran out: a brake-and-hold, the planned end of
    the flight (no fallback: nothing more was wanted)."""
    plan_id: int
    reference: Reference
    t_s: float
