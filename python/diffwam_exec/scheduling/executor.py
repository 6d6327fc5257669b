"""The executor's functional core: one mission flown with the FastDreamer scheduler.

``MissionExecutor`` ties together what a flight needs between the autopilot link and the
proposal source, with no threads, sockets or clocks of its own (the shell feeds it events with
the executor clock's ``now_s``):

* ``on_pose``: a body pose ``T_w_b`` (world NED, body FRD) at ``t_s`` from the state estimate:
  goes into the pose history (capture-time lifting) and to the mission manager, whose verified
  progress alone completes stages;
* ``on_estimate``: the latest p, v, a estimate (the handoff planner's boundary state);
* ``on_frame``: an image captured at ``t_capture_s``: if the scheduler admits a request, the
  rewriter turns the active stage into a condition in the capture camera frame and a
  ``ProposalRequest`` comes back for the shell to hand to the source;
* ``on_result``: a ``ProposalResult`` for a request: the scheduler plans its handoff (or, off
  a shell's control thread: ``begin_result``, the job's ``run()``, ``finish_result``);
* ``on_tick``: a control tick: the scheduler activates, times out, falls back; the setpoint is
  the committed reference sampled at ``now_s``.

Every decision goes through the recorder (``recorder.Recorder``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from diffwam_exec.core import SAMPLE, PoseHistory, Reference
from diffwam_exec.errors import CoreError, InvalidArgumentError, OutOfRangeError
from diffwam_exec.planning.fallback import MotionState, brake_and_hold
from diffwam_exec.core.geometry import CameraExtrinsic, Pose
from diffwam_exec.scheduling.latency import COMMUNICATION, STAGES, LatencyModel
from diffwam_exec.planning.lifting import lift_proposal
from diffwam_exec.mission.manager import MissionManager
from diffwam_exec.mission.rewriter import (
    PromptRewriter,
    RuleBasedRewriter,
    DESCENDS_ONLY,
    TURNS_IN_PLACE,
    held_in_place,
)
from diffwam_exec.mission.stages import PassCrossing, StageCompletion
from diffwam_exec.record.recorder import LAUNCH, PROPOSAL, STAGE, SUMMARY, NullRecorder, Recorder
from diffwam_exec.scheduling.requests import FallbackEntered
from diffwam_exec.scheduling.planning_job import PlanningJob
from diffwam_exec.scheduling.scheduler import Scheduler, SchedulerConfig
from diffwam_exec.sources import STATUS_FAILED, STATUS_OK, Condition, ProposalResult, ProposalSource
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import ReferenceSample, TrackingModel, sample_reference


CONDITION_HISTORY = 64
"""How many past conditions the rewriter sees (eq:prompt_rewrite's h_n keeps the mission's
progress itself; the conditions are context)."""


@dataclass(frozen=True)
class ProposalRequest:
    """What the shell hands to the proposal source: ``source.request(image, t_capture_s,
    condition)``, and the result back with ``request_id``."""

    request_id: int
    image: object
    t_capture_s: float
    condition: Condition


@dataclass(frozen=True)
class Tick:
    """One control tick's outcome: the ``setpoint`` to send and the scheduler's actions
    (``Activated`` / ``FallbackEntered``)."""

    setpoint: ReferenceSample
    actions: tuple


LATE_TICK_TOLERANCE_S = 0.5
"""How far before the committed plan's start a tick may be (s). A control loop woken late (a
stolen CPU) acts for its scheduled tick after another of its checks, at the later wake-up time,
committed a plan from there (the fallback on lost telemetry): that tick sends the plan's start.
A tick further before it is a defect and raises."""

REST_SPEED_M_S = 0.1
"""A plan slower than this (m/s) is at rest: a turn in place holds where the committed plan comes to rest."""


def ask_source(source: ProposalSource, request: ProposalRequest, elapsed_s) -> ProposalResult:
    """``source.request`` for ``request``, with an exception turned into a failed result (its
    type and message; ``elapsed_s()`` gives the latency to report): a crashing source is a
    failed request, never a crashed executor; so is a return value that is not a
    ``ProposalResult``."""
    try:
        result = source.request(request.image, request.t_capture_s, request.condition)
        if not isinstance(result, ProposalResult):
            raise InvalidArgumentError(f"the source returned a {type(result).__name__}, not a ProposalResult")
        return result
    except Exception as error:  # noqa: BLE001 - any failure of the source is the request's failure
        return ProposalResult(STATUS_FAILED, None, request.t_capture_s, max(0.0, float(elapsed_s())),
                              error=f"source raised {type(error).__name__}: {error}")


def estimated_state(estimate: StateEstimate, yaw_rad: float) -> MotionState:
    """The estimate's p, v, a with ``yaw_rad`` (rad, NED), yaw rate 0: what a brake starts from."""
    return MotionState(estimate.s[SAMPLE.p], estimate.s[SAMPLE.v], estimate.s[SAMPLE.a], yaw_rad, 0.0)


def hold_plan(estimate: StateEstimate, yaw_rad: float, t_s: float, config: SchedulerConfig) -> Reference:
    """The initial plan: brake from the estimated state at ``t_s`` and hover (the fallback)."""
    return brake_and_hold(estimated_state(estimate, yaw_rad), t_s, config.handoff.limits, config.hold_s).reference


class MissionExecutor:
    """See the module docstring. Construct with the first pose and estimate (the initial plan is
    a hold where the vehicle is); ``extrinsic`` is the camera's ``B_T_C`` (a ``CameraExtrinsic``
    fixed to the body, a ``geometry.StabilisedCamera`` or ``geometry.GimbalCamera``: anything with
    ``at(T_w_b, t_s)``)."""

    def __init__(self, mission: MissionManager, extrinsic: CameraExtrinsic, t_s: float, T_w_b, estimate: StateEstimate,
                 rewriter: PromptRewriter | None = None, latency: LatencyModel | None = None,
                 model: TrackingModel | None = None, config: SchedulerConfig | None = None,
                 recorder: Recorder | None = None, history_capacity: int = 4096,
                 history_tolerance_s: float = 0.02) -> None:
        if not isinstance(mission, MissionManager):
            raise InvalidArgumentError(f"mission must be a MissionManager, got {type(mission).__name__}")
        self.mission = mission
        self.extrinsic = extrinsic
        self.rewriter = RuleBasedRewriter() if rewriter is None else rewriter
        self.config = SchedulerConfig() if config is None else config
        self.recorder = NullRecorder() if recorder is None else recorder
        self.history = PoseHistory(history_capacity, history_tolerance_s)
        self.history_tolerance_s = float(history_tolerance_s)
        # The conditions sent so far, oldest first (the rewriter's history), the last 64.
        self.conditions: deque[Condition] = deque(maxlen=CONDITION_HISTORY)
        # Requests are launched only while engaged (the autopilot follows our setpoints) and
        # the state estimate is good; the shell decides both.
        self.engaged = True
        self.estimate_ok = True
        self._scheduler: Scheduler | None = None  # made below, once the first pose is in
        # Each forward crossing of a pass_object stage's line: (t_s, stage index, the crossing).
        self.pass_crossings: list[tuple[float, int, PassCrossing]] = []
        self._estimate: StateEstimate | None = None
        self.t_start_s = float(t_s)
        self.on_estimate(estimate)
        self.on_pose(t_s, T_w_b)
        initial = hold_plan(estimate, Pose(np.asarray(T_w_b, dtype=np.float64)).yaw_ned, t_s, self.config)
        self._scheduler = Scheduler(initial, LatencyModel() if latency is None else latency,
                                   TrackingModel.second_order() if model is None else model,
                                   self.config, mission.mission_id, recorder=self.recorder)

    # -- inputs from the state estimate ----------------------------------------------------------

    def on_estimate(self, estimate: StateEstimate) -> None:
        if not isinstance(estimate, StateEstimate):
            raise InvalidArgumentError(f"estimate must be a StateEstimate, got {type(estimate).__name__}")
        self._estimate = estimate

    def on_pose(self, t_s: float, T_w_b) -> tuple[StageCompletion, ...]:
        """Body pose ``T_w_b`` (4, 4) at ``t_s``: into the pose history, then the mission.
        Returns the stage completed, if any (the scheduler is told at once)."""
        pose = Pose(np.asarray(T_w_b, dtype=np.float64))  # validated before anything changes
        self.history.push(t_s, pose.matrix)
        stage_index = self.mission.active_index
        completions = self.mission.update(t_s, pose.p, pose.yaw_ned)
        crossing = self.mission.pass_crossing
        if crossing is not None and not (self.pass_crossings and self.pass_crossings[-1][2] is crossing):
            self.pass_crossings.append((t_s, stage_index, crossing))
            self.recorder.write(STAGE, t_s, {"event": "crossed", "stage_index": stage_index, "offset_m": crossing.offset_m,
                                             "band_m": list(crossing.band_m), "counted": crossing.counted})
        return self._stages_completed(t_s, completions)

    def on_touchdown(self, t_s: float) -> tuple[StageCompletion, ...]:
        """The autopilot's land detector reports the vehicle on the ground after the executor
        handed the landing over: an active land stage is complete
        (``MissionManager.confirm_touchdown``). Returns the stage completed, if any."""
        return self._stages_completed(t_s, self.mission.confirm_touchdown(t_s), by="land_detector")

    def _stages_completed(self, t_s: float, completions: tuple[StageCompletion, ...],
                          by: str = "motion") -> tuple[StageCompletion, ...]:
        """Record the stages just completed (``by`` what: the executed motion or the autopilot's
        land detector) and tell the scheduler at once."""
        for completion in completions:
            self.recorder.write(STAGE, t_s, {"event": "completed", "stage_index": completion.stage_index,
                                             "maneuver": completion.maneuver, "by": by})
            if self.mission.completed:
                self.recorder.write(STAGE, t_s, {"event": "mission_completed", "mission_id": self.mission.mission_id})
            if self._scheduler is not None:
                self._scheduler.on_stage_change(t_s, self.mission.active_index, self.mission.completed)
        return completions

    def covers_capture(self, t_capture_s: float) -> bool:
        """Whether the pose history reaches ``t_capture_s`` (within its tolerance), so that a frame
        captured then can be lifted: a shell holds a frame back until the telemetry covering it
        is in. A capture older than the history is covered here and refused by ``on_frame``."""
        if not len(self.history):
            return False
        return t_capture_s <= self.history.span()[1] + self.history_tolerance_s

    @property
    def scheduler(self) -> Scheduler:
        return self._scheduler

    # -- proposals -------------------------------------------------------------------------------

    def on_frame(self, now_s: float, t_capture_s: float, image: object, frame_source: str = "") -> list[ProposalRequest]:
        """A frame captured at ``t_capture_s`` (inside the pose history), available at ``now_s``;
        ``frame_source`` names what stamped it (``frames.CapturedFrame.source``, recorded with
        the launch). Nothing is requested once the mission is complete, while not engaged or
        while the estimate is lost."""
        if self.mission.completed or not self.engaged or not self.estimate_ok:
            return []
        T_w_b = self.history.at(t_capture_s)  # OutOfRangeError before the scheduler commits to anything
        T_w_c = T_w_b @ self.extrinsic.at(T_w_b, t_capture_s).T_b_c.matrix
        requests = []
        for launch in self.scheduler.on_frame(now_s, t_capture_s):  # rewrite only what is launched
            try:
                condition = self.rewriter.rewrite(image, self.mission, tuple(self.conditions), T_w_c)
            except Exception as error:  # noqa: BLE001 - the request fails, recorded; the flight goes on
                self.scheduler.on_result(now_s, launch.request_id, None, None, None,
                                         f"rewrite failed: {type(error).__name__}: {error}")
                continue
            self.conditions.append(condition)
            self.recorder.write(LAUNCH, now_s, {"request_id": launch.request_id, "t_capture_s": t_capture_s,
                                                "frame_source": frame_source,
                                                "maneuver": condition.maneuver, "params": dict(condition.params),
                                                "stage_index": condition.stage_index, "T_w_c": T_w_c})
            requests.append(ProposalRequest(launch.request_id, image, t_capture_s, condition))
        return requests

    def on_result(self, now_s: float, request_id: int, result: ProposalResult) -> None:
        """The source's answer to ``request_id``, ready at ``now_s``, planned at once (the
        deterministic flights). A shell with a control thread plans off it instead:
        ``begin_result``, ``PlanningJob.run()``, ``finish_result``."""
        job = self.begin_result(now_s, request_id, result)
        if job is not None:
            self.finish_result(now_s, job, job.run())

    def begin_result(self, now_s: float, request_id: int, result: ProposalResult) -> PlanningJob | None:
        """The source's answer to ``request_id``, ready at ``now_s``, recorded; returns the
        scheduler's ``PlanningJob`` for it (None when it ends without planning). The latency
        model learns the source's stage timings plus, as communication, whatever of now_s - u_n
        the source's own latency does not account for (queueing, transport), and the planner
        stage that ``finish_result`` is given; the input, output and validation stages are not
        measured here and count 0."""
        if not isinstance(result, ProposalResult):
            raise InvalidArgumentError(f"result must be a ProposalResult, got {type(result).__name__}")
        message = {"request_id": request_id, "status": result.status, "t_capture_s": result.t_capture_s,
                   "latency_s": result.latency_s, "stage_timings_s": dict(result.stage_timings_s),
                   "error": result.error}
        record = self._scheduler.open_request(request_id)
        lifted, lift_error = None, ""
        if result.status == STATUS_OK:
            message.update(delta_s=result.proposal.delta_s, poses_cn_ck=result.proposal.poses_cn_ck)
            # Lifted once, at the capture pose of the request: for the record and for planning.
            t_capture_s = record.t_capture_s if record is not None else result.t_capture_s
            try:
                lifted = self._lift(result.proposal, t_capture_s)
                message.update(p_w_bk=lifted.p_w_bk, yaw_ned_rad=lifted.yaw_ned_rad)
            except (CoreError, ValueError) as error:  # a bad proposal is a rejection, never a crash
                lift_error = f"{type(error).__name__}: {error}"
                message.update(lift_error=str(error))
        self.recorder.write(PROPOSAL, now_s, message)
        timings = None
        if result.stage_timings_s and record is not None:
            timings = dict.fromkeys(STAGES, 0.0)
            timings.update(result.stage_timings_s)
            timings[COMMUNICATION] = max(0.0, now_s - record.t_launch_s - result.latency_s)
        failed = "" if result.status == STATUS_OK else f"{result.status}: {result.error}"
        return self._scheduler.begin_result(now_s, request_id, lifted, self._estimate, timings, failed, lift_error)

    def finish_result(self, now_s: float, job: PlanningJob, outcome, planning_s: float = 0.0) -> PlanningJob | None:
        """``job``'s outcome (``job.run()``), done at ``now_s`` after ``planning_s`` of planning;
        a new job to run and finish when it was done too late for its t_h: see
        ``Scheduler.finish_result`` (planned again from the latest estimate)."""
        return self._scheduler.finish_result(now_s, job, outcome, planning_s, self._estimate)

    def on_estimate_lost(self, now_s: float, reason: str) -> FallbackEntered | None:
        """The estimate (or the link) is lost: enter the fallback now and launch nothing until
        ``on_estimate_restored``. Returns the fallback entered (None if already in it)."""
        self.estimate_ok = False
        return self._scheduler.enter_fallback(now_s, reason)

    def on_estimate_jump(self, now_s: float, estimate: StateEstimate, yaw_rad: float) -> FallbackEntered:
        """The estimate jumped and stayed (an EKF reset upstream moved the local frame): the
        committed reference is in the old frame, so brake from the new estimate and hold there;
        requests planned before are superseded (the plan changed)."""
        self.on_estimate(estimate)
        return self._scheduler.enter_fallback(now_s, "estimate jumped", estimated_state(estimate, yaw_rad))

    def on_estimate_restored(self, now_s: float) -> None:
        """Good estimates again: requests may be launched; the fallback stays committed until a
        proposal takes over from it."""
        self.estimate_ok = True

    # -- control ---------------------------------------------------------------------------------

    def on_tick(self, now_s: float) -> Tick:
        """Scheduler actions at ``now_s``, then the committed reference there. The committed
        plan always covers ``now_s`` (the fallback holds for ``hold_s``); if it ever did not,
        ``OutOfRangeError`` says so rather than sending something unvalidated."""
        reference, t_sample_s, actions = self.on_tick_reference(now_s)
        return Tick(sample_reference(reference, t_sample_s), actions)

    def on_tick_reference(self, now_s: float) -> tuple[Reference, float, tuple]:
        """``on_tick`` without the sample: the scheduler's actions at ``now_s``, the committed
        reference and the time to sample it at (``now_s``, kept inside its span: a tick up to
        ``LATE_TICK_TOLERANCE_S`` before a plan committed at a later clock reading gets its start).
        The MAVLink shell samples and frames it in one core call
        (``AutopilotLink.send_reference_setpoint``)."""
        actions = tuple(self.scheduler.on_tick(now_s, self._estimate))
        committed = self.scheduler.committed
        if not committed.start_s - LATE_TICK_TOLERANCE_S <= now_s <= committed.expiry_s:
            raise OutOfRangeError(f"no committed reference at {now_s} s: plan covers "
                                  f"[{committed.start_s}, {committed.expiry_s}] s")
        return committed, min(max(now_s, committed.start_s), committed.expiry_s), actions

    def finish(self, now_s: float, extra: dict | None = None) -> dict:
        """End of flight: open requests are closed; returns (and records) the scheduler's summary
        with the mission's stage history, the flight's span and ``extra`` (the shell's own
        figures)."""
        self.scheduler.finish(now_s)
        summary = self.scheduler.summary(self.t_start_s, now_s)
        summary["stages_completed"] = [c.stage_index for c in self.mission.history]
        summary["mission_completed"] = self.mission.completed
        summary["t_start_s"], summary["t_end_s"] = self.t_start_s, now_s
        summary.update(extra or {})
        self.recorder.write(SUMMARY, now_s, summary)
        return summary

    # -- internals --------------------------------------------------------------------------------

    def _lift(self, proposal, t_capture_s: float):
        """Lifted at the capture pose, with the camera's extrinsic at that pose (a stabilised
        camera's B_T_C follows the body's tilt); held in place where the stage turns in place
        (``mission.held_in_place``); marked ``descends_only`` where the stage only descends
        (``mission.DESCENDS_ONLY``: the planner keeps it below where the vehicle stops descending)."""
        T_w_b = Pose(self.history.at(t_capture_s))
        lifted = lift_proposal(proposal, self.extrinsic.at(T_w_b, t_capture_s), T_w_b, t_capture_s)
        stage = self.mission.active_stage
        if stage is not None and stage.maneuver in DESCENDS_ONLY:
            return replace(lifted, descends_only=True)
        if stage is None or stage.maneuver not in TURNS_IN_PLACE:
            return lifted
        return held_in_place(stage, lifted, self._rest_point_w(self._estimate.t_s))

    def _rest_point_w(self, t_s: float) -> np.ndarray:
        """Where the vehicle comes to rest from ``t_s`` on (world NED m): where the committed plan
        first slows below ``REST_SPEED_M_S``, else where braking from it at ``t_s`` stops. A turn
        in place holds there, so a vehicle still flying out the stage before is never pulled back."""
        committed = self.scheduler.committed
        t_from = min(max(t_s, committed.start_s), committed.expiry_s)
        times = np.append(np.arange(t_from, committed.expiry_s, 0.05), committed.expiry_s)
        samples = committed.evaluate_many(times)
        slow = np.flatnonzero(np.linalg.norm(samples[:, SAMPLE.v], axis=1) < REST_SPEED_M_S)
        if slow.size:
            return samples[slow[0], 0:3]
        state = MotionState.from_reference(committed, t_from)
        return np.asarray(brake_and_hold(state, t_from, self.scheduler.config.handoff.limits, 1.0).hold_position_ned)
