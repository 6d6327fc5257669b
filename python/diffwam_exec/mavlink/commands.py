"""What the MAVLink shell asks of the autopilot around the setpoint stream, by command and
parameter: the setpoint mode and arming (asked again while the autopilot answers "not now"),
ArduCopter's take-off, its GUIDED limits and GUID_TIMEOUT, the home position (the ground's
height) and the landed state. Every refusal is a ``LinkError`` with the autopilot's reason; the
shell decides whether it ends the flight."""

from __future__ import annotations

import threading
from typing import Callable

from diffwam_exec.config import LinkConfig
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.mavlink.clock import Clock
from diffwam_exec.mavlink.link import AutopilotLink
from diffwam_exec.mavlink.protocol import (
    ARDUPILOT,
    HOME_POSITION,
    LANDED_STATE_IN_AIR,
    LANDED_STATE_UNDEFINED,
    PX4,
    CommandRejectedError,
    LinkError,
)
from diffwam_exec.planning.limits import ARDUPILOT_SHAPING_PARAMETERS, MotionLimits, within_ardupilot_shaping

AUTOPILOT_LIMIT_MARGIN = 0.9
"""Plans stay within this share of ArduCopter's GUIDED shaping limits where they are tighter."""
RETRY_FIRST_S = 0.5         # a command refused "for now" is asked again after this, then twice as long
RETRY_MAX_S = 4.0           # ... up to this (s, clock time)
TAKEOFF_TIMEOUT_S = 30.0    # ArduCopter's take-off must reach 95 % of its altitude within this


class AutopilotCommands:
    """``link``'s commands and parameters with the ``[link]`` options of ``config``; what
    happens is said through ``say``; ``stop`` (set when the flight ends) ends every wait."""

    def __init__(self, link: AutopilotLink, config: LinkConfig, clock: Clock, say: Callable[[str], None],
                 stop: threading.Event) -> None:
        self.link = link
        self.config = config
        self.clock = clock
        self._say = say
        self._stop = stop
        self._guid_timeout_restore: float | None = None  # ArduPilot's GUID_TIMEOUT before it was changed

    def setpoint_mode_and_arm(self) -> None:
        """OFFBOARD (PX4) or GUIDED (ArduPilot) and armed, as ``[link]`` asks; raises the
        ``LinkError`` of a refusal."""
        mode, kind = self.link.mode, self.link.autopilot.kind
        if self.config.request_offboard and not (mode is not None and mode.is_offboard(kind)):
            self.until_accepted(self.link.request_offboard, self.config.mode_switch_timeout_s, "mode_switch_timeout_s")
            self._say("mode: " + ("OFFBOARD" if kind == PX4 else "GUIDED") + " accepted")
        if self.config.arm and not (self.link.mode is not None and self.link.mode.armed):
            self.until_accepted(self.link.arm, self.config.arm_timeout_s, "arm_timeout_s")
            self._say("armed")

    def ardupilot_takeoff(self, altitude_m: float, estimate: Callable[[], StateEstimate | None]) -> bool:
        """GUIDED, armed and MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above home, then waiting until
        ``estimate()`` is up there and settled; True when flying there (at once when the vehicle
        is already in the air: a restart takes over where it is), False (said) otherwise."""
        if self.landed_state(timeout_s=2.0) == LANDED_STATE_IN_AIR:
            self._say("already flying (EXTENDED_SYS_STATE in air): take-off skipped")
            return True
        self.set_guid_timeout()
        try:
            self.until_accepted(self.link.request_offboard, self.config.mode_switch_timeout_s, "mode_switch_timeout_s")
            if not (self.link.mode is not None and self.link.mode.armed):
                self.until_accepted(self.link.arm, self.config.arm_timeout_s, "arm_timeout_s")
            self.until_accepted(lambda: self.link.takeoff(altitude_m), self.config.arm_timeout_s, "arm_timeout_s")
        except LinkError as error:
            self._say(f"error: {error}")
            return False
        self._say(f"taking off to {altitude_m:.1f} m")
        deadline = self.clock.now_s() + TAKEOFF_TIMEOUT_S
        while self.clock.now_s() < deadline:
            now = estimate()
            if now is not None and -now.s[2] >= 0.95 * altitude_m and abs(now.s[5]) < 0.2:
                return True
            self._sleep(0.1)
        self._say(f"error: takeoff did not reach its altitude within {TAKEOFF_TIMEOUT_S:.0f} s")
        return False

    def fitted_limits(self, limits: MotionLimits) -> MotionLimits:
        """ArduCopter's GUIDED shapes every setpoint with its own limits (WPNAV_ACCEL,
        WPNAV_ACCEL_Z, PSC_JERK_XY / _Z, WPNAV_SPEED*): a reference beyond them is flown late and
        then overshot (issue 21: 2.8 m/s against 2.0 m/s setpoints). ``limits`` within
        ``AUTOPILOT_LIMIT_MARGIN`` of them where they are tighter, said; PX4's offboard position
        control takes the setpoints as they are (``limits`` unchanged)."""
        if self.link.autopilot.kind != ARDUPILOT:
            return limits
        read = {}
        for name in ARDUPILOT_SHAPING_PARAMETERS:
            try:
                read[name] = self.link.get_param(name, timeout_s=1.0)
            except LinkError:
                pass
        if not read:
            self._say("warning: ArduPilot's GUIDED limits (WPNAV_*, PSC_JERK_*) unread: planning with [limits] as set")
            return limits
        fitted = within_ardupilot_shaping(limits, read, AUTOPILOT_LIMIT_MARGIN)
        if fitted != limits:
            self._say("limits fitted to ArduCopter's GUIDED shaping: velocity "
                      + "/".join(f"{v:g}" for v in fitted.max_velocity_m_s) + " m/s, acceleration "
                      + "/".join(f"{a:g}" for a in fitted.max_acceleration_m_s2) + " m/s^2, jerk "
                      + "/".join(f"{j:g}" for j in fitted.max_jerk_m_s3) + " m/s^3 (north/east/down)")
        return fitted

    def ground_down_m(self) -> float:
        """The ground's NED down from HOME_POSITION (missions put their heights above it), said;
        0 where the autopilot does not answer within a second."""
        try:
            self.link.request_message(HOME_POSITION)
        except LinkError:
            pass
        deadline = self.clock.now_s() + 1.0
        while self.link.home_ned is None and self.clock.now_s() < deadline:
            self._sleep(0.05)
        if self.link.home_ned is None:
            self._say("home: no HOME_POSITION answer; the ground is taken at NED down 0")
            return 0.0
        ground_down_m = self.link.home_ned[2]
        self._say(f"home: NED ({', '.join(f'{v:.2f}' for v in self.link.home_ned)}): the ground is at "
                  f"down {ground_down_m:.2f} m")
        return ground_down_m

    def set_guid_timeout(self) -> None:
        """ArduPilot: GUID_TIMEOUT short before GUIDED, so that a dead executor's last setpoint
        (position, velocity and acceleration, which GUIDED integrates) is extrapolated for
        ``ardupilot_guid_timeout_s`` only, not 3 s (issue 21: 9.7 m/s and 49 m after a SIGKILL).
        ``restore_guid_timeout`` puts the old value back at a clean exit."""
        timeout_s = self.config.ardupilot_guid_timeout_s
        if timeout_s <= 0.0 or self.link.autopilot.kind != ARDUPILOT or self._guid_timeout_restore is not None:
            return
        try:
            previous = self.link.get_param("GUID_TIMEOUT")
            self.link.set_param("GUID_TIMEOUT", timeout_s)
        except LinkError as error:
            self._say(f"warning: GUID_TIMEOUT not set ({error}): a dead executor's last setpoint is extrapolated "
                      "for the autopilot's own timeout")
            return
        self._guid_timeout_restore = previous
        self._say(f"GUID_TIMEOUT {previous:g} s -> {timeout_s:g} s (restored at exit)")

    def restore_guid_timeout(self) -> None:
        if self._guid_timeout_restore is None:
            return
        try:
            self.link.set_param("GUID_TIMEOUT", self._guid_timeout_restore)
            self._say(f"GUID_TIMEOUT restored to {self._guid_timeout_restore:g} s")
            self._guid_timeout_restore = None
        except LinkError as error:
            self._say(f"warning: GUID_TIMEOUT not restored ({error})")

    def until_accepted(self, command, patience_s: float, option: str) -> None:
        """``command()`` again while the autopilot answers "not now" (``may_pass_later``:
        TEMPORARILY_REJECTED, IN_PROGRESS without a final result, ArduPilot's FAILED before its
        pre-arm checks pass), after 0.5 s, then twice as long each time up to ``RETRY_MAX_S``,
        for up to ``patience_s`` (the ``[link]`` ``option``); each new reason is said once. A
        final refusal raises its ``CommandRejectedError``; patience run out, one saying so."""
        deadline = self.clock.now_s() + patience_s
        said = set()
        wait_s = RETRY_FIRST_S
        while True:
            try:
                return command()
            except CommandRejectedError as error:
                if not error.may_pass_later or self._stop.is_set():
                    raise
                if self.clock.now_s() + wait_s > deadline:
                    raise CommandRejectedError(f"{error}, still after {patience_s:g} s ([link] {option})",
                                               error.result, error.autopilot) from error
                if str(error) not in said:
                    said.add(str(error))
                    self._say(f"waiting: {error}; asking again (for up to {patience_s:g} s, [link] {option})")
                self._sleep(wait_s)
                wait_s = min(2.0 * wait_s, RETRY_MAX_S)

    def landed_state(self, timeout_s: float) -> int:
        """The autopilot's landed state (EXTENDED_SYS_STATE), waiting up to ``timeout_s`` for the
        first report; LANDED_STATE_UNDEFINED if it sends none."""
        deadline = self.clock.now_s() + timeout_s
        while self.link.landed_state is None and self.clock.now_s() < deadline and not self._stop.is_set():
            self._sleep(0.05)
        return LANDED_STATE_UNDEFINED if self.link.landed_state is None else self.link.landed_state

    def _sleep(self, duration_s: float) -> None:
        self.clock.sleep_until(self.clock.now_s() + duration_s)
