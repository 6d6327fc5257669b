"""The executor on a MAVLink link: the imperative shell around ``executor.MissionExecutor``.

Threads, each with one job:

* receive (``_receive_loop``): telemetry into the state estimator (filterpy), poses and
  estimates into the core, camera trigger times into the frame queue, heartbeats, ACKs; two
  below the control thread's priority (it holds the lock and the GIL the control thread waits
  for), and the flight record's writer three below;
* control (the caller's thread, ``run``): at ``rates.setpoint_hz`` on the clock: send the
  setpoint (sampled and framed in one core call), then hand frames to the core (which may launch
  a request), watch telemetry and the autopilot's mode, print progress, and take the scheduler's
  actions for the next tick (``_decide``). It wakes
  ``rates.warm_up_ms`` before each tick, makes the tick's frame (and on UDP links warms the
  send path with it: ``mavlink.send_path.SendPathWarmer``) and spins until the tick, which only sends
  that frame, so the tick finds its code and data in the CPU caches;
* planner (``_plan_loop``): plans each result's handoff (``MissionExecutor.begin_result``, the
  job's ``run()`` outside the lock, ``finish_result``). Planning takes 5-20 ms of CPU, more on a
  loaded machine: on the control thread it made ticks late and, past two periods, skipped them.
  It runs just below the control thread's priority (``realtime.raise_helper_thread``), so that
  no other job on the machine preempts it while it holds the GIL the control thread waits for;
* proposal source (``sources.process``: its own process by default, else ``SourceWorker``
  threads): runs the source's blocking ``request`` off the control thread and delivers each
  result no earlier than launch + its reported latency (so a scripted source's simulated latency
  is real on the clock, and a real one's is what it took);
* commander: the mode switch and arming, which wait for ACKs while the setpoint stream goes on
  (PX4 accepts OFFBOARD only after setpoints have streamed for a second).

The core is touched under one lock. Exit codes: ``exit_codes``. The bases of ``MavlinkExecutor``
hold the receive thread (``intake``), the planner, the watchers, the landing and the text.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from dataclasses import replace

import numpy as np

from diffwam_exec.core import SAMPLE
from diffwam_exec.mavlink.clock import Clock
from diffwam_exec.config import ExecutorConfig, latency_prior, scheduler_config, setpoint_lead_s, tracking_model
from diffwam_exec.errors import CoreError
from diffwam_exec.scheduling.executor import MissionExecutor
from diffwam_exec.sources.frames import (CLOCK, DEVICE, CapturedFrame, ClockFrames, DeviceFrames,
    FrameWatchdog, open_video_device)
from diffwam_exec.core.geometry import CameraExtrinsic, GimbalCamera, Pose, StabilisedCamera
from diffwam_exec.mavlink.link import AutopilotLink
from diffwam_exec.mavlink.protocol import (ARDUPILOT, ATTITUDE_QUATERNION, EXTENDED_SYS_STATE,
    LANDED_STATE_ON_GROUND, LOCAL_POSITION_NED, PX4, CommandRejectedError, LinkError, NoHeartbeatError)
from diffwam_exec.mission.manager import MissionManager
from diffwam_exec.mission.rewriter import RuleBasedRewriter
from diffwam_exec.mission.builtin import describe, mission_stages, proposal_source
from diffwam_exec.mavlink.commands import AutopilotCommands
from diffwam_exec.mavlink.flight_stats import FlightStats
from diffwam_exec.mavlink.realtime import control_thread_priority, raise_helper_thread, realtime_interpreter, unraised
from diffwam_exec.record.recorder import CONFIG, LINK, SETPOINT, NullRecorder, Recorder
from diffwam_exec.scheduling.latency import LatencyModel
from diffwam_exec.scheduling.launching import source_workers
from diffwam_exec.sources.process import ResultWorker, SourceWorker, process_worker
from diffwam_exec.sources import ProposalSource
from diffwam_exec.estimation.state_estimation import EstimatorConfig, StateEstimator
from diffwam_exec.planning.trajectory import describe_tracking
from diffwam_exec.mavlink.exit_codes import (EXIT_ESTIMATE_LOST, EXIT_INCOMPLETE, EXIT_INTERRUPTED,
    EXIT_MODE_REFUSED, EXIT_NO_ESTIMATE, EXIT_NO_HEARTBEAT, EXIT_OK, EXIT_USAGE)
from diffwam_exec.mavlink.intake import TelemetryIntake
from diffwam_exec.mavlink.landing import LandingHandover
from diffwam_exec.mavlink.planner_thread import PlannerThread
from diffwam_exec.mavlink.progress_text import ProgressText
from diffwam_exec.mavlink.watch import FlightWatch


PLANNING_PRIOR_WALL_S = 0.03  # a handoff's planning before any is measured (wall s; 5-20 ms CPU measured)


class MavlinkExecutor(TelemetryIntake, PlannerThread, FlightWatch, LandingHandover, ProgressText):
    """One flight: ``run()`` returns an exit code (``EXIT_*``) and leaves ``summary`` set.

    ``stages``: the mission's stages (default: the configured mission, laid out from where the
    vehicle is when the core starts). ``source``: default the configured one. ``max_duration_s``:
    clock seconds after the core starts before giving up (None: until the mission completes).
    ``settle_s``: after completion, how long to keep streaming before landing/stopping.
    ``source_factory``: a picklable callable making the source, to run it in its own process
    (``sources.process``; the setpoint stream then never waits for the source's GIL); without
    it ``source`` runs on threads of this process."""

    def __init__(self, link: AutopilotLink, config: ExecutorConfig, clock: Clock, recorder: Recorder | None = None,
                 source: ProposalSource | None = None, stages=None, max_duration_s: float | None = None,
                 settle_s: float = 2.0, out=sys.stdout, source_factory=None) -> None:
        self.link = link
        self.config = config
        self.clock = clock
        self.recorder = NullRecorder() if recorder is None else recorder
        self.source_factory = source_factory
        self._worker = None  # the process worker, when there is a factory
        self.source = None if source_factory is not None else (proposal_source(config) if source is None else source)
        self._stages = stages
        self.max_duration_s = max_duration_s
        self.settle_s = settle_s
        self.out = out
        self.estimator = StateEstimator(EstimatorConfig(max_gap_s=config.link.telemetry_loss_s))
        camera = config.camera
        if camera.mount == "gimbal":  # fed by the receive thread
            self.extrinsic = GimbalCamera(camera.lever_arm_b_m)
        elif camera.mount == "stabilised":
            self.extrinsic = StabilisedCamera(math.radians(camera.pitch_down_deg), camera.lever_arm_b_m)
        else:
            self.extrinsic = CameraExtrinsic.forward(math.radians(camera.pitch_down_deg), camera.lever_arm_b_m)
        self.scheduler_config = scheduler_config(config)
        self.core: MissionExecutor | None = None
        self.stats = FlightStats()
        self.summary: dict | None = None
        self.frames_dropped = 0
        self.frames_received = 0
        self._frames_seen = 0  # frames_received at the last watchdog check
        self.frame_watchdog = FrameWatchdog(camera.frame_silence_s)
        self._refusals_said: set[int] = set()  # request ids whose rejection or missed handoff was said
        self._refusals_open_from = 0           # requests before this index are all closed and said
        self._crossings_said = 0               # core.pass_crossings said so far
        self._clock_frames = ClockFrames(camera.frame_s) if camera.frames == CLOCK else None
        self._device_frames: DeviceFrames | None = None  # opened when the flight starts
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.commands = AutopilotCommands(link, config.link, clock, self._say, self._stop)
        self._frames: deque[CapturedFrame] = deque(maxlen=64)  # oldest first, capture times on the executor clock
        self._t_last_position_s: float | None = None
        self._fatal: tuple[int, str] | None = None
        self._planner_stop = threading.Event()            # set when the flight ends (before the summary)
        self._planner_error: BaseException | None = None  # raised on the control thread, as before
        self.planner_priority = ""
        self._threads: list[threading.Thread] = []
        self._ever_engaged = False
        self._skew_reported = 0.0
        self._position_resets_seen = 0
        self.ground_down_m = 0.0            # NED down of the ground (HOME_POSITION z where the autopilot says)
        self._landing_handed_over = False   # MAV_CMD_NAV_LAND sent over the pad: the autopilot touches down
        self._t_land_request_s = -math.inf
        self._resets_seen = 0
        self._t_reengage_s = -math.inf

    # -- the flight ----------------------------------------------------------------------------------

    def run(self) -> int:
        # A short GIL switch interval, and no full garbage collection of the heap that was
        # there before the flight (up to 0.55 s with torch loaded): see ``realtime``.
        try:
            with realtime_interpreter():
                return self._run()
        except KeyboardInterrupt:
            self._say("interrupted: setpoint stream stopped, the autopilot's own failsafe takes over")
            if self.core is not None and self.summary is None:
                with self._lock:
                    self.summary = self.core.finish(self.clock.now_s(), self._shell_stats())
                self._say(self.summary_table())
            return EXIT_INTERRUPTED
        finally:
            self.commands.restore_guid_timeout()  # on every exit, while the receive thread still runs
            if self._worker is not None:
                self._worker.stop()
            if self._device_frames is not None:
                self._device_frames.stop()
            self._stop.set()
            for thread in self._threads:
                thread.join(timeout=1.0)
            if self.core is not None and self.summary is None:
                self.summary = self.core.finish(self.clock.now_s())

    def stop(self) -> None:
        """Ask ``run`` to stop streaming and return EXIT_INTERRUPTED (from another thread or a
        signal handler: SIGTERM)."""
        self._stop.set()

    def _run(self) -> int:
        link_cfg = self.config.link
        if self.source_factory is not None:  # started first: it boots while the link comes up
            self._worker = process_worker(self.source_factory, self.clock, source_workers(self.scheduler_config.max_in_flight),
                                          self.scheduler_config.request_timeout_s, self.config.rates.source_nice)
        try:
            info = self.link.wait_heartbeat(link_cfg.heartbeat_timeout_s)
        except NoHeartbeatError as error:
            self._say(f"error: {error}")
            return EXIT_NO_HEARTBEAT
        self.recorder.write(LINK, self.clock.now_s(), {"event": "heartbeat", "autopilot": info.kind,
                                                       "system_id": info.system_id})
        self._say(f"autopilot: {info.kind} (system {info.system_id}, component {info.component_id}) on {self.link.url}")
        if link_cfg.takeoff_altitude_m > 0.0 and info.kind == PX4:
            self._say("error: takeoff_altitude_m is for ArduPilot (MAV_CMD_NAV_TAKEOFF in GUIDED); "
                      "with PX4, take off first and let the executor take over in the air")
            return EXIT_USAGE
        self._start_thread(self._receive_loop, "mavlink-receive")
        for message_id, rate_hz in ((LOCAL_POSITION_NED, self.config.rates.telemetry_hz),
                                    (ATTITUDE_QUATERNION, self.config.rates.telemetry_hz),
                                    (EXTENDED_SYS_STATE, 5.0)):
            try:
                self.link.set_message_interval(message_id, rate_hz)
            except CommandRejectedError as error:
                self._say(f"warning: telemetry rate request for message {message_id} unanswered ({error})")
        for _ in range(5):
            self.link.send_timesync()
            self._sleep(0.05)
        self._take_ground(self.commands.ground_down_m())
        fitted = self.commands.fitted_limits(self.config.limits)
        if fitted != self.config.limits:
            self.scheduler_config = replace(self.scheduler_config, handoff=replace(self.scheduler_config.handoff,
                                                                                   limits=fitted))
        if info.kind == ARDUPILOT and link_cfg.takeoff_altitude_m > 0.0:
            if not self.commands.ardupilot_takeoff(link_cfg.takeoff_altitude_m, self.estimator.estimate):
                return EXIT_MODE_REFUSED
        if self.config.camera.frames == DEVICE:
            try:
                self._device_frames = DeviceFrames(open_video_device(self.config.camera.device), self._from_monotonic_s)
            except CoreError as error:
                self._say(f"error: {error}")
                return EXIT_USAGE
            self._device_frames.start()
        start = self._wait_for_estimate(link_cfg.estimate_timeout_s)
        if start is None:
            self._say(f"error: no position estimate within {link_cfg.estimate_timeout_s:.0f} s (is the autopilot "
                      "sending LOCAL_POSITION_NED and ATTITUDE_QUATERNION?)")
            return EXIT_NO_ESTIMATE
        return self._fly(*start)

    def _fly(self, t0_s: float, T_w_b: np.ndarray, estimate) -> int:
        pose = Pose(T_w_b)
        stages = (self._stages if self._stages is not None
                  else mission_stages(self.config.mission, pose.p, pose.yaw_ned, self.ground_down_m))
        # The vehicle follows its setpoints the autopilot's delay late: sent that far ahead of
        # the reference, they make it fly the reference itself, and Phi models what is left.
        autopilot_model = tracking_model(self.config.tracking, self.link.autopilot.kind)
        lead_s = setpoint_lead_s(self.config.tracking, autopilot_model)
        model = autopilot_model.led_by(lead_s)
        self.link.setpoint_lead_s = lead_s
        described = describe_tracking(autopilot_model) + (
            f"; setpoints sent {lead_s:.3g} s ahead of the reference, which the vehicle then follows "
            f"{model.delay_s:.3g} s late" if lead_s else "")
        self.recorder.write(CONFIG, t0_s, {"config": self.config, "autopilot": self.link.autopilot.kind,
                                           "tracking_model": described, "setpoint_lead_s": lead_s,
                                           "stages": [{"maneuver": s.maneuver, "params": dict(s.params),
                                                       "repetitions": s.repetitions} for s in stages]})
        self._say("tracking model: " + described)
        with self._lock:
            self.core = MissionExecutor(MissionManager(stages, self.config.mission.name or "mission"), self.extrinsic,
                                        t0_s, T_w_b, estimate, model=model, config=self.scheduler_config,
                                        latency=LatencyModel(prior=latency_prior(self.config), miss_rate=self.config.scheduler.miss_rate),
                                        recorder=self.recorder,
                                        rewriter=RuleBasedRewriter(self.config.link.land_handover_height_m))
            self.core.engaged = False
            # Until its own are measured, results are expected to take this long to plan.
            self.core.scheduler.planning_prior_s = PLANNING_PRIOR_WALL_S * getattr(self.clock, "speedup", 1.0)
        self._say("mission:\n" + "\n".join(describe(stages)))
        worker = self._worker if self._worker is not None else SourceWorker(self.source, self.clock)
        self._start_thread(self._commander, "mavlink-commander")
        self._start_thread(lambda: self._plan_loop(worker), "mavlink-planner")
        rates = self.config.rates
        source_nice = rates.source_nice if self._worker is not None else 0  # only a source process is lowered
        try:
            # The control loop runs on this thread: raised for the flight, put back after it.
            with control_thread_priority(rates.control_priority, rates.fifo_priority, rates.control_nice) as priority:
                self._say(f"control thread: {priority}"
                          + (f"; proposal source process nice +{source_nice}" if source_nice else ""))
                self.recorder.write(LINK, t0_s, {"event": "control_priority", "priority": priority,
                                                 "source_nice": source_nice})
                writer = getattr(self.recorder, "writer_native_id", None)
                if writer is not None:  # the record's writer holds the GIL while it serialises a batch
                    got = raise_helper_thread("recorder", rates.control_priority, rates.fifo_priority,
                                              rates.control_nice, native_id=writer)
                    self.recorder.write(LINK, t0_s, {"event": "recorder_priority", "priority": got})
                return self._control_loop(t0_s, worker)
        finally:
            worker.stop()


    def _control_loop(self, t0_s: float, worker: ResultWorker) -> int:
        period = 1.0 / self.config.rates.setpoint_hz
        # The first tick at the start plan's start: t0_s is the first pose's time, the autopilot's
        # stamp mapped to this clock, and can lie a millisecond ahead of now (a tick before the
        # plan began crashed one ArduCopter SITL start: "no committed reference at 2.6796 s").
        t_next = max(self.clock.now_s(), t0_s)
        t_last_sent = None
        t_heartbeat = t_progress = -math.inf
        t_completed = None
        lost_since = None
        warm_up_s = self.config.rates.warm_up_ms * 1e-3 * getattr(self.clock, "speedup", 1.0)
        reference, t_sample = self._decide(t_next)
        while not self._stop.is_set():
            if warm_up_s > 0.0:
                # Make the tick's frame (warming its code, data and send path), then keep the
                # CPU until the tick, which only sends it: any sleep in between (even 0.4 ms)
                # lets the caches go cold again (docs/BENCHMARKS.md).
                self.clock.sleep_until(t_next - warm_up_s)
                cpu_start = time.thread_time()
                self.link.prepare_reference_setpoint(t_sample, reference)
                self.stats.warm_up_work_s.append(time.thread_time() - cpu_start)
                self.clock.spin_until(t_next)
            else:
                self.clock.sleep_until(t_next)
            now = self.clock.now_s()
            cpu_start = time.thread_time()
            sample = self.link.send_reference_setpoint(t_sample, reference)
            work_s, wall_s = time.thread_time() - cpu_start, self.clock.now_s() - now
            # Recorded after the send: a sketch's append (about a microsecond) is not the setpoint's.
            self.stats.tick_lateness_s.append(now - t_next)
            self.stats.tick_work_s.append(work_s)
            self.stats.tick_wall_s.append(wall_s)
            if t_last_sent is not None:
                gap_s = now - t_last_sent
                self.stats.max_setpoint_gap_s = max(self.stats.max_setpoint_gap_s, gap_s)
                if gap_s > 1.5 * period:
                    self.stats.long_setpoint_gaps.append((now, gap_s))
            t_last_sent = now
            self.stats.setpoints_sent += 1
            after_send_cpu_s = time.thread_time()
            # Logged at the time it is the reference for (the tick's), not the wake-up's.
            self.recorder.write(SETPOINT, t_sample, {"p_ned": sample[SAMPLE.p].copy(), "v_ned": sample[SAMPLE.v].copy(),
                                                "a_ned": sample[SAMPLE.a].copy(), "yaw_rad": float(sample[SAMPLE.yaw])})
            # After the send: heartbeats, results and frames (planning happens here), checks.
            if now - t_heartbeat >= 1.0:
                self.link.send_heartbeat()
                self.link.send_timesync()
                t_heartbeat = now
                self._watch_clock_skew(now)
            self._collect_frames()
            self._watch_peer()
            self._launch_frames(now, worker)
            self._watch_frames(now)
            lost_since = self._watch_telemetry(now, lost_since)
            if self._planner_error is not None:
                raise self._planner_error
            if self._fatal is not None:
                self._say(f"error: {self._fatal[1]}")
                return self._finish(now, complete=False, code=self._fatal[0])
            if lost_since is not None and now - lost_since > self.config.link.telemetry_abort_s:
                self._say(f"error: estimate lost for {now - lost_since:.1f} s: setpoint stream stopped, the "
                          "autopilot's own failsafe takes over")
                return self._finish(now, complete=False, code=EXIT_ESTIMATE_LOST)
            if self.config.rates.progress_s > 0 and now - t_progress >= self.config.rates.progress_s:
                self._say(self.progress_line(now))
                self._say_refusals()
                t_progress = now
            self._say_pass_crossings(t0_s)
            self._hand_over_landing(now)
            if t_completed is None and self._landing_handed_over and self.link.landed_state == LANDED_STATE_ON_GROUND:
                t_completed = now  # the autopilot touched down where the executor handed over
                with self._lock:
                    self.core.on_touchdown(now)
                self._say(f"[{now - t0_s:6.1f} s] landed: the autopilot reports the vehicle on the ground")
            if t_completed is None and self.core.mission.completed:
                t_completed = now
                self._say(f"[{now - t0_s:6.1f} s] mission complete")
            if t_completed is not None and now - t_completed >= self.settle_s:
                return self._finish(now, complete=self.core.mission.completed or self._landing_handed_over)
            if self.max_duration_s is not None and now - t0_s >= self.max_duration_s:
                self._say(f"[{now - t0_s:6.1f} s] time limit reached before the mission completed")
                return self._finish(now, complete=False)
            t_next += period
            if self.clock.now_s() - t_next > period:  # overran a whole period: skip, keep the phase
                skipped = math.floor((self.clock.now_s() - t_next) / period)
                self.stats.ticks_skipped += skipped
                t_next += skipped * period
            reference, t_sample = self._decide(t_next)
            self.stats.after_send_work_s.append(time.thread_time() - after_send_cpu_s)
        # The scheduler has already acted for t_next: finish no earlier.
        self._say("stopped: setpoint stream stopped, the autopilot's own failsafe takes over")
        return self._finish(max(self.clock.now_s(), t_next), complete=False, code=EXIT_INTERRUPTED)

    def _finish(self, now: float, complete: bool, code: int | None = None) -> int:
        """Summary (recorded and printed), landing where the mission ends in one; returns
        ``code``, by default EXIT_OK or EXIT_INCOMPLETE."""
        self._stop_planner()
        with self._lock:
            self.summary = self.core.finish(now, self._shell_stats())
        if self.config.rates.progress_s > 0:  # refusals since the last progress line, none lost
            self._say_refusals()
        if (complete and self.config.link.land_at_end and self.core.mission.stages[-1].maneuver == "land"
                and not self._landing_handed_over):
            try:
                self.link.land()
                self._say("landing: MAV_CMD_NAV_LAND accepted")
            except LinkError as error:
                self._say(f"warning: land command: {error}")
        self._say(self.summary_table())
        if code is not None:
            return code
        return EXIT_OK if complete else EXIT_INCOMPLETE

    # -- pieces of the control tick --------------------------------------------------------------------

    def _decide(self, t_next: float):
        """The scheduler's actions for the tick at ``t_next`` (activation at t_h, timeouts, the
        fallback), taken as soon as the previous tick's results, frames and checks are through:
        nothing but estimates reaches the core until ``t_next``, and the recheck at activation
        propagates the latest estimate to ``t_next`` (Phi). So an activation (about 1 ms of
        validation and commit) never delays a setpoint, and at ``t_next`` only the sample, frame
        and send remain. Returns the reference and time that tick sends."""
        cpu_start = time.thread_time()
        with self._lock:
            reference, t_sample, _ = self.core.on_tick_reference(t_next)
        self.stats.decide_work_s.append(time.thread_time() - cpu_start)
        return reference, t_sample


    def _launch_frames(self, now: float, worker: ResultWorker) -> None:
        """Frames whose capture time the pose history covers go to the core; the requests it
        launches go to the source."""
        while self._frames:
            frame = self._frames[0]
            t_capture = frame.t_capture_s
            with self._lock:
                if not self.core.covers_capture(t_capture):
                    if now - t_capture > 0.5:  # telemetry for it never came
                        self._frames.popleft()
                        self.frames_dropped += 1
                        continue
                    break  # wait for the telemetry that covers the capture time
                self._frames.popleft()
                try:
                    requests = self.core.on_frame(now, t_capture, frame.image, frame.source)
                except CoreError:
                    self.frames_dropped += 1  # capture older than the pose history
                    continue
            for request in requests:
                worker.submit(now, request)


    def _collect_frames(self) -> None:
        """The frames the clock or the camera device made since the last tick (MAVLink frames
        arrive through the receive thread)."""
        if self._clock_frames is not None:
            frames = self._clock_frames.poll(self.clock.now_s())
        elif self._device_frames is not None:
            frames = self._device_frames.frames()
        else:
            return
        self._frames.extend(frames)
        self.frames_received += len(frames)


    def _commander(self, fatal: bool = True) -> None:
        """Mode switch and arming while the stream runs (PX4 wants > 1 s of setpoints first). A
        refusal ends the flight (exit 6) at start; when re-engaging it is reported only."""
        self._sleep(1.2)
        self.commands.set_guid_timeout()
        try:
            self.commands.setpoint_mode_and_arm()
        except LinkError as error:
            if fatal:
                self._fatal = (EXIT_MODE_REFUSED, str(error))
            else:
                self._say(f"warning: {error}")

    # -- helpers -----------------------------------------------------------------------------------------

    def _wait_for_estimate(self, timeout_s: float):
        deadline = self.clock.now_s() + timeout_s
        while self.clock.now_s() < deadline and not self._stop.is_set():
            estimate = self.estimator.estimate()
            history = self.estimator.pose_history
            if estimate is not None and len(history):
                t_s = history.span()[1]
                return t_s, history.at(t_s), estimate
            self._sleep(0.05)
        return None

    def _from_monotonic_s(self, monotonic_s: float) -> float:
        """A CLOCK_MONOTONIC reading (a V4L2 timestamp) on the executor clock."""
        from_monotonic = getattr(self.clock, "from_monotonic_s", None)
        if from_monotonic is not None:
            return from_monotonic(monotonic_s)
        return self.clock.now_s() - (time.monotonic() - monotonic_s)

    def _unix_to_executor_s(self, t_unix_s: float) -> float:
        """A UNIX time (a camera's UTC stamp) on the executor clock, through this computer's
        wall clock (which must be synchronised with the camera's)."""
        return self.clock.now_s() - (time.time() - t_unix_s) * getattr(self.clock, "speedup", 1.0)

    def _commander_running(self) -> bool:
        return any(t.name == "mavlink-commander" and t.is_alive() for t in self._threads)

    def _start_thread(self, target, name: str) -> None:
        def run() -> None:
            unraised()  # started from the raised control thread (re-engaging, landing): not raised
            target()

        thread = threading.Thread(target=run, name=name, daemon=True)
        thread.start()
        self._threads.append(thread)

    def _sleep(self, duration_s: float) -> None:
        self.clock.sleep_until(self.clock.now_s() + duration_s)

    def _say(self, line: str) -> None:
        print(line, file=self.out, flush=True)

