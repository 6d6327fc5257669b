"""The simulated vehicle's configuration and the values its accessors return (``VehicleConfig``,
``VehicleState``, ``Setpoint``, ...), with the MAVLink constants they are written in."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from diffwam_exec.errors import InvalidArgumentError


GRAVITY_M_S2 = 9.80665
FORCE_ARM_DISARM_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces the transition (both autopilots)."""
IN_PROGRESS_COMMANDS = frozenset({mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
                                  mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF})
"""What ``VehicleConfig.ack_in_progress_s`` acknowledges IN_PROGRESS first."""

# SET_POSITION_TARGET_LOCAL_NED.type_mask: "ignore" bits.
MASK_X, MASK_Y, MASK_Z = 1, 2, 4
MASK_VX, MASK_VY, MASK_VZ = 8, 16, 32
MASK_AX, MASK_AY, MASK_AZ = 64, 128, 256
MASK_FORCE_SET = 512
MASK_YAW = 1024
MASK_YAW_RATE = 2048
MASK_POSITION = MASK_X | MASK_Y | MASK_Z
MASK_VELOCITY = MASK_VX | MASK_VY | MASK_VZ
MASK_ACCELERATION = MASK_AX | MASK_AY | MASK_AZ

AUTOPILOTS = ("px4", "ardupilot")
MAX_BACKLOG_S = 0.25
"""Clock seconds a late loop catches up on, sending what fell due in between; older sends are
skipped."""
# ----------------------------------------------------------------------------------------------
# Configuration and the values the accessors return


def _triple(name: str, value, positive: bool = True) -> tuple[float, float, float]:
    values = np.broadcast_to(np.asarray(value, dtype=float), (3,)) if np.ndim(value) == 0 else np.asarray(value, float)
    if values.shape != (3,) or not np.all(np.isfinite(values)) or (positive and np.any(values <= 0.0)):
        need = "3 finite values > 0 (or one)" if positive else "3 finite values"
        raise InvalidArgumentError(f"VehicleConfig.{name} must be {need}, got {value!r}")
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class VehicleConfig:
    """Everything about the simulated vehicle but its link and persona. Units: metres, seconds,
    radians, NED; rates in Hz on the vehicle's clock (0 turns a stream off). Per-axis limits
    and gains are (north, east, down) or one value for all three."""

    # Where and how it starts.
    start_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Start position (m, NED). z must be 0 (on the ground) unless ``start_airborne``."""
    start_yaw_rad: float = 0.0
    start_airborne: bool = False
    """Start hovering at ``start_ned`` (needs ``start_armed`` and z < 0)."""
    start_armed: bool = False
    start_mode: Optional[str] = None
    """A mode name of the persona (PX4: POSCTL, OFFBOARD, AUTO.LOITER, AUTO.LAND; ArduPilot:
    STABILIZE, GUIDED, LOITER, LAND), case-insensitive. "offboard" and "guided" both name the
    persona's setpoint mode, "loiter"/"hold" and "land" its hold and land modes. None: POSCTL
    (PX4) or STABILIZE (ArduPilot)."""
    boot_time_s: Optional[float] = None
    """Clock time (s) that "time since boot" counts from; None: the clock time at ``run()``."""

    # Telemetry.
    heartbeat_rate_hz: float = 1.0
    local_position_rate_hz: float = 50.0
    attitude_quaternion_rate_hz: float = 50.0
    attitude_rate_hz: float = 0.0
    """ATTITUDE (30), off by default."""
    odometry_rate_hz: float = 50.0
    """ODOMETRY (331); PX4 persona only (ArduPilot does not stream it)."""
    extended_sys_state_rate_hz: float = 1.0
    camera_rate_hz: float = 10.0
    """CAMERA_TRIGGER (112): one per captured frame, capture times on a grid from boot."""
    position_noise_m: float = 0.01
    """Standard deviation of the Gaussian noise on reported positions (m, each axis)."""
    velocity_noise_m_s: float = 0.01
    seed: int = 0
    """Seed of the telemetry noise."""
    position_reset_at_s: float = math.inf
    """When the vehicle's EKF resets its local frame (vehicle clock, s; inf: never): from then on
    it reports positions ``position_reset_ned`` away from before, and reads the position of
    setpoints in that moved frame, as PX4 and ArduPilot do after a reset."""
    position_reset_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home_down_m: Optional[float] = None
    """The NED down of the HOME_POSITION the vehicle answers (at the start's north and east), m;
    None: no HOME_POSITION (the executor then takes the ground at down 0). Away from 0 it is a
    home altitude off the true ground (z = 0), as an autopilot's barometer drifts from the
    altitude it armed at (PX4 SIH: 0.4 m over a flight)."""
    tilt: bool = False
    """Report roll and pitch from the direction of the thrust (acceleration minus gravity). Off by
    default: the attitude is reported level with the vehicle's yaw, because the executor's
    scripted proposals assume a level, gimballed camera view, and a tilting body would rotate
    every proposal with the vehicle's acceleration."""

    # Dynamics.
    physics_rate_hz: float = 200.0
    tracking_omega_rad_s: tuple[float, float, float] = (2.0, 2.0, 3.0)
    """Natural frequency of the position loop per axis: kp = omega^2 (1/s^2)."""
    tracking_zeta: tuple[float, float, float] = (0.8, 0.8, 0.9)
    """Damping of the position loop per axis: kd = 2 zeta omega (1/s). With omega, the defaults
    match ``TrackingModel.second_order``'s."""
    max_velocity_m_s: tuple[float, float, float] = (8.0, 8.0, 4.0)
    max_acceleration_m_s2: tuple[float, float, float] = (6.0, 6.0, 4.0)
    max_jerk_m_s3: tuple[float, float, float] = (30.0, 30.0, 30.0)
    max_yaw_rate_rad_s: float = 2.0
    latency_s: float = 0.02
    """A setpoint takes effect this long (clock s) after it arrives."""

    # The autopilot's parameters.
    offboard_loss_timeout_s: float = 1.0
    """PX4 COM_OF_LOSS_T: no setpoint for this long in OFFBOARD switches to POSCTL."""
    offboard_min_rate_hz: float = 2.0
    """PX4: setpoints must arrive at more than this rate ..."""
    offboard_min_stream_s: float = 1.0
    """... for more than this long before OFFBOARD is accepted."""
    guided_timeout_s: float = 3.0
    """ArduCopter GUID_TIMEOUT: no setpoint for this long zeroes the velocity and acceleration
    targets."""
    takeoff_speed_m_s: float = 1.0
    land_speed_m_s: float = 0.5
    auto_disarm_s: float = 2.0
    """Disarm this long after touching down (math.inf: never)."""
    preflight_disarm_s: float = math.inf
    """Disarm when armed on the ground this long without taking off (the autopilots use 10 s;
    off by default so that tests and demos can take their time)."""
    ekf_settling_s: float = 0.0
    """For this long after boot the estimator is settling: arming and the switch to
    OFFBOARD/GUIDED are refused "for now" (PX4 TEMPORARILY_REJECTED, ArduPilot FAILED), with a
    STATUSTEXT saying why, as the autopilots do until their EKF and GPS checks pass."""
    ack_in_progress_s: float = 0.0
    """> 0: arming, mode switches and take-off are first acknowledged MAV_RESULT_IN_PROGRESS and
    their final result follows this long after (a command that takes time to complete)."""
    signing_key: Optional[bytes] = None
    """MAVLink 2 signing key (32 bytes): sign everything sent; None: no signing."""
    require_signing: bool = False
    """With a key: accept only signed messages (an autopilot with signing required)."""
    setpoint_system: Optional[int] = None
    """The executor's MAVLink system id: setpoints from other systems are ignored. None: the
    first system whose setpoint is accepted."""
    system_id: int = 1
    component_id: int = 1
    setpoint_log_size: int = 100_000
    """How many accepted setpoints ``setpoint_log()`` keeps (the oldest are dropped)."""
    frame_log_size: int = 10_000

    def __post_init__(self) -> None:
        start = _triple("start_ned", self.start_ned, positive=False)
        object.__setattr__(self, "start_ned", start)
        for name in ("tracking_omega_rad_s", "tracking_zeta", "max_velocity_m_s", "max_acceleration_m_s2",
                     "max_jerk_m_s3"):
            object.__setattr__(self, name, _triple(name, getattr(self, name)))
        for name in ("heartbeat_rate_hz", "local_position_rate_hz", "attitude_quaternion_rate_hz",
                     "attitude_rate_hz", "odometry_rate_hz", "extended_sys_state_rate_hz", "camera_rate_hz",
                     "position_noise_m", "velocity_noise_m_s", "latency_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise InvalidArgumentError(f"VehicleConfig.{name} must be finite and >= 0, got {value!r}")
        for name in ("physics_rate_hz", "max_yaw_rate_rad_s", "offboard_loss_timeout_s", "offboard_min_rate_hz",
                     "offboard_min_stream_s", "guided_timeout_s", "takeoff_speed_m_s", "land_speed_m_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise InvalidArgumentError(f"VehicleConfig.{name} must be finite and > 0, got {value!r}")
        for name in ("ekf_settling_s", "ack_in_progress_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise InvalidArgumentError(f"VehicleConfig.{name} must be finite and >= 0, got {value!r}")
        for name in ("auto_disarm_s", "preflight_disarm_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not math.isnan(value) and value >= 0.0):
                raise InvalidArgumentError(f"VehicleConfig.{name} must be >= 0 (math.inf: never), got {value!r}")
        if self.physics_rate_hz > 5000.0:
            raise InvalidArgumentError(f"VehicleConfig.physics_rate_hz must be <= 5000, got {self.physics_rate_hz}")
        if not math.isfinite(self.start_yaw_rad):
            raise InvalidArgumentError(f"VehicleConfig.start_yaw_rad must be finite, got {self.start_yaw_rad!r}")
        if self.start_airborne:
            if not self.start_armed:
                raise InvalidArgumentError("VehicleConfig.start_airborne needs start_armed=True (a disarmed vehicle "
                                           "in the air falls)")
            if not start[2] < 0.0:
                raise InvalidArgumentError(f"VehicleConfig.start_airborne needs start_ned z < 0 (NED: up is "
                                           f"negative), got z = {start[2]}")
        elif start[2] != 0.0:
            raise InvalidArgumentError(f"VehicleConfig.start_ned z must be 0 (on the ground) unless start_airborne, "
                                       f"got z = {start[2]}")
        if self.home_down_m is not None and not math.isfinite(self.home_down_m):
            raise InvalidArgumentError(f"VehicleConfig.home_down_m must be finite or None, got {self.home_down_m!r}")
        if self.boot_time_s is not None and not math.isfinite(self.boot_time_s):
            raise InvalidArgumentError(f"VehicleConfig.boot_time_s must be finite or None, got {self.boot_time_s!r}")
        for name in ("system_id", "component_id"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 1 <= value <= 255):
                raise InvalidArgumentError(f"VehicleConfig.{name} must be an integer in 1..255, got {value!r}")
        if self.setpoint_system is not None and not (isinstance(self.setpoint_system, int)
                                                     and 1 <= self.setpoint_system <= 255):
            raise InvalidArgumentError(f"VehicleConfig.setpoint_system must be None or 1..255, "
                                       f"got {self.setpoint_system!r}")
        for name in ("setpoint_log_size", "frame_log_size", "seed"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 0):
                raise InvalidArgumentError(f"VehicleConfig.{name} must be an integer >= 0, got {value!r}")


Triple = tuple[Optional[float], Optional[float], Optional[float]]


@dataclass(frozen=True)
class Setpoint:
    """One accepted SET_POSITION_TARGET_LOCAL_NED as the persona reads it: NED position (m),
    velocity (m/s), acceleration (m/s^2), yaw (rad), yaw rate (rad/s); None where ignored."""

    position: Triple
    velocity: Triple
    acceleration: Triple
    yaw: Optional[float]
    yaw_rate: Optional[float]
    type_mask: int
    time_boot_ms: int
    """The sender's field, as received."""
    source: tuple[int, int]
    """(system, component) of the sender."""


@dataclass(frozen=True)
class VehicleState:
    """The true state at clock time ``t_s``: NED position (m), velocity (m/s), acceleration
    (m/s^2), yaw (rad), yaw rate (rad/s)."""

    t_s: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float
    yaw_rate: float
    on_ground: bool
    armed: bool
    mode: str
    custom_mode: int


@dataclass(frozen=True)
class SetpointCounts:
    """SET_POSITION_TARGET_LOCAL_NED messages received, accepted and rejected, the rejected ones
    by reason: "frame", "target" (addressed elsewhere), "system" (not the executor's), "mode"
    (ArduPilot: not in GUIDED), "mask" (FORCE_SET or, ArduPilot, an invalid combination),
    "nonfinite"."""

    received: int
    accepted: int
    rejected: int
    rejected_by_reason: dict[str, int]


@dataclass(frozen=True)
class CameraFrame:
    """A captured frame: ``seq``, capture time on the clock (s), since boot (µs), and the true
    position (m, NED) and yaw (rad) at capture."""

    seq: int
    t_s: float
    time_usec: int
    position: tuple[float, float, float]
    yaw: float


@dataclass(frozen=True)
class CommandRecord:
    """A command the vehicle answered: clock time (s), MAV_CMD (or 11 for SET_MODE), params,
    MAV_RESULT."""

    t_s: float
    command: int
    params: tuple[float, ...]
    result: int
