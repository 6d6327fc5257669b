"""The shell's receive thread: every message the link accepts, into the state estimator, the
core's pose history and estimate, the gimbal's attitude and the frame queue, with the
autopilot's EKF resets turned into a setpoint offset."""

from __future__ import annotations

import time

import numpy as np

from diffwam_exec.errors import CoreError
from diffwam_exec.sources.frames import MAVLINK, CapturedFrame, mavlink_capture_time
from diffwam_exec.core.geometry import GimbalCamera
from diffwam_exec.mavlink.protocol import LinkError
from diffwam_exec.mavlink.realtime import raise_helper_thread
from diffwam_exec.record.recorder import ESTIMATE, LINK, TELEMETRY


class TelemetryIntake:
    """``MavlinkExecutor``'s receive thread; it works on the shell's state (``link``, ``estimator``,
    ``core``, ``_frames``) and is only used as that class's base."""

    def _receive_loop(self) -> None:
        # Below the planner, above the rest of the machine: it holds the lock and the GIL the
        # control thread waits for, and preempted meanwhile by a busy process it held the
        # control thread with it (a 59 ms setpoint gap under the soak's CPU load, 29 ms of it
        # the machine's own stall).
        rates = self.config.rates
        priority = raise_helper_thread("receive", rates.control_priority, rates.fifo_priority, rates.control_nice)
        self.recorder.write(LINK, self.clock.now_s(), {"event": "receive_priority", "priority": priority})
        while not self._stop.is_set():
            try:
                received = self.link.receive(0.05)
                if received is not None:
                    self._on_message(*received)
            except (OSError, LinkError):
                continue  # pymavlink reconnects; a loss shows as missing telemetry
            except Exception as error:  # noqa: BLE001 - one bad frame must not end the telemetry
                # Nothing found by the fuzzing gets here; should anything, the thread lives on
                # and the flight record says what it was.
                self.link.rejected["receive_error"] += 1
                self.recorder.write(LINK, self.clock.now_s(), {"event": "receive_error", "error": repr(error)})

    def _on_message(self, message, t_arrival: float) -> None:
        """One message the link accepted, arrived at ``t_arrival`` (executor clock)."""
        mavlink_time = self.link.time
        kind = message.get_type()
        if not mavlink_time.synchronised:
            return
        if kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":  # from the gimbal, a component of the vehicle
            if isinstance(self.extrinsic, GimbalCamera) and self.link.from_vehicle(message):
                try:
                    self.extrinsic.add(mavlink_time.to_executor_s(message.time_boot_ms * 1e-3), message.q,
                                       message.flags)
                except CoreError:
                    self.link.rejected["invalid_gimbal_attitude"] += 1
            return
        if not self.link.from_autopilot(message):
            return
        if kind == "LOCAL_POSITION_NED":
            cpu_start = time.thread_time()
            t_s = mavlink_time.to_executor_s(message.time_boot_ms * 1e-3)
            p_ned, v_ned = (message.x, message.y, message.z), (message.vx, message.vy, message.vz)
            self.recorder.write(TELEMETRY, t_s, {"t_autopilot_s": message.time_boot_ms * 1e-3,
                                                 "t_arrival_s": t_arrival, "p_ned": p_ned, "v_ned": v_ned})
            if self.estimator.update_position_velocity(t_s, p_ned, v_ned, t_arrival):
                self._t_last_position_s = t_arrival
                if self.estimator.position_resets != self._position_resets_seen:
                    self._on_position_reset(t_s)
                self._feed_core(t_s)
            self.stats.estimate_work_s.append(time.thread_time() - cpu_start)
        elif kind == "ATTITUDE_QUATERNION":
            t_s = mavlink_time.to_executor_s(message.time_boot_ms * 1e-3)
            self.estimator.update_attitude(t_s, (message.q1, message.q2, message.q3, message.q4), t_arrival)
        elif kind in ("CAMERA_TRIGGER", "CAMERA_IMAGE_CAPTURED") and self.config.camera.frames == MAVLINK:
            t_capture = mavlink_capture_time(message, mavlink_time.to_executor_s, self._unix_to_executor_s)
            if t_capture is not None:
                self._frames.append(CapturedFrame(t_capture, MAVLINK))
                self.frames_received += 1

    def _on_position_reset(self, t_s: float) -> None:
        """The autopilot's EKF moved its local frame (``StateEstimator``): from this message on
        the estimate is taken in the executor's unchanged frame, and the link adds the new
        offset to every setpoint, so that the plan, the pose history and the mission's targets
        stay where they are, and the autopilot sees no step in its tracking error."""
        self._position_resets_seen = self.estimator.position_resets
        offset = tuple(float(x) for x in self.estimator.frame_offset_ned)
        self.link.setpoint_offset_ned = offset  # one assignment: the next tick sends with it
        delta = self.estimator.reset_log[-1].delta_p_ned
        self.recorder.write(LINK, t_s, {"event": "position_reset", "delta_p_ned": delta, "frame_offset_ned": offset})
        self._say(f"the autopilot's position estimate reset by ({', '.join(f'{d:+.2f}' for d in delta)}) m: "
                  "the flight goes on in the executor's frame, setpoints offset to the autopilot's")

    def _feed_core(self, t_s: float) -> None:
        estimate = self.estimator.estimate()
        history = self.estimator.pose_history
        if self.core is None or not len(history) or history.span()[1] != t_s:
            return
        T_w_b = history.at(t_s)
        self.recorder.write(ESTIMATE, t_s, {"s": estimate.s, "p_std_m": np.sqrt(np.diag(estimate.P)[:3])})
        with self._lock:
            try:
                self.core.on_estimate(estimate)
                self.core.on_pose(t_s, T_w_b)
            except CoreError as error:
                self.recorder.write(LINK, t_s, {"event": "pose_rejected", "error": str(error)})
