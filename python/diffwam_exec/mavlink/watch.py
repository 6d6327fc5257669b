"""What the control thread watches between ticks, and says: the autopilot's address, its clock's
rate, the camera frames, the telemetry and the autopilot's mode (engaged, lost, restored,
reset), each turned into the core's events and the flight record's."""

from __future__ import annotations


from diffwam_exec.core.geometry import Pose
from diffwam_exec.record.recorder import LINK


MAX_CLOCK_SKEW = 0.02
"""An autopilot clock off the executor's by more than this fraction is flagged as an error."""


class FlightWatch:
    """``MavlinkExecutor``'s watchers; they work on the shell's state (``core``, ``link``,
    ``estimator``, the frame counters) and are only used as that class's base."""

    def _watch_peer(self) -> None:
        """Says and records each address the udpin link pinned as the autopilot's (the only one
        it answers)."""
        changes = self.link.peer_changes
        while changes:
            change = changes.popleft()
            address = f"{change.address[0]}:{change.address[1]}"
            self._say(f"link: answering only {address} ({change.why})" if change.previous is None else
                      f"link: the autopilot moved from {change.previous[0]}:{change.previous[1]} to {address} "
                      f"({change.why}); answering only it")
            self.recorder.write(LINK, change.t_s, {"event": "peer_pinned", "address": address, "why": change.why,
                                                   "previous": None if change.previous is None else
                                                   f"{change.previous[0]}:{change.previous[1]}"})

    def _watch_clock_skew(self, now: float) -> None:
        """An autopilot clock running more than 2 % off the executor's (a lockstep simulator
        behind real time, a drifting crystal) is an error in the record and said; the mapping
        follows it either way (``TimeMapping``)."""
        skew = self.link.time.skew
        if abs(skew) > MAX_CLOCK_SKEW and abs(skew - self._skew_reported) > 0.01:
            self._skew_reported = skew
            self._say(f"error: the autopilot's clock runs {100 * -skew / (1 + skew):+.1f} % against the executor's "
                      "(over 2 %): time mapped with that rate; a real autopilot should not drift so")
            self.recorder.write(LINK, now, {"event": "clock_skew", "level": "error", "skew": skew})

    def _watch_frames(self, now: float) -> None:
        """A frame source gone silent while the mission needs frames is said, never silence."""
        if self.frames_received != self._frames_seen:
            self._frames_seen = self.frames_received
            self.frame_watchdog.frame(now)
        active = self.core.engaged and not self.core.mission.completed
        silent = self.frame_watchdog.check(now, active)
        if silent is not None:
            self._say(f"warning: no camera frame for {silent:.1f} s ([camera] frames = "
                      f"\"{self.config.camera.frames}\"): no requests can be made")
            self.recorder.write(LINK, now, {"event": "no_frames", "silent_s": silent,
                                            "frames": self.config.camera.frames})

    def _watch_telemetry(self, now: float, lost_since: float | None) -> float | None:
        t_last = self._t_last_position_s
        lost = t_last is None or now - t_last > self.config.link.telemetry_loss_s
        mode = self.link.mode
        engaged = mode is not None and mode.is_offboard(self.link.autopilot.kind) and mode.armed
        if engaged:
            self._ever_engaged = True
        elif (self.config.link.reengage and self._ever_engaged and not lost and mode is not None and mode.armed
              and not self._commander_running() and now - self._t_reengage_s > 3.0):
            self._t_reengage_s = now  # the autopilot's failsafe (or a pilot) took over; ask again
            self._say("requesting the setpoint mode again (reengage = true)")
            self._start_thread(lambda: self._commander(fatal=False), "mavlink-commander")
        if self.estimator.resets > self._resets_seen:
            self._resets_seen = self.estimator.resets
            estimate = self.estimator.estimate()
            history = self.estimator.pose_history
            yaw = Pose(history.at(history.span()[1])).yaw_ned if len(history) else 0.0
            with self._lock:
                self.core.on_estimate_jump(now, estimate, yaw)
            self._say("the autopilot's velocity estimate reset: braking from the new estimate, then holding")
            self.recorder.write(LINK, now, {"event": "velocity_reset", "resets": self.estimator.resets})
        with self._lock:
            if engaged != self.core.engaged:
                self.core.engaged = engaged
                self._say(f"autopilot {'follows the executor' if engaged else 'is not following the executor'} "
                          f"(mode {mode.mode if mode else None}, {'armed' if mode and mode.armed else 'disarmed'})")
                self.recorder.write(LINK, now, {"event": "engaged" if engaged else "disengaged"})
            if lost and lost_since is None:
                self.core.on_estimate_lost(now, "telemetry lost")
                self._say(f"telemetry lost (no position for {self.config.link.telemetry_loss_s} s): fallback, holding")
                self.recorder.write(LINK, now, {"event": "telemetry_lost"})
                return now
            if not lost and lost_since is not None:
                self.core.on_estimate_restored(now)
                self._say(f"telemetry restored after {now - lost_since:.1f} s")
                self.recorder.write(LINK, now, {"event": "telemetry_restored", "lost_s": now - lost_since})
                return None
        return lost_since
