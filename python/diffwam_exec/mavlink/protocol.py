"""What the link reads in MAVLink and in the two autopilots: the message ids and modes it uses, the
autopilot's identity and decoded mode, the link's errors and the connection strings it accepts.

Facts it relies on (checked against PX4 and ArduPilot, see issue 6): type_mask bits ignore
fields; p + v + a + yaw is 2048 (yaw rate ignored) in MAV_FRAME_LOCAL_NED; PX4 OFFBOARD is
MAV_CMD_DO_SET_MODE with param1 = 1, param2 = 6; ArduCopter GUIDED is custom mode 4."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 from the start

from dataclasses import dataclass

from pymavlink import mavutil

from diffwam_exec.errors import InvalidArgumentError

mavlink = mavutil.mavlink


ONBOARD_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW = 2048  # only YAW_RATE ignored

PX4 = "px4"
ARDUPILOT = "ardupilot"

# PX4 main modes (custom_mode = main << 16 | sub << 24); ArduCopter mode numbers.
PX4_MAIN_MODE_POSCTL = 3
PX4_MAIN_MODE_OFFBOARD = 6
ARDUCOPTER_GUIDED = 4

# Messages the executor uses, by id.
LOCAL_POSITION_NED = 32
ATTITUDE_QUATERNION = 31
ODOMETRY = 331
CAMERA_TRIGGER = 112
EXTENDED_SYS_STATE = 245
VEHICLE_COMPONENT_MESSAGES = frozenset({"GIMBAL_DEVICE_ATTITUDE_STATUS"})
"""Messages heard from any component of the autopilot's vehicle, not only the autopilot."""
HOME_POSITION = 242

# EXTENDED_SYS_STATE.landed_state
LANDED_STATE_UNDEFINED = 0
LANDED_STATE_ON_GROUND = 1
LANDED_STATE_IN_AIR = 2
LANDED_STATE_TAKEOFF = 3
LANDED_STATE_LANDING = 4


class LinkError(RuntimeError):
    """The link or the autopilot did not do what was asked; the message says what and why."""


class NoHeartbeatError(LinkError):
    """No heartbeat from an autopilot within the timeout."""


class CommandRejectedError(LinkError):
    """A COMMAND_LONG was answered with a result other than ACCEPTED (``result``), or not
    answered (``result`` None)."""

    def __init__(self, message: str, result: int | None = None, autopilot: str | None = None) -> None:
        super().__init__(message)
        self.result = result
        self.autopilot = autopilot

    @property
    def may_pass_later(self) -> bool:
        """TEMPORARILY_REJECTED ("try again later": PX4 before the stream is established, or
        while its estimator settles), IN_PROGRESS still without its final result, or, from
        ArduPilot only, FAILED, which it answers while its pre-arm checks (EKF, GPS) have not
        passed. DENIED, UNSUPPORTED and PX4's FAILED are final."""
        return (self.result in (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_IN_PROGRESS)
                or (self.result == mavlink.MAV_RESULT_FAILED and self.autopilot == ARDUPILOT))


@dataclass(frozen=True)
class AutopilotInfo:
    """Who answered: ``kind`` is ``PX4`` or ``ARDUPILOT``; ``system_id``/``component_id`` its
    MAVLink address; ``vehicle_type`` its MAV_TYPE."""

    kind: str
    system_id: int
    component_id: int
    vehicle_type: int


@dataclass(frozen=True)
class AutopilotMode:
    """A decoded heartbeat: ``armed``, the raw ``custom_mode`` and, per autopilot, the mode: PX4
    ``(main, sub)`` from the packed word, ArduPilot its mode number as ``(number, 0)``."""

    armed: bool
    custom_mode: int
    mode: tuple[int, int]

    def is_offboard(self, kind: str) -> bool:
        """In the mode where the autopilot follows our setpoints (PX4 OFFBOARD, ArduPilot GUIDED)."""
        return self.mode == ((PX4_MAIN_MODE_OFFBOARD, 0) if kind == PX4 else (ARDUCOPTER_GUIDED, 0))


def decode_mode(kind: str, base_mode: int, custom_mode: int) -> AutopilotMode:
    armed = bool(base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    if kind == PX4:
        return AutopilotMode(armed, custom_mode, ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF))
    return AutopilotMode(armed, custom_mode, (custom_mode, 0))


def autopilot_kind(autopilot_field: int) -> str | None:
    """PX4 or ARDUPILOT from HEARTBEAT.autopilot, None for anything else (a GCS, a camera)."""
    if autopilot_field == mavlink.MAV_AUTOPILOT_PX4:
        return PX4
    if autopilot_field == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    return None


def check_connection_string(url: str) -> str:
    """A clear error for strings pymavlink would misread; returns ``url`` unchanged. A listening
    UDP/TCP endpoint must name its address (no silent 0.0.0.0)."""
    if not isinstance(url, str) or not url:
        raise InvalidArgumentError(f"connection must be a non-empty string, got {url!r}")
    scheme, _, rest = url.partition(":")
    if scheme in ("udp", "udpin", "udpout", "tcp", "tcpin", "udpbcast"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise InvalidArgumentError(f"connection {url!r}: expected {scheme}:HOST:PORT with a port in 1..65535")
        return url
    if url.startswith("/dev/") or url.upper().startswith("COM"):
        return url
    raise InvalidArgumentError(
        f"connection {url!r}: use udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, "
        "tcpin:HOST:PORT or a serial device (/dev/ttyACM0, with --baud)")
