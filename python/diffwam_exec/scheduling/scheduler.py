"""The FastDreamer scheduler: flight-time compute admission, scheduled handoff and the fallback
deadline (paper sec:fastdreamer, sec:rewrite, fig:async; DESIGN.md "The scheduler's
timestamps"), as a deterministic state machine on the executor clock's ``now_s``.

Events: ``on_frame`` (an image captured at t_n: maybe launch a request), ``on_result`` (a
proposal ready at r_n; or ``begin_result``, a pure ``PlanningJob`` to run off the control
thread, and ``finish_result``), ``on_tick`` (activate at t_h, time requests out, enter the
fallback at e - R). Each returns the actions to carry out; every request ends in exactly one
recorded outcome. The measured planning time (``RequestRecord.planning_s``) is the latency's
planner stage, so later t_h leave room for it.

Up to k requests are in flight (launched, being planned or pending; ``launching``), launched
L̂ / k apart. A result is planned against the plan committed when it arrives; it never activates
once a plan from a later capture is committed, and a later capture's plan replaces an earlier
one's that is pending (``superseded_by_capture_s``). Per request, with e_n - R_n the deadline of
the plan it is expected to replace (R_n = 0 at the start of a plan's terminal tail):
    admit at launch u_n iff L^ + M + R <= B = e_n - u_n, a tick to spare       (eq:budget)
    t_h = u_n + L^ + M, chosen before planning
    early result (r_n <= t_h): plan for t_h, activate at the first tick >= t_h after rechecking
      that the plan it was built on is still the committed one
    late result: re-plan for r_n + planning + margin if a tick before e - R is left, else
      "missed_handoff"; never activate with a stale boundary state
    nothing valid by the last tick before e - R: enter the validated fallback (brake and hold)"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Callable


from diffwam_exec.core import Reference
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.planning.handoff import plan_handoff, tracking_mismatch
from diffwam_exec.planning.handoff_config import HandoffConfig, HandoffPlan
from diffwam_exec.scheduling.latency import PLANNER, LatencyEstimate, LatencyModel, admit, uncovered_time_s
from diffwam_exec.planning.lifting import LiftedProposal
from diffwam_exec.record.recorder import PLAN, REQUEST, NullRecorder, Recorder
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import TrackingModel, phi
from diffwam_exec.scheduling.requests import (
    ACCEPTED,
    Activated,
    Launch,
    MISSED_HANDOFF,
    PLANNING_ERROR,
    REJECTED,
    RequestRecord,
    STATE_MISMATCH,
    SUPERSEDED,
    UNFINISHED,
)
from diffwam_exec.scheduling.plan_record import plan_message
from diffwam_exec.scheduling.planning_job import Pending, PlanningJob
from diffwam_exec.scheduling.launching import (Deadline, checked_max_in_flight, expected_deadline,
    requests_in_flight, spacing_s)
from diffwam_exec.scheduling.fallback_states import FallbackStates
from diffwam_exec.scheduling.flight_figures import FlightFigures


PLANNING_WINDOW = 8  # the last planning times (off the control thread) the next is expected from
# A plan done too late for its t_h is planned again for a later one at most this often.
MAX_REPLANS = 1


@dataclass(frozen=True)
class SchedulerConfig:
    """Timing options (s)."""

    # k: requests in flight at once (launched, being planned or pending), or "auto" (launching.py).
    max_in_flight: int | str = 1
    # The model server's parallel slots: never more requests waiting for a result than this (one
    # more would share a slot and stretch both). None: as many as max_in_flight.
    server_slots: int | None = None
    proposal_horizon_s: float = 5.0     # what a handoff plan covers after its capture, until one is measured
    request_timeout_s: float = 5.0      # a request with no result by then is unfinished
    replan_margin_s: float = 0.05       # a late result is planned for its arrival plus this
    tick_period_s: float = 0.02         # the control loop's period: the fallback starts a tick early, not late
    hold_s: float = 30.0                # the fallback's hover after braking
    # "fastdreamer": prepare the next proposal while the committed plan is flown. "stop_and_wait",
    # the baseline: request only once the plan has ended and the vehicle holds in the fallback.
    policy: str = "fastdreamer"

    handoff: HandoffConfig = field(default_factory=HandoffConfig)

    def __post_init__(self) -> None:
        if self.policy not in ("fastdreamer", "stop_and_wait"):
            raise ValueError(f"policy must be 'fastdreamer' or 'stop_and_wait', got {self.policy!r}")
        object.__setattr__(self, "max_in_flight", checked_max_in_flight(self.max_in_flight))
        if self.server_slots is not None:
            object.__setattr__(self, "server_slots", checked_max_in_flight(self.server_slots, "server_slots"))
        if not self.proposal_horizon_s > 0.0:
            raise InvalidArgumentError(f"proposal_horizon_s must be > 0, got {self.proposal_horizon_s!r}")


class Scheduler(FallbackStates, FlightFigures):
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
        self._deadline = self._deadline_of(initial_plan, None)  # e, R of the plan, computed once
        self.recorder.write(PLAN, initial_plan.start_s, plan_message(0, initial_plan, "initial", None,
                                                                     self._deadline.reserve_s))
        # The capture of the request whose plan is committed (-inf: none, the initial plan or a
        # fallback), and what such plans cover after their capture (None: not measured yet).
        self._committed_capture_s = -math.inf
        self._measured_horizon_s: float | None = None
        self._t_last_launch_s = -math.inf
        self.stage_index = 0
        # The committed plan's proposal and its stage, when a handoff of a proposal made it (the
        # consensus of the next one, consensus.py): none after the initial plan or a fallback.
        self._committed_stage: int | None = None
        self._retained_proposal: Reference | None = None
        self.mission_complete = False  # no more proposals are wanted: the last plan's end is held
        self.in_fallback = False
        self.fallback_plan_id = 0  # the plan id the current (or last) fallback started with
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

    def fallback_deadline_s(self) -> float:
        """e - R of the committed plan (the start of its terminal tail, R = 0, where it has one)."""
        return self._deadline.expiry_s - self._deadline.reserve_s

    def in_flight(self) -> int:
        """Requests launched and not ended that count against k: waiting for their result, being
        planned, or pending. In the fallback, one still waiting that was launched against the
        flying plan does not count: its result may still be used, but it must not keep the
        vehicle holding while a fresh request could be on its way (stop-and-wait would launch one)."""
        return len(self._counted_open()) + (self._planning is not None) + (self._pending is not None)

    def _counted_open(self) -> list[RequestRecord]:
        if not self.in_fallback:
            return list(self._open.values())
        return [r for r in self._open.values() if r.launched_on_plan_id >= self.fallback_plan_id]

    def horizon_s(self) -> float:
        """H: the span of the last proposal handed off to, as it is flown (retimed to the limits),
        or ``proposal_horizon_s`` before any handoff."""
        return self.config.proposal_horizon_s if self._measured_horizon_s is None else self._measured_horizon_s

    def max_in_flight_now(self, estimate: LatencyEstimate | None = None) -> int:
        """k now: the configured one, or what "auto" picks from L̂, M, R and H (``launching``);
        ``estimate``: the latency model's, when the caller has it already."""
        estimate = self.latency.estimate() if estimate is None else estimate
        return requests_in_flight(self.config.max_in_flight, estimate.L_hat_s, estimate.margin_s,
                                  self._committed_reserve_s, self.horizon_s(), self.config.tick_period_s)

    def _commit(self, now_s: float, plan: Reference, why: str, request_id: int | None,
                handoff: HandoffPlan | None = None, deadline: Deadline | None = None) -> None:
        """Makes ``plan`` the committed one, with a new plan id and its reserve R (a ruckig
        calculation, done here once rather than on every tick)."""
        self._earlier_plans.append(self.committed)
        self.committed = plan
        self._committed_stage, self._retained_proposal = None, None  # a handoff sets them after
        self.committed_plan_id += 1
        self._deadline = self._deadline_of(plan, handoff) if deadline is None else deadline
        self.recorder.write(PLAN, now_s, plan_message(self.committed_plan_id, plan, why, request_id,
                                                      self._committed_reserve_s, handoff))
        self._committed_capture_s = -math.inf  # a handoff sets it after

    # -- events -----------------------------------------------------------------------------------

    def on_frame(self, now_s: float, t_capture_s: float) -> list[Launch]:
        """An image captured at ``t_capture_s`` is available at ``now_s``: launch a request if
        fewer than k are in flight, the last launch was at least L̂ / k ago (while one is in
        flight), and the budget admits it against the plan it is expected to be planned against
        (never once the mission is complete; stop-and-wait: only in the fallback, one at a time)."""
        in_flight = holding = self.in_flight()
        if self.mission_complete:
            return []
        estimate = self.latency.estimate()
        if self.config.policy == "stop_and_wait":
            if not self.in_fallback or in_flight:
                return []
            k = 1
        else:
            k = self.max_in_flight_now(estimate)
            # With k > 1 a pending plan, its result in, no longer holds a place: it only waits
            # for its t_h, and the next capture must be on its way by then.
            holding = in_flight - (self._pending is not None and k > 1)
            slots = self.config.server_slots
            if holding >= k or (slots is not None and len(self._open) >= slots):
                return []
        if in_flight and now_s - self._t_last_launch_s < spacing_s(estimate.L_hat_s, k):
            return []
        deadline = expected_deadline(self._deadline, *self._newest_in_flight(), self.horizon_s())
        # A tick early: t_h must leave a tick at or before e - R to activate on.
        admitted, window = admit(estimate.L_hat_s, estimate.margin_s, deadline.reserve_s + self.config.tick_period_s,
                                 now_s, max(now_s, deadline.expiry_s))
        if not admitted:
            return []
        record = RequestRecord(
            request_id=len(self.records), mission_id=self.mission_id, planned_against_plan_id=self.committed_plan_id,
            stage_index=self.stage_index, t_capture_s=t_capture_s, t_launch_s=now_s, t_expiry_s=deadline.expiry_s,
            t_handoff_s=window[0], budget_s=deadline.expiry_s - now_s, L_hat_s=estimate.L_hat_s,
            margin_s=estimate.margin_s, reserve_s=deadline.reserve_s, launched_on_plan_id=self.committed_plan_id,
            in_flight_at_launch=holding + 1, reserve_rule=deadline.rule)
        self.records.append(record)
        self._open[record.request_id] = record
        self._t_last_launch_s = now_s
        return [Launch(record.request_id, t_capture_s)]

    def _newest_in_flight(self) -> tuple[float | None, Deadline | None]:
        """The newest capture in flight, and its plan's deadline when it is pending (else None)."""
        records = [*self._counted_open(), *(job.record for job in (self._planning, self._pending) if job is not None)]
        if not records:
            return None, None
        newest = max(records, key=lambda record: record.t_capture_s)
        if self._pending is not None and self._pending.record is newest:
            return newest.t_capture_s, self._pending.deadline
        return newest.t_capture_s, None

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
            return None  # timed out or superseded already, or unknown: its outcome is recorded
        if self._planning is not None:
            raise InvalidArgumentError(f"request {request_id}: request {self._planning.record.request_id} is being "
                                       "planned; results are planned one at a time (finish_result first)")
        if lifted is not None and not (failed or rejected) and not isinstance(estimate, StateEstimate):
            raise InvalidArgumentError(f"a result with a proposal needs the latest StateEstimate, got {type(estimate).__name__}")
        del self._open[request_id]
        record.t_ready_s = now_s
        if not failed:  # the margin's adaptive conformal level learns from every result that came
            record.late = now_s + self.expected_planning_s() > record.t_handoff_s
            self.latency.observe(record.late)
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
        """(outcome, reason) of a result that ends without planning, else None: it is then
        planned against the plan committed now (a late one, or one whose t_h lies past that
        plan's deadline, for a new t_h)."""
        if failed or not has_proposal:
            return UNFINISHED, failed or "no proposal"
        if record.stage_index != self.stage_index:
            return SUPERSEDED, f"mission stage {self.stage_index} active since launch"
        pending = self._pending
        for later_s, what in ((self._committed_capture_s, "committed"),
                              (-math.inf if pending is None else pending.record.t_capture_s, "pending")):
            if later_s > record.t_capture_s:
                record.superseded_by_capture_s = later_s
                return SUPERSEDED, f"a plan from the later capture at {later_s:.3f} s is {what}"
        record.planned_against_plan_id = self.committed_plan_id
        latest_s = self.fallback_deadline_s() - self.config.tick_period_s
        if pending is not None and record.t_handoff_s > latest_s:
            return SUPERSEDED, (f"t_h {record.t_handoff_s:.3f} s lies past the deadline {latest_s:.3f} s of the "
                                f"plan it would replace, and the plan from capture {pending.record.t_capture_s:.3f} s "
                                "is pending")
        # Late, too late to be planned by t_h, or t_h past the deadline (the plan it was expected
        # to replace did not come): realign and revalidate, or give up.
        if record.late or record.t_handoff_s > latest_s:
            t_h = self._rescheduled_t_h(now_s)
            if t_h is None:
                return MISSED_HANDOFF, self._missed_reason(now_s)
            record.t_handoff_s = t_h
            record.rescheduled = True
        return None

    def _missed_reason(self, now_s: float) -> str:
        planning_s = self.expected_planning_s()
        t_h = now_s + planning_s + self.config.replan_margin_s
        return (f"ready at {now_s:.3f} s: planned by {now_s + planning_s:.3f} s, plus the re-plan margin t_h "
                f"{t_h:.3f} s, after e - R less a tick {self.fallback_deadline_s() - self.config.tick_period_s:.3f} s")

    def _rescheduled_t_h(self, now_s: float) -> float | None:
        """The t_h of a result planned from ``now_s`` that misses its own t_h: when its planning
        is expected to be done, plus the re-plan margin; None when that leaves no tick before
        e - R."""
        t_h = now_s + self.expected_planning_s() + self.config.replan_margin_s
        return t_h if t_h <= self.fallback_deadline_s() - self.config.tick_period_s else None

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
        pending = self._pending
        if pending is not None:  # the later capture's plan is the one kept (a later result may replace an earlier)
            earlier, later = (pending.record, record) if pending.record.t_capture_s <= record.t_capture_s else (record, pending.record)
            earlier.superseded_by_capture_s = later.t_capture_s
            self._close(now_s, earlier, SUPERSEDED, f"a plan from the later capture at {later.t_capture_s:.3f} s is pending")
            if earlier is record:
                return None
        self._pending = Pending(record, outcome, self._deadline_of(outcome.reference, outcome))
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
            record.late = True
            self.latency.observe(True)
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
                self._activate(now_s, pending)
                actions.append(Activated(self.committed_plan_id, self.committed, now_s, pending.record.request_id))
        # The last tick before e - R enters the fallback: a plan still pending cannot activate
        # at or before it (it is superseded at its t_h). In the fallback, the hold is extended the
        # same way before it runs out: the vehicle is never without a reference.
        if now_s + self.config.tick_period_s > self.fallback_deadline_s():
            if self.in_fallback:
                actions.append(self._extend_hold(now_s))
            elif self.mission_complete:
                actions.append(self._hold_at_end(now_s))
            else:
                actions.append(self._enter_fallback(now_s, "no valid update by e - R"))
        return actions

    def _activate(self, now_s: float, pending: Pending) -> None:
        """Commits ``pending``'s plan; requests still waiting for a result of an earlier capture
        can never activate now, and end superseded (their results are ignored when they come)."""
        record = pending.record
        self._commit(now_s, pending.plan.reference, "handoff", record.request_id, pending.plan, pending.deadline)
        self._committed_stage, self._retained_proposal = record.stage_index, pending.plan.retained_proposal
        self._committed_capture_s = record.t_capture_s
        proposal = pending.plan.retained_proposal  # its whole span, as flown: the horizon a capture gives
        self._measured_horizon_s = (proposal.expiry_s - proposal.start_s if proposal is not None
                                    else self._deadline.expiry_s - record.t_capture_s)
        record.t_activated_s = now_s
        self._close(now_s, record, ACCEPTED, None)
        for earlier in [r for r in self._open.values() if r.t_capture_s < record.t_capture_s]:
            del self._open[earlier.request_id]
            earlier.superseded_by_capture_s = record.t_capture_s
            self._close(now_s, earlier, SUPERSEDED, f"a plan from the later capture at {record.t_capture_s:.3f} s is "
                                                    "committed")

    def on_stage_change(self, now_s: float, stage_index: int, mission_complete: bool = False) -> None:
        """The mission moved to ``stage_index``: results of requests launched for another stage
        never activate (they are recorded as superseded). ``mission_complete``: that was the
        last stage; the last plan's end is then held (``HeldAtEnd``), not a fallback."""
        self.stage_index = stage_index
        self.mission_complete = mission_complete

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
