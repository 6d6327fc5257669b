"""The FastDreamer scheduler: flight-time compute admission, scheduled handoff and the fallback
deadline (paper sec:fastdreamer, sec:rewrite, fig:async; DESIGN.md "The scheduler's
timestamps"), as a deterministic state machine.

Events come in with the executor clock's time ``now_s`` (tests drive a whole flight in
milliseconds; a real flight feeds the same events from threads and sockets): ``on_frame`` (an
image captured at t_n: maybe launch a request), ``on_result`` (a proposal ready at r_n),
``on_tick`` (a control tick: activate at t_h, time requests out, enter the fallback at e - R).
Each returns the actions to carry out; every request ends in exactly one recorded outcome.

``on_result`` plans at once. A shell that must not plan on its control thread (planning takes
5-20 ms of CPU, a 50 Hz tick is 20 ms) splits it: ``begin_result`` (under its lock) checks the
result and returns a ``PlanningJob``, a pure call on snapshots that ``run()`` anywhere, and
``finish_result`` (under the lock again) makes the plan pending, or records why not: a plan
committed or a stage changed meanwhile supersedes it, as at activation, and a plan finished
more than ``replan_margin_s`` after its t_h is planned once more for a later t_h (a new job;
``missed_handoff`` if that does not fit before e - R or it is late again). The measured planning
time (``RequestRecord.planning_s``) is the latency's planner stage, so later t_h leave room for
it; a result that would be planned after its t_h is rescheduled as a late one is
(``expected_planning_s``). No request is launched while one is being planned.

Per request, with the committed plan expiring at e_n:
    admit at launch u_n iff L^ + M + R <= B = e_n - u_n       (eq:budget)
    choose t_h = u_n + L^ + M, within [u_n + L^ + M, e_n - R], before planning
    early result (r_n <= t_h): plan for t_h now, activate at the first tick >= t_h after
      rechecking that the plan it was built on is still the committed one
    late result (r_n > t_h): re-plan for r_n + replan_margin if still <= e_n - R, else
      "missed_handoff"; never activate with a stale boundary state
    nothing valid by e_n - R: enter the validated fallback (brake and hold)"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from diffwam_exec.core import Reference
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.planning.fallback import MotionState, brake_and_hold, reserve_s
from diffwam_exec.planning.handoff import plan_handoff, tracking_mismatch
from diffwam_exec.planning.handoff_config import HandoffConfig, HandoffPlan
from diffwam_exec.scheduling.latency import PLANNER, LatencyModel, admit, uncovered_time_s
from diffwam_exec.planning.lifting import LiftedProposal
from diffwam_exec.record.recorder import FALLBACK, PLAN, REQUEST, NullRecorder, Recorder
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import TrackingModel, phi
from diffwam_exec.scheduling.requests import (
    ACCEPTED, Activated, FallbackEntered, HeldAtEnd, Launch, MISSED_HANDOFF, PLANNING_ERROR, REJECTED,
    RequestRecord, STATE_MISMATCH, SUPERSEDED, UNFINISHED)
from diffwam_exec.scheduling.plan_record import plan_message
from diffwam_exec.scheduling.planning_job import Pending, PlanningJob


PLANNING_WINDOW = 8  # the last planning times (off the control thread) the next is expected from
# A plan done too late for its t_h is planned again for a later one at most this often.
MAX_REPLANS = 1


@dataclass(frozen=True)
class SchedulerConfig:
    """Timing options (s)."""

    max_in_flight: int = 1
    request_timeout_s: float = 5.0      # a request with no result by then is unfinished
    replan_margin_s: float = 0.05       # a late result is planned for its arrival plus this
    tick_period_s: float = 0.02         # the control loop's period: the fallback starts a tick early, not late
    hold_s: float = 30.0                # the fallback's hover after braking
    # "fastdreamer": prepare the next proposal while the committed plan is flown. "stop_and_wait",
    # the baseline: request only once the plan has ended and the vehicle holds in the fallback.
    policy: str = "fastdreamer"

    def __post_init__(self) -> None:
        if self.policy not in ("fastdreamer", "stop_and_wait"):
            raise ValueError(f"policy must be 'fastdreamer' or 'stop_and_wait', got {self.policy!r}")
    handoff: HandoffConfig = field(default_factory=HandoffConfig)


class Scheduler:
    """See the module docstring. A pure state machine: the caller lifts each result's proposal
    at its capture time (the pose history lives with it) and passes it with the latest state
    estimate into ``on_result`` / ``begin_result``, and the estimate into ``on_tick``;
    ``planner`` is ``handoff.plan_handoff`` unless a test injects another."""

    def __init__(self, initial_plan: Reference, latency: LatencyModel, model: TrackingModel,
                 config: SchedulerConfig = SchedulerConfig(), mission_id: str = "mission",
                 planner: Callable[..., HandoffPlan] = plan_handoff, recorder: Recorder | None = None) -> None:
        self.config = config
        self.recorder = NullRecorder() if recorder is None else recorder
        self.latency = latency
        self.model = model
        self.mission_id = mission_id
        self._planner = planner
        self.committed = initial_plan
        self.committed_plan_id = 0
        # The last few plans before the committed one: a capture may predate the committed plan.
        self._earlier_plans: deque[Reference] = deque(maxlen=4)
        self._committed_reserve_s = self.reserve_for(initial_plan)  # R of the plan, computed once
        self.recorder.write(PLAN, initial_plan.start_s, plan_message(0, initial_plan, "initial", None,
                                                                     self._committed_reserve_s))
        self.stage_index = 0
        # The committed plan's proposal and its stage, when a handoff of a proposal made it (the
        # consensus of the next one, consensus.py): none after the initial plan or a fallback.
        self._committed_stage: int | None = None
        self._retained_proposal: Reference | None = None
        self.mission_complete = False  # no more proposals are wanted: the last plan's end is held
        self.in_fallback = False
        self.records: list[RequestRecord] = []
        self.fallback_intervals: list[list[float]] = []  # [start, end] while in the fallback
        self._open: dict[int, RequestRecord] = {}         # launched, no result yet
        self._pending: Pending | None = None             # planned, waiting for t_h
        self._planning: PlanningJob | None = None         # begun, not finished (begin_result)
        # How long planning takes where it is not done at once (finish_result's planning_s):
        # the last few, and what to expect before any (the shell's prior, s of clock time).
        self._planning_times_s: deque[float] = deque(maxlen=PLANNING_WINDOW)
        self.planning_prior_s = 0.0

    # -- the reserve and the deadline ---------------------------------------------------------

    def reserve_for(self, plan: Reference) -> float:
        """R: how long the fallback needs to stop from the plan's state at its expiry (0 when it
        already ends at rest)."""
        state = MotionState.from_reference(plan, plan.expiry_s)
        if np.allclose(state.velocity(), 0.0, atol=1e-9) and np.allclose(state.acceleration(), 0.0, atol=1e-9):
            return 0.0
        return reserve_s(state, self.config.handoff.limits)

    def fallback_deadline_s(self) -> float:
        """e - R of the committed plan."""
        return self.committed.expiry_s - self._committed_reserve_s

    def _commit(self, now_s: float, plan: Reference, why: str, request_id: int | None,
                handoff: HandoffPlan | None = None) -> None:
        """Makes ``plan`` the committed one, with a new plan id and its reserve R (a ruckig
        calculation, done here once rather than on every tick)."""
        self._earlier_plans.append(self.committed)
        self.committed = plan
        self._committed_stage, self._retained_proposal = None, None  # a handoff sets them after
        self.committed_plan_id += 1
        self._committed_reserve_s = self.reserve_for(plan)
        self.recorder.write(PLAN, now_s, plan_message(self.committed_plan_id, plan, why, request_id,
                                                      self._committed_reserve_s, handoff))

    # -- events -----------------------------------------------------------------------------------

    def on_frame(self, now_s: float, t_capture_s: float) -> list[Launch]:
        """An image captured at ``t_capture_s`` is available at ``now_s``: launch a request if
        one may be in flight and the budget admits it (never once the mission is complete)."""
        if (self.mission_complete or len(self._open) >= self.config.max_in_flight or self._pending is not None
                or self._planning is not None):
            return []
        if self.config.policy == "stop_and_wait" and not self.in_fallback:
            return []
        estimate = self.latency.estimate()
        reserve = self._committed_reserve_s
        admitted, window = admit(estimate.L_hat_s, estimate.margin_s, reserve, now_s, self.committed.expiry_s)
        if not admitted:
            return []
        record = RequestRecord(
            request_id=len(self.records), mission_id=self.mission_id, planned_against_plan_id=self.committed_plan_id,
            stage_index=self.stage_index, t_capture_s=t_capture_s, t_launch_s=now_s, t_expiry_s=self.committed.expiry_s, t_handoff_s=window[0],
            budget_s=self.committed.expiry_s - now_s, L_hat_s=estimate.L_hat_s, margin_s=estimate.margin_s,
            reserve_s=reserve)
        self.records.append(record)
        self._open[record.request_id] = record
        return [Launch(record.request_id, t_capture_s)]

    def open_request(self, request_id: int) -> RequestRecord | None:
        """The record of ``request_id`` if it is launched and still waiting for its result."""
        return self._open.get(request_id)

    def on_result(self, now_s: float, request_id: int, lifted: LiftedProposal | None, estimate: StateEstimate | None,
                  stage_timings_s=None, failed: str = "", rejected: str = "") -> list:
        """The result of ``request_id`` is ready at ``now_s`` (r_n): ``lifted``, its proposal
        lifted at the capture pose, with the latest ``estimate``; or ``failed`` (why there is no
        proposal), or ``rejected`` (why the proposal could not be lifted: a bad proposal).
        Plans the handoff now; activation waits for t_h."""
        job = self.begin_result(now_s, request_id, lifted, estimate, stage_timings_s, failed, rejected)
        if job is not None:
            self.finish_result(now_s, job, job.run())  # at once: never too late for its t_h
        return []

    def begin_result(self, now_s: float, request_id: int, lifted: LiftedProposal | None,
                     estimate: StateEstimate | None, stage_timings_s=None, failed: str = "",
                     rejected: str = "") -> PlanningJob | None:
        """``on_result`` up to planning: the result's outcome when it has one without planning
        (failed, not liftable, superseded, missed), else the ``PlanningJob`` to ``run()`` and hand
        to ``finish_result`` (until then in flight: ``finish`` records it unfinished). A result
        with a proposal and no ``StateEstimate`` raises before anything changes."""
        record = self._open.get(request_id)
        if record is None:
            return None  # timed out already, or unknown: its outcome is recorded
        if lifted is not None and not (failed or rejected) and not isinstance(estimate, StateEstimate):
            raise InvalidArgumentError(f"a result with a proposal needs the latest StateEstimate, got {type(estimate).__name__}")
        del self._open[request_id]
        record.t_ready_s = now_s
        record.preparation_s = now_s - record.t_launch_s
        record.uncovered_s = uncovered_time_s(record.preparation_s, record.budget_s)
        closed = self._closed_before_planning(now_s, record, lifted is not None or bool(rejected), failed)
        if closed is None:
            record.delta_s = record.t_handoff_s - record.t_capture_s
            if not rejected:
                return self._planning_job(record, lifted, estimate, None if stage_timings_s is None else dict(stage_timings_s))
            closed = REJECTED, f"{PLANNING_ERROR}: {rejected}"  # a bad proposal is a rejection, never a crash
        if stage_timings_s is not None:
            self.latency.record(stage_timings_s)
        self._close(now_s, record, *closed)
        return None

    def _planning_job(self, record: RequestRecord, lifted: LiftedProposal, estimate: StateEstimate,
                      stage_timings_s: dict | None, planned_s: float = 0.0, replans: int = 0) -> PlanningJob:
        """The job that plans ``record``'s handoff at its t_h against what is committed now; it
        becomes the one being planned."""
        previous = self._retained_proposal if self._committed_stage == record.stage_index else None
        self._planning = PlanningJob(record, self._planner, record.t_handoff_s, self.committed, self.committed_plan_id,
                                     lifted, estimate,
                                     self.model, self.config.handoff, tuple(self._earlier_plans), previous,
                                     stage_timings_s, planned_s, replans)
        return self._planning

    def _closed_before_planning(self, now_s: float, record: RequestRecord, has_proposal: bool, failed: str):
        """(outcome, reason) of a result that ends without planning, else None; a late result
        gets its new t_h here."""
        if failed or not has_proposal:
            return UNFINISHED, failed or "no proposal"
        if record.planned_against_plan_id != self.committed_plan_id:
            return SUPERSEDED, f"plan {self.committed_plan_id} committed since launch"
        if record.stage_index != self.stage_index:
            return SUPERSEDED, f"mission stage {self.stage_index} active since launch"
        # Late, or too late to be planned by t_h: realign and revalidate, or give up.
        if now_s + self.expected_planning_s() > record.t_handoff_s:
            t_h = self._rescheduled_t_h(now_s)
            if t_h is None:
                return MISSED_HANDOFF, f"ready at {now_s:.3f} s, after e - R"
            record.t_handoff_s = t_h
            record.rescheduled = True
        return None

    def _rescheduled_t_h(self, now_s: float) -> float | None:
        """The t_h of a result planned from ``now_s`` that misses its own t_h: when its planning
        is expected to be done, plus the re-plan margin; None when that is after e - R."""
        t_h = now_s + self.expected_planning_s() + self.config.replan_margin_s
        return t_h if t_h <= self.fallback_deadline_s() else None

    def expected_planning_s(self) -> float:
        """How long the next result's planning is expected to take (s): the longest of the last
        ``PLANNING_WINDOW`` measured, else ``planning_prior_s``; 0 where results are planned at
        once. A result that would be planned after its t_h gets a later one."""
        return max(self._planning_times_s) if self._planning_times_s else self.planning_prior_s

    def finish_result(self, now_s: float, job: PlanningJob, outcome: HandoffPlan | Exception,
                      planning_s: float = 0.0, estimate: StateEstimate | None = None) -> PlanningJob | None:
        """``job``'s plan (``outcome``, from ``job.run()``), done at ``now_s`` after ``planning_s``
        (0 when planned at once): pending for its t_h, or the request's outcome; or, when it was
        done too late for its t_h, a new job that plans it once more for a later t_h (run it and
        finish that too). The planning time is the latency's planner stage. Ignored when the job
        is not the one being planned (the flight finished meanwhile and recorded it).
        ``estimate``: the latest state estimate, which a re-plan starts from (default: the job's)."""
        if job is not self._planning:
            return None
        self._planning = None
        record = job.record
        if planning_s > 0.0:
            self._planning_times_s.append(float(planning_s))
        planned_s = job.planned_s + max(0.0, float(planning_s))
        if isinstance(outcome, Exception):
            return self._finished(now_s, job, planned_s, REJECTED,
                                  f"{PLANNING_ERROR}: {type(outcome).__name__}: {outcome}")
        if not outcome.accepted:
            # The reason code first (what summaries count), then what broke it.
            return self._finished(now_s, job, planned_s, REJECTED,
                                  f"{outcome.reason}: {outcome.detail}" if outcome.detail else outcome.reason)
        # While it was planned (off the control thread), the world may have moved on.
        if record.planned_against_plan_id != self.committed_plan_id:
            return self._finished(now_s, job, planned_s, SUPERSEDED,
                                  f"plan {self.committed_plan_id} committed while planning")
        if record.stage_index != self.stage_index:
            return self._finished(now_s, job, planned_s, SUPERSEDED,
                                  f"mission stage {self.stage_index} active while planning")
        # Activation at the next tick rechecks the state there: a plan done a little after its t_h
        # (the margin of a late result's new t_h) is still good; a later one is planned once more,
        # as a late result is, for when that planning is expected to be done.
        if now_s > record.t_handoff_s + self.config.replan_margin_s:
            late = f"planned by {now_s:.3f} s, after t_h {record.t_handoff_s:.3f} s"
            t_h = self._rescheduled_t_h(now_s) if job.replans < MAX_REPLANS else None
            if t_h is None:
                return self._finished(now_s, job, planned_s, MISSED_HANDOFF, late)
            record.t_handoff_s, record.rescheduled = t_h, True
            record.delta_s = t_h - record.t_capture_s
            # Planned again from the latest estimate (``estimate``; the job's own when none is given).
            return self._planning_job(record, job.lifted, job.estimate if estimate is None else estimate,
                                      job.stage_timings_s, planned_s, job.replans + 1)
        self._finished(now_s, job, planned_s)
        self._pending = Pending(record, outcome)
        return None

    def _finished(self, now_s: float, job: PlanningJob, planned_s: float, outcome: str | None = None,
                  reason: str | None = None) -> None:
        """A result's planning is over: its timings (with the planner stage) to the latency model,
        and its outcome if it has one now."""
        job.record.planning_s = planned_s
        if job.stage_timings_s is not None:
            self.latency.record({**job.stage_timings_s, PLANNER: planned_s})
        if outcome is not None:
            self._close(now_s, job.record, outcome, reason)
        return None

    def on_tick(self, now_s: float, estimate: StateEstimate) -> list:
        """A control tick: activate a pending plan at t_h (rechecked against the latest
        ``estimate``), time out open requests, and enter the fallback when nothing valid can
        take over before e - R."""
        actions: list = []
        for record in [r for r in self._open.values() if now_s - r.t_launch_s > self.config.request_timeout_s]:
            del self._open[record.request_id]
            self._close(now_s, record, UNFINISHED, "timeout")
        pending = self._pending
        if pending is not None and now_s >= pending.record.t_handoff_s:
            self._pending = None
            if pending.record.planned_against_plan_id != self.committed_plan_id:
                self._close(now_s, pending.record, SUPERSEDED, "plan changed before t_h")
            elif pending.record.stage_index != self.stage_index:
                self._close(now_s, pending.record, SUPERSEDED, "mission stage changed before t_h")
            elif mismatch := self._recheck(pending.plan, now_s, estimate):
                self._close(now_s, pending.record, REJECTED, f"{STATE_MISMATCH}: {mismatch}")
            else:
                self._leave_fallback(now_s)
                self._commit(now_s, pending.plan.reference, "handoff", pending.record.request_id, pending.plan)
                self._committed_stage, self._retained_proposal = pending.record.stage_index, pending.plan.retained_proposal
                pending.record.t_activated_s = now_s
                self._close(now_s, pending.record, ACCEPTED, None)
                actions.append(Activated(self.committed_plan_id, self.committed, now_s, pending.record.request_id))
        # The last tick before e - R enters the fallback unless a validated plan is about to take
        # over (its t_h was chosen <= e - R when it was planned). In the fallback, the hold is
        # extended the same way before it runs out: the vehicle is never without a reference.
        if self._pending is None and now_s + self.config.tick_period_s > self.fallback_deadline_s():
            if self.in_fallback:
                actions.append(self._extend_hold(now_s))
            elif self.mission_complete:
                actions.append(self._hold_at_end(now_s))
            else:
                actions.append(self._enter_fallback(now_s, "no valid update by e - R"))
        return actions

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

    def on_stage_change(self, now_s: float, stage_index: int, mission_complete: bool = False) -> None:
        """The mission moved to ``stage_index``: results of requests launched for another stage
        never activate (they are recorded as superseded). ``mission_complete``: that was the
        last stage; the last plan's end is then held (``HeldAtEnd``), not a fallback."""
        self.stage_index = stage_index
        self.mission_complete = mission_complete

    def outcome_counts(self) -> dict[str, int]:
        """How many requests ended in each outcome so far."""
        outcomes = {name: 0 for name in (ACCEPTED, REJECTED, MISSED_HANDOFF, UNFINISHED, SUPERSEDED)}
        for record in self.records:
            if record.outcome is not None:
                outcomes[record.outcome] += 1
        return outcomes

    def waiting_s(self, t_start_s: float, t_end_s: float) -> float:
        """Time (s) in the fallback (braking or holding) within [t_start, t_end]."""
        return sum(max(0.0, min(end, t_end_s) - max(start, t_start_s)) for start, end in self.fallback_intervals)

    def summary(self, t_start_s: float, t_end_s: float) -> dict:
        """Flight-level figures over [t_start, t_end]: outcome counts, preparation latency d_n
        P50/P95 (s), and the waiting fraction: time braking or holding in the fallback over the
        flight time (the mission wants motion throughout)."""
        preparation = [r.preparation_s for r in self.records if r.preparation_s is not None]
        waited = self.waiting_s(t_start_s, t_end_s)
        duration = t_end_s - t_start_s
        return {"outcomes": self.outcome_counts(), "requests": len(self.records),
                "preparation_p50_s": float(np.percentile(preparation, 50)) if preparation else None,
                "preparation_p95_s": float(np.percentile(preparation, 95)) if preparation else None,
                "waiting_fraction": waited / duration if duration > 0 else 0.0}

    def finish(self, now_s: float) -> None:
        """End of flight: every request still open or pending is recorded as unfinished."""
        for record in list(self._open.values()):
            self._close(now_s, record, UNFINISHED, "flight ended")
        self._open.clear()
        if self._pending is not None:
            self._close(now_s, self._pending.record, UNFINISHED, "flight ended before t_h")
            self._pending = None
        if self._planning is not None:
            self._close(now_s, self._planning.record, UNFINISHED, "flight ended while planning")
            self._planning = None
        self._leave_fallback(now_s)

    # -- internals --------------------------------------------------------------------------------

    def _recheck(self, plan: HandoffPlan, now_s: float, estimate: StateEstimate) -> str:
        """At activation: is the latest estimate, propagated to now on the committed plan, still
        compatible with the new plan at now? "" if so, else why not."""
        t_s = min(max(estimate.t_s, self.committed.start_s), now_s)
        if not (self.committed.start_s <= t_s and now_s <= self.committed.expiry_s
                and plan.reference.start_s <= now_s <= plan.reference.expiry_s):
            return "activation time outside the plans"
        predicted = phi(estimate.s, estimate.P, t_s, self.committed, self.model, now_s)
        return tracking_mismatch(predicted, plan.reference, self.config.handoff)

    def _close(self, now_s: float, record: RequestRecord, outcome: str, reason: str | None) -> None:
        """Ends ``record`` with its one outcome, recorded."""
        assert record.outcome is None, f"request {record.request_id} already ended as {record.outcome}"
        record.outcome = outcome
        record.reason = reason
        self.recorder.write(REQUEST, now_s, asdict(record))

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
