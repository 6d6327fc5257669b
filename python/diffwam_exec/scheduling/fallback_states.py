"""The scheduler's fallback (paper sec:fastdreamer): brake and hold from the committed reference
when nothing valid can take over by e - R or the estimate is lost, the hold extended before it
runs out, the held end of a completed mission, and the reserve R its brake needs (0 at a
plan's terminal tail)."""

from __future__ import annotations

import numpy as np

from diffwam_exec.core import Reference
from diffwam_exec.planning.fallback import MotionState, brake_and_hold, reserve_s
from diffwam_exec.planning.handoff_config import HandoffPlan
from diffwam_exec.record.recorder import FALLBACK
from diffwam_exec.scheduling.launching import Deadline
from diffwam_exec.scheduling.requests import RESERVE, TERMINAL_TAIL, FallbackEntered, HeldAtEnd

class FallbackStates:
    """``Scheduler``'s fallback; it works on the scheduler's state (``committed``, ``config``,
    ``in_fallback``, ``fallback_intervals``, ``_commit``) and is only used as that class's base."""

    def _deadline_of(self, plan: Reference, handoff: HandoffPlan | None) -> Deadline:
        """e, R and their rule for ``plan``: a plan ending in its own validated brake to hover
        has R = 0 at its tail's start; any other the brake from its state at its expiry."""
        if handoff is not None and handoff.tail_start_s is not None:
            return Deadline(handoff.tail_start_s, 0.0, TERMINAL_TAIL)
        return Deadline(plan.expiry_s, self.reserve_for(plan), RESERVE)

    @property
    def _committed_reserve_s(self) -> float:
        return self._deadline.reserve_s

    def reserve_for(self, plan: Reference) -> float:
        """R: how long the fallback needs to stop from the plan's state at its expiry (0 when it
        already ends at rest)."""
        state = MotionState.from_reference(plan, plan.expiry_s)
        if np.allclose(state.velocity(), 0.0, atol=1e-9) and np.allclose(state.acceleration(), 0.0, atol=1e-9):
            return 0.0
        return reserve_s(state, self.config.handoff.limits)

    def enter_fallback(self, now_s: float, reason: str, state: MotionState | None = None) -> FallbackEntered | None:
        """Enter the fallback now (the state estimate or the link is lost): brake from the
        committed reference at ``now_s`` and hold. A plan waiting for its t_h is then planned
        against a plan no longer committed and is superseded at t_h. None if already in it.
        ``state``: brake from this state instead (the estimate jumped: the committed reference
        is in a frame the autopilot left), even when already in the fallback."""
        if self.in_fallback and state is None:
            return None
        if self.in_fallback:
            self._leave_fallback(now_s)
        return self._enter_fallback(now_s, reason, state)

    def _commit_brake_and_hold(self, now_s: float, state: MotionState | None = None, why: str = "fallback"):
        """Commits a brake-and-hold from ``state`` (default: the committed reference at now), as
        the plan ``why``."""
        if state is None:
            state = MotionState.from_reference(self.committed, min(now_s, self.committed.expiry_s))
        fallback = brake_and_hold(state, now_s, self.config.handoff.limits, self.config.hold_s)
        self._commit(now_s, fallback.reference, why, None)
        return fallback

    def _enter_fallback(self, now_s: float, reason: str, state: MotionState | None = None) -> FallbackEntered:
        fallback = self._commit_brake_and_hold(now_s, state)
        self.in_fallback = True
        self.fallback_plan_id = self.committed_plan_id  # requests launched before it no longer count against k
        self.fallback_intervals.append([now_s, np.inf])
        self.recorder.write(FALLBACK, now_s, {"event": "entered", "reason": reason, "plan_id": self.committed_plan_id,
                                              "t_rest_s": fallback.t_rest_s,
                                              "hold_position_ned": fallback.hold_position_ned})
        return FallbackEntered(self.committed_plan_id, self.committed, now_s, reason)

    def _hold_at_end(self, now_s: float) -> HeldAtEnd:
        """The mission is complete and the committed plan runs out: brake and hold, committed as
        the plan "end_hold" (extended the same way when it runs out in turn)."""
        self._commit_brake_and_hold(now_s, why="end_hold")
        return HeldAtEnd(self.committed_plan_id, self.committed, now_s)

    def _extend_hold(self, now_s: float) -> FallbackEntered:
        """Still nothing valid at the end of the hold: a new brake-and-hold from the committed
        state (at rest, so a hold), without leaving the fallback interval."""
        fallback = self._commit_brake_and_hold(now_s)
        self.recorder.write(FALLBACK, now_s, {"event": "extended", "plan_id": self.committed_plan_id,
                                              "hold_position_ned": fallback.hold_position_ned})
        return FallbackEntered(self.committed_plan_id, self.committed, now_s, "hold extended")

    def _leave_fallback(self, now_s: float) -> None:
        if self.in_fallback:
            self.in_fallback = False
            self.fallback_intervals[-1][1] = now_s
            self.recorder.write(FALLBACK, now_s, {"event": "left", "plan_id": self.committed_plan_id})
