"""The built-in simulated vehicle: a multirotor that speaks MAVLink 2 like a PX4 or an ArduCopter
autopilot, over UDP or TCP on loopback, so that the executor's two autopilot code paths can be
exercised without a simulator.

It is an importable class (``SimulatedVehicle``, with a ``run()`` loop and ``start()``/``stop()``
for a daemon thread) and a process::

    python -m diffwam_exec.sim.vehicle --connect udpout:127.0.0.1:14540 --autopilot px4 \\
        --speedup 1 --epoch <time.monotonic() seconds>

Frames and units: the local frame is NED (x north, y east, z down, metres), home (0, 0, 0) on the
ground, ground at z = 0; velocities m/s, accelerations m/s^2, yaw radians (0 = north, positive
towards east), times seconds. Body frame FRD.

Time: everything (boot time, message rates, physics, timeouts) runs on the injected
``MonotonicClock``; with ``speedup`` 4 the vehicle lives 4x faster than real time (messages 4x more
often in wall time), and a second process given the same ``epoch_s`` and ``speedup`` reads the same
clock. Message fields that carry "time since boot" count from ``boot_s``: the clock time at
``run()``, or ``VehicleConfig.boot_time_s``.

Link: the connection string is pymavlink's. Normally ``udpout:127.0.0.1:PORT`` (the vehicle sends
to the executor, which listens with ``udpin:``) or ``tcpin:127.0.0.1:PORT`` (the vehicle is the TCP
server, the executor connects with ``tcp:``). The vehicle is system 1, component 1 (autopilot).

Behaviour per persona (``autopilot="px4"`` or ``"ardupilot"``):

==========================  ===============================  =================================
                            PX4                              ArduPilot (ArduCopter)
==========================  ===============================  =================================
HEARTBEAT.autopilot         MAV_AUTOPILOT_PX4 (12)           MAV_AUTOPILOT_ARDUPILOTMEGA (3)
custom_mode                 main << 16 | sub << 24:          mode number: STABILIZE 0,
                            POSCTL 3, OFFBOARD 6,            GUIDED 4, LOITER 5, LAND 9
                            AUTO.LOITER 4/3, AUTO.LAND 4/6
start mode                  POSCTL                           STABILIZE
telemetry                   LOCAL_POSITION_NED, ATTITUDE_    LOCAL_POSITION_NED,
                            QUATERNION, ODOMETRY             ATTITUDE_QUATERNION (ODOMETRY:
                                                             SET_MESSAGE_INTERVAL is DENIED)
setpoints accepted          in every mode (flown only in     only in GUIDED (else ignored,
                            OFFBOARD); per axis: an          counted as "mode"); position,
                            ignored axis is left free        velocity, acceleration each all
                                                             or nothing: one ignored axis drops
                                                             the group; position +
                                                             acceleration without velocity (or
                                                             nothing at all) is invalid: the
                                                             vehicle stops and holds
entering the setpoint mode  OFFBOARD only once valid         GUIDED always
                            setpoints have streamed at
                            > 2 Hz for > 1 s (else
                            TEMPORARILY_REJECTED)
between setpoints           the last setpoint is held        the target is propagated with its
                                                             velocity and acceleration
setpoints stop              after COM_OF_LOSS_T (1 s):       after GUID_TIMEOUT (3 s) the
                            switch to POSCTL, brake, hold    velocity and acceleration targets
                                                             are zeroed: brake and hold, stay
                                                             in GUIDED (position-only targets
                                                             are simply held)
take-off                    none needed: armed in OFFBOARD   MAV_CMD_NAV_TAKEOFF (param7 = m
                            the vehicle follows setpoints    above home) while armed in GUIDED
                            from the ground; NAV_TAKEOFF is  on the ground; setpoints on the
                            UNSUPPORTED (PX4 takes an AMSL   ground are not flown until then
                            altitude there)
refusal result              TEMPORARILY_REJECTED             FAILED
unknown mode                DENIED                           FAILED
SET_MODE (11) ack           COMMAND_ACK for 176              COMMAND_ACK for 11
==========================  ===============================  =================================

Both: MAV_CMD_COMPONENT_ARM_DISARM (400) arms on the ground in a mode that allows arming (not
LAND; PX4 OFFBOARD only with a live setpoint stream) and disarms on the ground (in the air only
with param2 = 21196, after which the vehicle falls); MAV_CMD_NAV_LAND (21) or the LAND mode
descends at ``land_speed_m_s`` and disarms ``auto_disarm_s`` after touchdown (as after any
touchdown from the air); MAV_CMD_SET_MESSAGE_INTERVAL (511: param2 interval µs, 0 default, -1
off) and MAV_CMD_REQUEST_MESSAGE (512) for the streamed messages (and HOME_POSITION (242), only
when ``home_down_m`` is set), DENIED for others;
TIMESYNC requests (tc1 = 0) answered with tc1 = vehicle time since boot in ns and ts1 echoed;
CAMERA_TRIGGER (112) at ``camera_rate_hz`` with time_usec = capture time since boot (the image is
not sent); EXTENDED_SYS_STATE landed_state; STATUSTEXT on failsafes and landing. Every
COMMAND_LONG / COMMAND_INT addressed to system 1 (or 0) gets a COMMAND_ACK; unknown commands
get MAV_RESULT_UNSUPPORTED. Setpoints in a frame other than MAV_FRAME_LOCAL_NED, addressed to
another system, from a system other than the executor's (``VehicleConfig.setpoint_system``; by
default the first system that sends one), with FORCE_SET, or with non-finite fields are ignored
and counted.

Dynamics (``_Dynamics``): per axis, a cascade that equals a_cmd = a_ff + kp (p_sp - p) +
kd (v_sp - v) until the velocity limit is reached, clipped to the acceleration limit; the true
acceleration follows a_cmd at most ``max_jerk`` per second; yaw follows its setpoint at most
``max_yaw_rate_rad_s``. Setpoints take effect ``latency_s`` after they arrive. Telemetry
carries Gaussian noise (seeded).
"""

from __future__ import annotations

import argparse
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported: speak MAVLink 2 from the start

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.mavlink.signing import read_signing_key, setup_signing  # noqa: E402
from diffwam_exec.errors import InvalidArgumentError  # noqa: E402
from diffwam_exec.so3_numpy import matrix_to_quaternion  # noqa: E402

__all__ = ["AUTOPILOTS", "CameraFrame", "CommandRecord", "Setpoint", "SetpointCounts", "SimulatedVehicle",
           "VehicleConfig", "VehicleState", "attitude_of", "build_parser", "main", "px4_custom_mode"]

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

# Internal mode names. The kind says what the vehicle does in it.
_EXTERNAL, _HOLD, _LAND = "external", "hold", "land"

_PX4_MODES = {  # name: ((main, sub), kind)
    "POSCTL": ((3, 0), _HOLD),
    "OFFBOARD": ((6, 0), _EXTERNAL),
    "AUTO.LOITER": ((4, 3), _HOLD),
    "AUTO.LAND": ((4, 6), _LAND),
}
_ARDUPILOT_MODES = {  # name: (number, kind)
    "STABILIZE": (0, _HOLD),
    "GUIDED": (4, _EXTERNAL),
    "LOITER": (5, _HOLD),
    "LAND": (9, _LAND),
}
_MODE_ALIASES = {
    "px4": {"POSCTL": "POSCTL", "POSITION": "POSCTL", "OFFBOARD": "OFFBOARD", "GUIDED": "OFFBOARD",
            "AUTO.LOITER": "AUTO.LOITER", "LOITER": "AUTO.LOITER", "HOLD": "AUTO.LOITER",
            "AUTO.LAND": "AUTO.LAND", "LAND": "AUTO.LAND"},
    "ardupilot": {"STABILIZE": "STABILIZE", "GUIDED": "GUIDED", "OFFBOARD": "GUIDED", "LOITER": "LOITER",
                  "HOLD": "LOITER", "POSCTL": "LOITER", "LAND": "LAND"},
}


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT.custom_mode as PX4 packs it: main mode in bits 16-23, sub mode in bits 24-31."""
    return (int(main_mode) << 16) | (int(sub_mode) << 24)


def _wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _clip(value: float, limit: float) -> float:
    return limit if value > limit else (-limit if value < -limit else value)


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


# ----------------------------------------------------------------------------------------------
# Persona: mode numbering and the rules that differ between the autopilots


class _Persona:
    name: str
    autopilot: int
    refused: int  # MAV_RESULT for "not now"
    unknown_mode: int  # MAV_RESULT for a mode it does not have
    no_custom_mode: int  # MAV_RESULT for a mode change without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    default_mode: str
    modes: dict

    def kind(self, mode: str) -> str:
        return self.modes[mode][1]

    def canonical_mode(self, requested: str) -> str:
        try:
            return _MODE_ALIASES[self.name][requested.strip().upper()]
        except KeyError:
            raise InvalidArgumentError(f"unknown {self.name} mode {requested!r}; known: "
                                       f"{', '.join(sorted(self.modes))}") from None

    def custom_mode(self, mode: str) -> int:
        raise NotImplementedError

    def mode_from_command(self, param2: float, param3: float) -> Optional[str]:
        raise NotImplementedError

    def mode_from_custom(self, custom_mode: int) -> Optional[str]:
        raise NotImplementedError


class _Px4(_Persona):
    name, autopilot = "px4", mavlink.MAV_AUTOPILOT_PX4
    refused, unknown_mode = mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED
    no_custom_mode = mavlink.MAV_RESULT_DENIED
    default_mode, modes = "POSCTL", _PX4_MODES

    def custom_mode(self, mode: str) -> int:
        return px4_custom_mode(*self.modes[mode][0])

    def _by_numbers(self, main: int, sub: int) -> Optional[str]:
        for name, ((m, s), _) in self.modes.items():
            if m == main and (s == sub or m != 4):
                return name
        return None

    def mode_from_command(self, param2: float, param3: float) -> Optional[str]:
        if not (math.isfinite(param2) and math.isfinite(param3)):
            return None
        return self._by_numbers(int(param2), int(param3))

    def mode_from_custom(self, custom_mode: int) -> Optional[str]:
        return self._by_numbers((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


class _ArduPilot(_Persona):
    name, autopilot = "ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    refused, unknown_mode = mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_FAILED
    no_custom_mode = mavlink.MAV_RESULT_UNSUPPORTED
    default_mode, modes = "STABILIZE", _ARDUPILOT_MODES

    def custom_mode(self, mode: str) -> int:
        return self.modes[mode][0]

    def mode_from_custom(self, custom_mode: int) -> Optional[str]:
        for name, (number, _) in self.modes.items():
            if number == custom_mode:
                return name
        return None

    def mode_from_command(self, param2: float, param3: float) -> Optional[str]:
        return self.mode_from_custom(int(param2)) if math.isfinite(param2) else None


_PERSONAS = {"px4": _Px4, "ardupilot": _ArduPilot}


# ----------------------------------------------------------------------------------------------
# Dynamics


@dataclass
class _Target:
    """What the position controller tracks: per axis position, velocity, acceleration (None:
    not controlled), yaw or yaw rate."""

    position: list = field(default_factory=lambda: [None, None, None])
    velocity: list = field(default_factory=lambda: [None, None, None])
    acceleration: list = field(default_factory=lambda: [None, None, None])
    yaw: Optional[float] = None
    yaw_rate: Optional[float] = None


class _Dynamics:
    """The true state of a multirotor-like point mass with yaw, advanced in fixed steps.

    Per axis: v_cmd = v_sp + (kp / kd) (p_sp - p), clipped to the velocity limit; a_cmd = a_ff +
    kd (v_cmd - v), clipped to the acceleration limit; that is a_cmd = a_ff + kp (p_sp - p) +
    kd (v_sp - v) until the velocity limit is reached. A missing p_sp drops its term, a missing
    v_sp counts as 0; an axis with only an acceleration setpoint has no feedback. The true
    acceleration moves towards a_cmd by at most max_jerk dt per step. The ground (z = 0) stops
    the vehicle; it leaves it only when ``step`` is told it may and a_cmd points up. Disarmed in
    the air it falls freely.
    """

    def __init__(self, config: VehicleConfig) -> None:
        self.kp = [w * w for w in config.tracking_omega_rad_s]
        self.kd = [2.0 * z * w for z, w in zip(config.tracking_zeta, config.tracking_omega_rad_s)]
        self.v_max = list(config.max_velocity_m_s)
        self.a_max = list(config.max_acceleration_m_s2)
        self.j_max = list(config.max_jerk_m_s3)
        self.yaw_rate_max = config.max_yaw_rate_rad_s
        self.p = list(config.start_ned)
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]
        self.jerk = [0.0, 0.0, 0.0]
        self.yaw = _wrap_pi(config.start_yaw_rad)
        self.yaw_rate = 0.0
        self.on_ground = not config.start_airborne

    def _rest_on_ground(self) -> None:
        self.p[2] = 0.0
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]
        self.jerk = [0.0, 0.0, 0.0]
        self.yaw_rate = 0.0

    def step(self, target: Optional[_Target], dt: float, may_lift_off: bool) -> Optional[str]:
        """Advance by ``dt`` s towards ``target`` (None: motors off). Returns "touchdown",
        "liftoff" or None."""
        event = None
        if target is None:
            if self.on_ground:
                self._rest_on_ground()
                return None
            a_new = [0.0, 0.0, GRAVITY_M_S2]
        else:
            a_cmd = [0.0, 0.0, 0.0]
            for i in range(3):
                p_sp, v_sp, a_ff = target.position[i], target.velocity[i], target.acceleration[i]
                if p_sp is None and v_sp is None and a_ff is not None:
                    command = a_ff
                else:
                    v_cmd = (v_sp or 0.0) + (self.kp[i] / self.kd[i] * (p_sp - self.p[i]) if p_sp is not None else 0.0)
                    v_cmd = _clip(v_cmd, self.v_max[i])
                    command = (a_ff or 0.0) + self.kd[i] * (v_cmd - self.v[i])
                a_cmd[i] = _clip(command, self.a_max[i])
            if self.on_ground:
                if not (may_lift_off and a_cmd[2] < 0.0):
                    self._rest_on_ground()
                    return None
                self.on_ground = False
                event = "liftoff"
            a_new = [self.a[i] + _clip(a_cmd[i] - self.a[i], self.j_max[i] * dt) for i in range(3)]
            self._step_yaw(target, dt)
        for i in range(3):
            self.jerk[i] = (a_new[i] - self.a[i]) / dt
            self.p[i] += self.v[i] * dt + 0.5 * a_new[i] * dt * dt
            self.v[i] += a_new[i] * dt
            if target is not None:
                self.v[i] = _clip(self.v[i], self.v_max[i])
            self.a[i] = a_new[i]
        if self.p[2] >= 0.0 and not (event == "liftoff"):
            self.on_ground = True
            self._rest_on_ground()
            event = "touchdown"
        return event

    def _step_yaw(self, target: _Target, dt: float) -> None:
        if target.yaw is not None:
            rate = _clip(_wrap_pi(target.yaw - self.yaw) / dt, self.yaw_rate_max)
        elif target.yaw_rate is not None:
            rate = _clip(target.yaw_rate, self.yaw_rate_max)
        else:
            rate = 0.0
        self.yaw_rate = rate
        self.yaw = _wrap_pi(self.yaw + rate * dt)


def attitude_of(acceleration_ned, yaw_rad: float, jerk_ned=(0.0, 0.0, 0.0), yaw_rate_rad_s: float = 0.0,
                tilt: bool = False) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """The attitude the vehicle reports: quaternion (w, x, y, z) rotating body FRD into NED, and
    body rates (rad/s, FRD). Level with yaw ``yaw_rad`` unless ``tilt``; with ``tilt`` the body z
    axis points along gravity minus the acceleration (the thrust points against it) and roll and
    pitch rates follow from the jerk (an approximation good for small yaw rates)."""
    if not tilt:
        half = 0.5 * yaw_rad
        return (math.cos(half), 0.0, 0.0, math.sin(half)), (0.0, 0.0, yaw_rate_rad_s)
    thrust = np.array([0.0, 0.0, GRAVITY_M_S2]) - np.asarray(acceleration_ned, dtype=float)
    norm = float(np.linalg.norm(thrust))
    if norm < 1e-6:  # free fall: no thrust direction, report level
        return attitude_of(acceleration_ned, yaw_rad, yaw_rate_rad_s=yaw_rate_rad_s)
    z_b = thrust / norm
    heading = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    y_b = np.cross(z_b, heading)
    y_norm = float(np.linalg.norm(y_b))
    if y_norm < 1e-6:
        return attitude_of(acceleration_ned, yaw_rad, yaw_rate_rad_s=yaw_rate_rad_s)
    y_b /= y_norm
    x_b = np.cross(y_b, z_b)
    rotation = np.column_stack([x_b, y_b, z_b])
    z_dot = -(np.asarray(jerk_ned, dtype=float) - z_b * float(z_b @ np.asarray(jerk_ned, dtype=float))) / norm
    omega_world = np.cross(z_b, z_dot) + yaw_rate_rad_s * np.array([0.0, 0.0, 1.0])
    rates = rotation.T @ omega_world
    w, x, y, z = (float(c) for c in matrix_to_quaternion(rotation))
    return (w, x, y, z), (float(rates[0]), float(rates[1]), float(rates[2]))


# ----------------------------------------------------------------------------------------------
# The vehicle


@dataclass
class _Stream:
    msg_id: int
    default_interval_s: Optional[float]
    send: Callable[[float], None]
    interval_s: Optional[float] = None
    next_due_s: float = math.inf



class SimulatedVehicle:
    """A simulated multirotor behind a MAVLink 2 link, presenting itself as ``autopilot`` ("px4"
    or "ardupilot"). ``connection`` is a pymavlink connection string (``udpout:127.0.0.1:PORT``,
    ``tcpin:127.0.0.1:PORT``, ...); it is opened here, so a TCP server listens from construction.
    All times are on ``clock``. ``run()`` blocks until ``stop()``; ``start()`` runs it in a daemon
    thread. The accessors are thread-safe and report the true (noise-free) state."""

    def __init__(self, connection: str, autopilot: str, clock: MonotonicClock,
                 config: Optional[VehicleConfig] = None) -> None:
        if autopilot not in _PERSONAS:
            raise InvalidArgumentError(f"autopilot must be one of {AUTOPILOTS}, got {autopilot!r}")
        if not isinstance(clock, MonotonicClock):
            raise InvalidArgumentError(f"clock must be a MonotonicClock, got {type(clock).__name__}")
        if not isinstance(connection, str) or not connection:
            raise InvalidArgumentError(f"connection must be a pymavlink connection string, got {connection!r}")
        self.config = config if config is not None else VehicleConfig()
        if not isinstance(self.config, VehicleConfig):
            raise InvalidArgumentError(f"config must be a VehicleConfig, got {type(self.config).__name__}")
        self.autopilot = autopilot
        self.connection = connection
        self._persona: _Persona = _PERSONAS[autopilot]()
        start_mode = self._persona.default_mode if self.config.start_mode is None else \
            self._persona.canonical_mode(self.config.start_mode)
        self._clock = clock
        self._dt = 1.0 / self.config.physics_rate_hz
        self._rng = np.random.default_rng(self.config.seed)
        self._lock = threading.RLock()
        self._stop_event = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._running = False
        self.failure: Optional[BaseException] = None
        """The exception that ended ``run()`` in the thread of ``start()``, if any."""

        self._dyn = _Dynamics(self.config)
        self._mode = start_mode
        self._armed = bool(self.config.start_armed)
        self._boot_s: Optional[float] = None
        self._t = 0.0  # clock time of the physics state
        self._step_n = 0  # physics steps since boot: self._t = boot + n dt
        self._pending: deque = deque()  # (t_effective_s, Setpoint)
        self._active: Optional[Setpoint] = None  # the setpoint the setpoint mode flies
        self._active_t = 0.0  # clock time it took effect
        self._hold: Optional[_Target] = None  # hold / land target
        self._hold_braking = False  # a hold brakes to a stop before it fixes its position
        self._takeoff: Optional[tuple[float, float, float, float]] = None  # (t0 s, z0 m, z_goal m, yaw rad)
        self._takeoff_xy = (0.0, 0.0)
        self._guided_flying = self.config.start_airborne  # ArduCopter: not land_complete
        self._last_setpoint_rx = -math.inf
        self._stream_start = -math.inf
        self._disarm_timer_s: Optional[float] = None
        self._preflight_timer_s: Optional[float] = None
        self._setpoint_system = self.config.setpoint_system
        self._counts = {"received": 0, "accepted": 0}
        self._parameters = self._persona_parameters()
        self._rejected: dict[str, int] = {}
        self._setpoint_log: deque = deque(maxlen=self.config.setpoint_log_size)
        self._frames: deque = deque(maxlen=self.config.frame_log_size)
        self._commands: list[CommandRecord] = []
        self._due_acks: list[tuple[float, int, int, int, int]] = []  # (t due, command, result, to system, component)
        self._camera_seq = 0
        self._link_eof = False
        self._streams = self._make_streams()
        if self.config.boot_time_s is not None and self.config.boot_time_s > clock.now_s():
            raise InvalidArgumentError(f"VehicleConfig.boot_time_s ({self.config.boot_time_s}) is after the clock's "
                                       f"time now ({clock.now_s()})")
        self.conn = mavutil.mavlink_connection(connection, source_system=self.config.system_id,
                                               source_component=self.config.component_id, dialect="ardupilotmega")
        if self.config.signing_key is not None:
            setup_signing(self.conn, self.config.signing_key, self.config.require_signing)

    # -- accessors --------------------------------------------------------------------------

    @property
    def boot_s(self) -> Optional[float]:
        """Clock time (s) the vehicle counts "time since boot" from; None before ``run()``."""
        return self._boot_s

    @property
    def mode(self) -> str:
        """The current mode's name (PX4: POSCTL, OFFBOARD, AUTO.LOITER, AUTO.LAND; ArduPilot:
        STABILIZE, GUIDED, LOITER, LAND)."""
        with self._lock:
            return self._mode

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of the current mode."""
        with self._lock:
            return self._persona.custom_mode(self._mode)

    @property
    def armed(self) -> bool:
        with self._lock:
            return self._armed

    def state(self) -> VehicleState:
        """The true state (no noise), at the last physics step."""
        with self._lock:
            d = self._dyn
            return VehicleState(self._t, np.array(d.p), np.array(d.v), np.array(d.a), d.yaw, d.yaw_rate, d.on_ground,
                                self._armed, self._mode, self._persona.custom_mode(self._mode))

    def setpoint_counts(self) -> SetpointCounts:
        with self._lock:
            rejected = dict(self._rejected)
            return SetpointCounts(self._counts["received"], self._counts["accepted"], sum(rejected.values()), rejected)

    def setpoint_log(self) -> list[tuple[float, Setpoint]]:
        """(clock time of arrival (s), setpoint) of the accepted setpoints, oldest first."""
        with self._lock:
            return list(self._setpoint_log)

    def camera_frames(self) -> list[CameraFrame]:
        """The frames captured (CAMERA_TRIGGER sent), oldest first."""
        with self._lock:
            return list(self._frames)

    def commands(self) -> list[CommandRecord]:
        """The commands answered, oldest first."""
        with self._lock:
            return list(self._commands)

    def message_interval_s(self, msg_id: int) -> Optional[float]:
        """The current interval (clock s) of a streamed message; None when off or not streamed."""
        with self._lock:
            stream = self._streams.get(msg_id)
            return None if stream is None else stream.interval_s

    # -- running ----------------------------------------------------------------------------

    def start(self) -> "SimulatedVehicle":
        """Run in a daemon thread; returns once the vehicle has booted."""
        if self._thread is not None:
            raise RuntimeError("SimulatedVehicle.start() called twice")
        booted = threading.Event()

        def target() -> None:
            try:
                self.run(_booted=booted)
            except BaseException as error:  # noqa: BLE001 - kept for the caller, then re-raised by stop()
                self.failure = error
                booted.set()

        self._thread = threading.Thread(target=target, name=f"sim-vehicle-{self.autopilot}", daemon=True)
        self._thread.start()
        booted.wait(10.0)
        if self.failure is not None:
            failure, self.failure = self.failure, None
            raise failure
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop ``run()`` (from any thread or a signal handler) and, after ``start()``, wait for it.
        Re-raises what ended the thread's loop, if anything did."""
        self._stop_event.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
            if self.failure is not None:
                failure, self.failure = self.failure, None
                raise failure

    def run(self, _booted: Optional[threading.Event] = None) -> None:
        """The vehicle's loop: advance the physics to the clock, handle what arrived, send what is
        due, sleep until the next message is due or something arrives. Returns after ``stop()``;
        closes the link."""
        with self._lock:
            if self._running:
                raise RuntimeError("SimulatedVehicle.run() is already running")
            self._running = True
            now = self._clock.now_s()
            boot = now if self.config.boot_time_s is None else self.config.boot_time_s
            self._boot_s = boot
            self._step_n = math.floor((now - boot) / self._dt)  # physics steps on the grid boot + n dt
            self._t = boot + self._step_n * self._dt
            self._last_setpoint_rx = now if self._mode == "OFFBOARD" else -math.inf
            if self._armed and self._dyn.on_ground:
                self._preflight_timer_s = now
            for stream in self._streams.values():
                if stream.interval_s is not None:
                    stream.next_due_s = self._first_due(stream.interval_s, now)
        if _booted is not None:
            _booted.set()
        supervise_s = 0.02  # clock s: the longest sleep, so timeouts are noticed on time
        try:
            while not self._stop_event.is_set():
                now = self._clock.now_s()
                with self._lock:
                    self._advance(now)
                    self._receive(now)
                    next_due = self._next_due_s()
                wait_s = min(next_due - self._clock.now_s(), supervise_s) / self._clock.speedup
                self._wait_for_input(min(max(wait_s, 0.0), 0.05))
        finally:
            with self._lock:
                self._running = False
            self.conn.close()

    # -- physics and supervision ------------------------------------------------------------

    def _advance(self, now: float) -> None:
        """Step the physics up to clock time ``now``, stopping at each message's due time to send
        it, so that a late loop still stamps every message with the state at its own time."""
        while True:
            due = self._next_due_s()
            self._step_to(min(now, due))
            if due > now:
                return
            self._send_due(due, now)

    def _step_to(self, t_end: float) -> None:
        """Step the physics to the last step at or before clock time ``t_end``."""
        dt = self._dt
        while self._boot_s + (self._step_n + 1) * dt <= t_end + 1e-9:
            self._step_n += 1
            t = self._boot_s + self._step_n * dt
            while self._pending and self._pending[0][0] <= t:
                _, setpoint = self._pending.popleft()
                if self._persona.name == "px4" or self._mode == "GUIDED":
                    self._active, self._active_t = setpoint, t
                    if self._takeoff is not None:  # a setpoint takes over from the take-off climb
                        self._takeoff = None
            self._supervise(t)
            target = self._target(t)
            event = self._dyn.step(target, dt, self._may_lift_off())
            self._t = t
            if event == "touchdown":
                self._on_touchdown(t)
            elif event == "liftoff":
                self._disarm_timer_s = None
                self._preflight_timer_s = None

    def _may_lift_off(self) -> bool:
        if not self._armed:
            return False
        if self._persona.name == "px4":
            return self._mode == "OFFBOARD"
        return self._mode == "GUIDED" and (self._takeoff is not None or self._guided_flying)

    def _persona_parameters(self) -> dict[str, tuple[float, bool]]:
        """The parameters the persona answers PARAM_REQUEST_READ / PARAM_SET for, as (value,
        writable): its failsafe timeout, and on ArduCopter the limits its GUIDED input shaping
        uses (WPNAV_* in cm/s and cm/s^2, PSC_JERK_* in m/s^3), here the vehicle's own."""
        cfg = self.config
        if self._persona.name == "px4":
            return {"COM_OF_LOSS_T": (cfg.offboard_loss_timeout_s, True)}
        return {"GUID_TIMEOUT": (cfg.guided_timeout_s, True),
                "WPNAV_ACCEL": (100.0 * min(cfg.max_acceleration_m_s2[:2]), False),
                "WPNAV_ACCEL_Z": (100.0 * cfg.max_acceleration_m_s2[2], False),
                "PSC_JERK_XY": (min(cfg.max_jerk_m_s3[:2]), False), "PSC_JERK_Z": (cfg.max_jerk_m_s3[2], False),
                "WPNAV_SPEED": (100.0 * min(cfg.max_velocity_m_s[:2]), False),
                "WPNAV_SPEED_UP": (100.0 * cfg.max_velocity_m_s[2], False),
                "WPNAV_SPEED_DN": (100.0 * cfg.max_velocity_m_s[2], False)}

    def parameter(self, name: str) -> float:
        """A parameter's current value (as PARAM_SET left it)."""
        return self._parameters[name][0]

    def _handle_parameter(self, msg) -> None:
        """PARAM_REQUEST_READ by name, or PARAM_SET of a writable one, answered with PARAM_VALUE;
        a name the persona does not have gets no answer, as on the autopilots."""
        if not self._addressed_to_me(msg.target_system, msg.target_component):
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        known = self._parameters.get(name)
        if known is None:
            return
        if msg.get_type() == "PARAM_SET" and known[1] and math.isfinite(msg.param_value) and msg.param_value > 0:
            self._parameters[name] = known = (float(msg.param_value), True)
        names = list(self._parameters)
        self.conn.mav.param_value_send(name.encode(), known[0], mavlink.MAV_PARAM_TYPE_REAL32, len(names),
                                       names.index(name))

    def _supervise(self, t: float) -> None:
        """The autopilots' timers: offboard loss, guided timeout, take-off done, auto-disarm;
        acknowledgements that are due."""
        cfg = self.config
        self._send_due_acks(t)
        if self._persona.name == "px4":
            if self._mode == "OFFBOARD" and self._armed and t - self._last_setpoint_rx > self.parameter("COM_OF_LOSS_T"):
                self._set_mode("POSCTL", t)
                self._statustext(mavlink.MAV_SEVERITY_WARNING, "Failsafe: offboard signal lost, Position mode")
        elif self._mode == "GUIDED" and self._active is not None:
            has_motion = any(v is not None for v in self._active.velocity + self._active.acceleration)
            if has_motion and t - self._active_t > self.parameter("GUID_TIMEOUT"):
                self._active = None
                self._start_hold()
        if self._takeoff is not None:
            _, _, z_goal, _ = self._takeoff
            if abs(self._dyn.p[2] - z_goal) < 0.05 and abs(self._dyn.v[2]) < 0.1:
                self._takeoff = None
                self._hold = _Target(position=[*self._takeoff_xy, z_goal], yaw=self._dyn.yaw)
                self._hold_braking = False
                self._statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
        if self._armed and self._dyn.on_ground:
            if self._disarm_timer_s is not None and t - self._disarm_timer_s >= cfg.auto_disarm_s:
                self._disarm(t, "Disarmed by landing")
            elif self._preflight_timer_s is not None and t - self._preflight_timer_s >= cfg.preflight_disarm_s:
                self._disarm(t, "Disarmed: no takeoff")

    def _on_touchdown(self, t: float) -> None:
        self._guided_flying = False
        self._takeoff = None
        if self._armed:
            self._disarm_timer_s = t
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Landing detected")

    def _disarm(self, t: float, text: Optional[str] = None) -> None:
        self._armed = False
        self._disarm_timer_s = None
        self._preflight_timer_s = None
        self._takeoff = None
        if text:
            self._statustext(mavlink.MAV_SEVERITY_INFO, text)

    def _start_hold(self) -> None:
        """Brake to a stop, then hold that position and yaw (both autopilots' hold)."""
        self._hold = _Target(velocity=[0.0, 0.0, 0.0], yaw=self._dyn.yaw)
        self._hold_braking = True

    def _target(self, t: float) -> Optional[_Target]:
        """What the vehicle flies at clock time ``t``: None with motors off."""
        if not self._armed:
            return None
        kind = self._persona.kind(self._mode)
        if kind == _LAND:
            return self._hold
        if self._takeoff is not None:
            t0, z0, z_goal, _ = self._takeoff
            z = max(z_goal, z0 - self.config.takeoff_speed_m_s * (t - t0))
            vz = -self.config.takeoff_speed_m_s if z > z_goal else 0.0
            return _Target(position=[*self._takeoff_xy, z], velocity=[0.0, 0.0, vz], yaw=self._dyn.yaw)
        if kind == _EXTERNAL and self._active is not None:
            return self._setpoint_target(self._active, t - self._active_t)
        if self._hold is None:
            self._start_hold()
        if self._hold_braking and math.sqrt(sum(v * v for v in self._dyn.v)) < 0.05:
            self._hold = _Target(position=list(self._dyn.p), yaw=self._hold.yaw)
            self._hold_braking = False
        return self._hold

    def _setpoint_target(self, sp: Setpoint, age_s: float) -> _Target:
        """The controller target of a setpoint ``age_s`` after it took effect: PX4 holds it as
        sent; ArduCopter propagates position with velocity and acceleration, velocity with
        acceleration."""
        if self._persona.name == "px4" or age_s <= 0.0:
            return _Target(list(sp.position), list(sp.velocity), list(sp.acceleration), sp.yaw, sp.yaw_rate)
        position, velocity = [], []
        for i in range(3):
            p, v, a = sp.position[i], sp.velocity[i], sp.acceleration[i]
            a0 = a or 0.0
            velocity.append(None if v is None else v + a0 * age_s)
            position.append(None if p is None else p + (v or 0.0) * age_s + 0.5 * a0 * age_s * age_s)
        yaw = sp.yaw
        if yaw is not None and sp.yaw_rate is not None:
            yaw = _wrap_pi(yaw + sp.yaw_rate * age_s)
        return _Target(position, velocity, list(sp.acceleration), yaw, sp.yaw_rate)

    # -- modes ------------------------------------------------------------------------------

    def _set_mode(self, mode: str, t: float) -> None:
        if mode == self._mode:
            return
        self._mode = mode
        kind = self._persona.kind(mode)
        self._takeoff = None
        if kind == _HOLD:
            self._start_hold()
        elif kind == _LAND:
            d = self._dyn
            self._hold = _Target(position=[d.p[0], d.p[1], None], velocity=[0.0, 0.0, self.config.land_speed_m_s],
                                 yaw=d.yaw)
            self._hold_braking = False
            if self._armed and d.on_ground:
                self._disarm_timer_s = t
        elif mode == "GUIDED":  # ArduCopter's guided init: hold where it is, forget earlier targets
            self._active = None
            self._start_hold()
        # PX4 OFFBOARD flies the latest setpoint (self._active) straight away.

    def _mode_change_result(self, mode: Optional[str], t: float) -> int:
        if mode is None:
            return self._persona.unknown_mode
        if mode in ("OFFBOARD", "GUIDED") and mode != self._mode and self._ekf_settling(t):
            return self._persona.refused
        if mode == "OFFBOARD" and mode != self._mode and not self._setpoint_stream_ok(t):
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "Offboard rejected: no setpoint stream")
            return self._persona.refused
        self._set_mode(mode, t)
        return mavlink.MAV_RESULT_ACCEPTED

    def _ekf_settling(self, t: float) -> bool:
        """Within ``ekf_settling_s`` of boot (said in a STATUSTEXT, as the autopilots say why)."""
        if t - self._boot_s >= self.config.ekf_settling_s:
            return False
        self._statustext(mavlink.MAV_SEVERITY_WARNING, "PreArm: EKF not settled" if self._persona.name == "ardupilot"
                         else "Preflight Fail: ekf2 not settled")
        return True

    def _setpoint_stream_ok(self, t: float) -> bool:
        """PX4: valid setpoints have arrived faster than offboard_min_rate_hz for longer than
        offboard_min_stream_s, up to now."""
        cfg = self.config
        return (t - self._last_setpoint_rx < 1.0 / cfg.offboard_min_rate_hz
                and t - self._stream_start > cfg.offboard_min_stream_s)

    # -- link: receiving --------------------------------------------------------------------

    def _wait_for_input(self, timeout_s: float) -> None:
        fd = getattr(self.conn, "fd", None)
        if fd is None or self._link_eof:
            time.sleep(timeout_s)
            return
        try:
            readable, _, _ = select.select([fd], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)
            return
        if readable:
            self._check_tcp_eof()

    def _check_tcp_eof(self) -> None:
        """pymavlink's TCP links do not notice a peer that closed: a readable socket with no bytes.
        A TCP server goes back to listening; a TCP client stops reading."""
        port = getattr(self.conn, "port", None)
        if not isinstance(port, socket.socket) or port.type != socket.SOCK_STREAM:
            return
        if isinstance(self.conn, mavutil.mavtcpin) and port.fileno() != self.conn.fd:
            return  # not accepted yet: the listening socket is readable
        try:
            data = port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if data:
            return
        if isinstance(self.conn, mavutil.mavtcpin):
            port.close()
            self.conn.port = None
            self.conn.fd = self.conn.listen.fileno()
        else:
            self._link_eof = True

    def _receive(self, now: float) -> None:
        for _ in range(1000):
            try:
                msg = self.conn.recv_msg()
            except OSError:
                return
            if msg is None:
                return
            self._handle(msg, now)

    def _handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._handle_setpoint(msg, now)
        elif kind == "COMMAND_LONG":
            if self._addressed_to_me(msg.target_system, msg.target_component):
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
                self._answer(msg, msg.command, params, now)
        elif kind == "COMMAND_INT":
            if self._addressed_to_me(msg.target_system, msg.target_component):
                params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
                self._answer(msg, msg.command, params, now)
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.config.system_id):
                self._handle_set_mode(msg, now)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET"):
            self._handle_parameter(msg)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.conn.mav.timesync_send(int(round((now - self._boot_s) * 1e9)), msg.ts1)

    def _addressed_to_me(self, system: int, component: int) -> bool:
        return system in (0, self.config.system_id) and component in (0, self.config.component_id)

    def _answer(self, msg, command: int, params: tuple, now: float) -> None:
        result = self._command(command, params, now)
        self._commands.append(CommandRecord(now, command, tuple(params), result))
        self._acknowledge(command, result, msg.get_srcSystem(), msg.get_srcComponent(), now)

    def _acknowledge(self, command: int, result: int, system: int, component: int, now: float) -> None:
        """COMMAND_ACK now, or (``ack_in_progress_s``, for arming, mode switches and take-off)
        IN_PROGRESS now and the result when it is due (``_send_due_acks``)."""
        if self.config.ack_in_progress_s > 0.0 and command in IN_PROGRESS_COMMANDS:
            self.conn.mav.command_ack_send(command, mavlink.MAV_RESULT_IN_PROGRESS, 0, 0, system, component)
            self._due_acks.append((now + self.config.ack_in_progress_s, command, result, system, component))
        else:
            self.conn.mav.command_ack_send(command, result, 0, 0, system, component)

    def _send_due_acks(self, t: float) -> None:
        while self._due_acks and self._due_acks[0][0] <= t:
            _, command, result, system, component = self._due_acks.pop(0)
            self.conn.mav.command_ack_send(command, result, 0, 0, system, component)

    def _handle_set_mode(self, msg, now: float) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self._persona.no_custom_mode
        else:
            result = self._mode_change_result(self._persona.mode_from_custom(msg.custom_mode), now)
        command = mavlink.MAVLINK_MSG_ID_SET_MODE if self._persona.name == "ardupilot" else mavlink.MAV_CMD_DO_SET_MODE
        self._commands.append(CommandRecord(now, command, (float(msg.base_mode), float(msg.custom_mode)), result))
        self._acknowledge(command, result, msg.get_srcSystem(), msg.get_srcComponent(), now)

    def _command(self, command: int, p: tuple, now: float) -> int:
        """The MAV_RESULT of one command (params p[0..6] = param1..param7)."""
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(p[0], p[1], now)
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            stream = self._streams.get(int(p[0])) if math.isfinite(p[0]) else None
            if stream is None:
                return mavlink.MAV_RESULT_DENIED
            stream.send(self._t)
            return mavlink.MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return self._persona.no_custom_mode
            return self._mode_change_result(self._persona.mode_from_command(p[1], p[2]), now)
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0], p[1], now)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF and self._persona.name == "ardupilot":
            return self._takeoff_command(p[6], now)
        if command == mavlink.MAV_CMD_NAV_LAND:
            self._set_mode("AUTO.LAND" if self._persona.name == "px4" else "LAND", now)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, arm: float, magic: float, now: float) -> int:
        forced = math.isfinite(magic) and int(magic) == FORCE_ARM_DISARM_MAGIC
        if arm == 1.0:
            if self._armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not forced:
                kind = self._persona.kind(self._mode)
                if kind == _LAND or not self._dyn.on_ground or self._ekf_settling(now):
                    return self._persona.refused
                if self._mode == "OFFBOARD" and now - self._last_setpoint_rx > self.parameter("COM_OF_LOSS_T"):
                    return self._persona.refused
            self._armed = True
            self._preflight_timer_s = now if self._dyn.on_ground else None
            self._disarm_timer_s = None
            if not self._dyn.on_ground and self._persona.kind(self._mode) != _LAND:
                self._start_hold()  # forced arming in the air: catch the fall
            return mavlink.MAV_RESULT_ACCEPTED
        if arm == 0.0:
            if not self._armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not self._dyn.on_ground and not forced:
                return self._persona.refused
            self._disarm(now)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_DENIED

    def _takeoff_command(self, altitude_m: float, now: float) -> int:
        """ArduCopter MAV_CMD_NAV_TAKEOFF: param7 metres above home, armed in GUIDED, on the ground."""
        if not (self._mode == "GUIDED" and self._armed and self._dyn.on_ground and math.isfinite(altitude_m)
                and altitude_m > 0.0):
            return mavlink.MAV_RESULT_FAILED
        d = self._dyn
        self._takeoff = (now, d.p[2], -float(altitude_m), d.yaw)
        self._takeoff_xy = (d.p[0], d.p[1])
        self._guided_flying = True  # ArduCopter's auto_armed: from now on GUIDED targets are flown
        self._active = None
        self._pending.clear()
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_message_interval(self, msg_id: float, interval_us: float, now: float) -> int:
        stream = self._streams.get(int(msg_id)) if math.isfinite(msg_id) else None
        if stream is None or not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_DENIED
        if interval_us < 0:
            stream.interval_s = None
            stream.next_due_s = math.inf
            return mavlink.MAV_RESULT_ACCEPTED
        interval_s = stream.default_interval_s if interval_us == 0 else interval_us * 1e-6
        stream.interval_s = interval_s
        stream.next_due_s = math.inf if interval_s is None else self._first_due(interval_s, now)
        return mavlink.MAV_RESULT_ACCEPTED

    def _handle_setpoint(self, msg, now: float) -> None:
        self._counts["received"] += 1
        setpoint, reason = self._read_setpoint(msg)
        if setpoint is None:
            self._rejected[reason] = self._rejected.get(reason, 0) + 1
            if reason == "mask" and self._persona.name == "ardupilot":  # ArduCopter: "input is not valid so stop"
                self._active = None
                self._pending.clear()
                if not self._dyn.on_ground:
                    self._start_hold()
            return
        if self._setpoint_system is None:
            self._setpoint_system = setpoint.source[0]
        self._counts["accepted"] += 1
        self._setpoint_log.append((now, setpoint))
        if now - self._last_setpoint_rx >= 1.0 / self.config.offboard_min_rate_hz:
            self._stream_start = now
        self._last_setpoint_rx = now
        self._pending.append((now + self.config.latency_s, setpoint))

    def _read_setpoint(self, msg) -> tuple[Optional[Setpoint], str]:
        """The persona's reading of a SET_POSITION_TARGET_LOCAL_NED, or (None, why it is ignored)."""
        if not self._addressed_to_me(msg.target_system, msg.target_component):
            return None, "target"
        if self._persona.name == "ardupilot" and self._mode != "GUIDED":
            return None, "mode"
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._setpoint_system is not None and source[0] != self._setpoint_system:
            return None, "system"
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return None, "frame"
        mask = msg.type_mask
        ardupilot = self._persona.name == "ardupilot"
        if mask & MASK_FORCE_SET:  # force setpoints: neither autopilot flies them
            if (not (mask & MASK_ACCELERATION)) if ardupilot else (mask & MASK_ACCELERATION) != MASK_ACCELERATION:
                return None, "mask"
        groups = ((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz))
        bits = ((MASK_X, MASK_Y, MASK_Z), (MASK_VX, MASK_VY, MASK_VZ), (MASK_AX, MASK_AY, MASK_AZ))
        read = []
        for values, group_bits in zip(groups, bits):
            if ardupilot and any(mask & b for b in group_bits):
                read.append((None, None, None))  # ArduCopter: one ignored axis drops the group
            else:
                read.append(tuple(None if mask & b else float(v) for v, b in zip(values, group_bits)))
        position, velocity, acceleration = read
        if position[0] is not None or position[1] is not None or position[2] is not None:
            offset = self._local_frame_offset(self._t)  # a setpoint is in the vehicle's own local frame
            position = tuple(None if x is None else x - d for x, d in zip(position, offset))
        yaw = None if mask & MASK_YAW else float(msg.yaw)
        yaw_rate = None if mask & MASK_YAW_RATE else float(msg.yaw_rate)
        present = [v for v in (*position, *velocity, *acceleration, yaw, yaw_rate) if v is not None]
        if not all(math.isfinite(v) for v in present):
            return None, "nonfinite"
        if ardupilot:
            has_p, has_v, has_a = (g[0] is not None for g in read)
            # ArduCopter's four cases: p+v(+a), v(+a), a, p; anything else (p+a, nothing) is invalid.
            if not ((has_p and has_v) or (not has_p and has_v) or (not has_p and not has_v and has_a)
                    or (has_p and not has_v and not has_a)):
                return None, "mask"
        elif all(v is None for v in (*position, *velocity, *acceleration)):
            return None, "mask"
        return Setpoint(position, velocity, acceleration, yaw, yaw_rate, mask, msg.time_boot_ms, source), ""

    # -- link: sending ----------------------------------------------------------------------

    def _make_streams(self) -> dict[int, _Stream]:
        cfg = self.config
        m = mavlink
        rates = [
            (m.MAVLINK_MSG_ID_HEARTBEAT, cfg.heartbeat_rate_hz, self._send_heartbeat),
            (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, cfg.local_position_rate_hz, self._send_local_position),
            (m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, cfg.attitude_quaternion_rate_hz, self._send_attitude_quaternion),
            (m.MAVLINK_MSG_ID_ATTITUDE, cfg.attitude_rate_hz, self._send_attitude),
            (m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, cfg.extended_sys_state_rate_hz, self._send_extended_sys_state),
            (m.MAVLINK_MSG_ID_CAMERA_TRIGGER, cfg.camera_rate_hz, self._send_camera_trigger),
        ]
        if self._persona.name == "px4":  # ArduCopter does not stream ODOMETRY
            rates.append((m.MAVLINK_MSG_ID_ODOMETRY, cfg.odometry_rate_hz, self._send_odometry))
        if cfg.home_down_m is not None:  # not streamed: sent when requested
            rates.append((m.MAVLINK_MSG_ID_HOME_POSITION, 0.0, self._send_home_position))
        streams = {}
        for msg_id, rate_hz, send in rates:
            interval = 1.0 / rate_hz if rate_hz > 0 else None
            streams[msg_id] = _Stream(msg_id, interval, send, interval)
        return streams

    def _first_due(self, interval_s: float, now: float) -> float:
        """The next time on the grid boot + k interval at or after ``now``."""
        k = math.ceil((now - self._boot_s) / interval_s - 1e-9)
        return self._boot_s + max(k, 0) * interval_s

    def _next_due_s(self) -> float:
        return min((s.next_due_s for s in self._streams.values()), default=math.inf)

    def _send_due(self, due: float, now: float) -> None:
        """Send the streams due at ``due``, stamped with the physics time (``due`` itself when the
        interval is a multiple of the physics step; CAMERA_TRIGGER always carries ``due``, the
        capture time). Sends more than MAX_BACKLOG_S behind ``now`` are skipped, not burst."""
        for stream in self._streams.values():
            if stream.interval_s is None or stream.next_due_s > due + 1e-9:
                continue
            is_camera = stream.msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_TRIGGER
            stream.send(stream.next_due_s if is_camera else self._t)
            k = round((stream.next_due_s - self._boot_s) / stream.interval_s) + 1
            stream.next_due_s = self._boot_s + k * stream.interval_s
            if stream.next_due_s < now - MAX_BACKLOG_S:
                stream.next_due_s = self._first_due(stream.interval_s, now - MAX_BACKLOG_S)

    def _boot_ms(self, t: float) -> int:
        return max(0, int(round((t - self._boot_s) * 1000.0))) & 0xFFFFFFFF

    def _boot_us(self, t: float) -> int:
        return max(0, int(round((t - self._boot_s) * 1e6)))

    def _noisy(self, values: list, sigma: float) -> list:
        if sigma <= 0.0:
            return list(values)
        noise = self._rng.normal(0.0, sigma, 3)
        return [float(v + n) for v, n in zip(values, noise)]

    def _attitude(self):
        d = self._dyn
        return attitude_of(d.a, d.yaw, d.jerk, d.yaw_rate, self.config.tilt)

    def _landed_state(self) -> int:
        if self._dyn.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self._takeoff is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self._armed and self._persona.kind(self._mode) == _LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _send_heartbeat(self, t: float) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if self._armed else mavlink.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, self._persona.autopilot, base,
                                     self._persona.custom_mode(self._mode), status)

    def _local_frame_offset(self, t: float) -> np.ndarray:
        """Reported local frame - true frame (m, NED): non-zero after the simulated EKF reset."""
        return np.asarray(self.config.position_reset_ned, dtype=float) if t >= self.config.position_reset_at_s \
            else np.zeros(3)

    def _send_local_position(self, t: float) -> None:
        p = self._noisy(self._dyn.p + self._local_frame_offset(t), self.config.position_noise_m)
        v = self._noisy(self._dyn.v, self.config.velocity_noise_m_s)
        self.conn.mav.local_position_ned_send(self._boot_ms(t), *p, *v)

    def _send_attitude_quaternion(self, t: float) -> None:
        q, rates = self._attitude()
        self.conn.mav.attitude_quaternion_send(self._boot_ms(t), *q, *rates)

    def _send_attitude(self, t: float) -> None:
        (w, x, y, z), rates = self._attitude()
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self.conn.mav.attitude_send(self._boot_ms(t), roll, pitch, yaw, *rates)

    def _send_odometry(self, t: float) -> None:
        """PX4's ODOMETRY: frame_id MAV_FRAME_LOCAL_NED, child_frame_id MAV_FRAME_BODY_FRD, so the
        position is NED but the velocity is in the body FRD frame (rotated by the attitude), as
        PX4 sends it; the covariances' diagonals carry the noise variances."""
        q, rates = self._attitude()
        p = self._noisy(self._dyn.p + self._local_frame_offset(t), self.config.position_noise_m)
        v_ned = np.array(self._noisy(self._dyn.v, self.config.velocity_noise_m_s))
        w, x, y, z = q
        rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                             [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                             [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        v_body = rotation.T @ v_ned
        pose_cov = [0.0] * 21
        vel_cov = [0.0] * 21
        for k, index in enumerate((0, 6, 11, 15, 18, 20)):
            pose_cov[index] = self.config.position_noise_m ** 2 if k < 3 else 1e-6
            vel_cov[index] = self.config.velocity_noise_m_s ** 2 if k < 3 else 1e-6
        self.conn.mav.odometry_send(self._boot_us(t), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                    *p, list(q), *(float(c) for c in v_body), *rates, pose_cov, vel_cov, 0,
                                    mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def _send_extended_sys_state(self, t: float) -> None:
        self.conn.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, self._landed_state())

    def _send_home_position(self, t: float) -> None:
        north, east, _ = self.config.start_ned
        self.conn.mav.home_position_send(0, 0, 0, float(north), float(east), float(self.config.home_down_m),
                                         [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._boot_us(t))

    def _send_camera_trigger(self, t: float) -> None:
        """A frame captured at ``t`` (its due time on the capture grid)."""
        frame = CameraFrame(self._camera_seq, t, self._boot_us(t), tuple(self._dyn.p), self._dyn.yaw)
        self._frames.append(frame)
        self.conn.mav.camera_trigger_send(frame.time_usec, frame.seq)
        self._camera_seq += 1

    def _statustext(self, severity: int, text: str) -> None:
        self.conn.mav.statustext_send(severity, text.encode("ascii", "replace")[:50])


# ----------------------------------------------------------------------------------------------
# The process


def stop_process(process: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Ends a ``python -m diffwam_exec.sim.vehicle`` child: SIGTERM, which it answers by closing
    its endpoint and exiting, then SIGKILL after ``grace_s`` seconds."""
    process.terminate()
    try:
        process.wait(grace_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _ned(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected N,E,D in metres, got {text!r}")
    try:
        return tuple(float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,E,D in metres, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    defaults = VehicleConfig()
    parser = argparse.ArgumentParser(
        prog="python -m diffwam_exec.sim.vehicle",
        description="A simulated multirotor that speaks MAVLink 2 like PX4 or ArduCopter. Runs until SIGTERM or "
                    "SIGINT (or --duration). Prints one 'ready' line on stdout once the link is open.")
    parser.add_argument("--connect", default="udpout:127.0.0.1:14540",
                        help="pymavlink connection string: udpout:HOST:PORT (send to the executor's udpin), "
                             "tcpin:HOST:PORT (TCP server), ... (default %(default)s)")
    parser.add_argument("--autopilot", choices=AUTOPILOTS, default="px4", help="persona (default %(default)s)")
    parser.add_argument("--speedup", type=float, default=1.0, help="clock speed-up over real time (default 1)")
    parser.add_argument("--epoch", type=float, default=None,
                        help="time.monotonic() seconds at which the clock reads 0 (default: now); give the "
                             "executor the same value to share the clock")
    parser.add_argument("--boot-time", type=float, default=None,
                        help="clock time (s) that time-since-boot counts from (default: the clock time at start)")
    parser.add_argument("--duration", type=float, default=None, help="exit after this many clock seconds")
    parser.add_argument("--start-ned", type=_ned, default=defaults.start_ned, metavar="N,E,D",
                        help="start position in metres NED (default 0,0,0: home, on the ground)")
    parser.add_argument("--start-yaw", type=float, default=defaults.start_yaw_rad, help="start yaw (rad)")
    parser.add_argument("--start-airborne", action="store_true", help="start hovering at --start-ned (z < 0)")
    parser.add_argument("--start-armed", action="store_true")
    parser.add_argument("--start-mode", default=None,
                        help="start mode (px4: posctl, offboard, loiter, land; ardupilot: stabilize, guided, "
                             "loiter, land)")
    parser.add_argument("--position-rate", type=float, default=defaults.local_position_rate_hz,
                        help="LOCAL_POSITION_NED rate, Hz (default %(default)s)")
    parser.add_argument("--attitude-rate", type=float, default=defaults.attitude_quaternion_rate_hz,
                        help="ATTITUDE_QUATERNION rate, Hz (default %(default)s)")
    parser.add_argument("--odometry-rate", type=float, default=defaults.odometry_rate_hz,
                        help="ODOMETRY rate, Hz, PX4 only (default %(default)s)")
    parser.add_argument("--camera-rate", type=float, default=defaults.camera_rate_hz,
                        help="CAMERA_TRIGGER (frame) rate, Hz (default %(default)s)")
    parser.add_argument("--latency", type=float, default=defaults.latency_s,
                        help="setpoint latency, s (default %(default)s)")
    parser.add_argument("--position-noise", type=float, default=defaults.position_noise_m,
                        help="telemetry position noise sigma, m (default %(default)s)")
    parser.add_argument("--velocity-noise", type=float, default=defaults.velocity_noise_m_s,
                        help="telemetry velocity noise sigma, m/s (default %(default)s)")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="noise seed (default %(default)s)")
    parser.add_argument("--tilt", action="store_true", help="report roll/pitch from the acceleration")
    parser.add_argument("--position-reset", metavar="T,DN,DE,DD",
                        help="simulate an EKF reset at vehicle time T (s): the local frame moves by (DN, DE, DD) m")
    parser.add_argument("--home-down", type=float, default=None, metavar="M",
                        help="answer HOME_POSITION with NED down M (a home altitude off the ground at 0, as a "
                             "barometer drifts); default: no HOME_POSITION")
    parser.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (64 hex characters)")
    parser.add_argument("--require-signing", action="store_true", help="with --signing-key: drop unsigned messages")
    parser.add_argument("--offboard-loss-timeout", type=float, default=defaults.offboard_loss_timeout_s,
                        help="PX4 COM_OF_LOSS_T, s (default %(default)s)")
    parser.add_argument("--guided-timeout", type=float, default=defaults.guided_timeout_s,
                        help="ArduCopter GUID_TIMEOUT, s (default %(default)s)")
    parser.add_argument("--auto-disarm", type=float, default=defaults.auto_disarm_s,
                        help="disarm this long after touchdown, s (default %(default)s)")
    parser.add_argument("--ekf-settling", type=float, default=defaults.ekf_settling_s, metavar="S",
                        help="refuse arming and OFFBOARD/GUIDED 'for now' for S s after boot (default %(default)s)")
    parser.add_argument("--ack-in-progress", type=float, default=defaults.ack_in_progress_s, metavar="S",
                        help="acknowledge arming, mode switches and take-off IN_PROGRESS, the result S s later "
                             "(default %(default)s: at once)")
    return parser


def _position_reset(text: Optional[str]) -> dict:
    """``--position-reset T,DN,DE,DD`` as VehicleConfig keywords."""
    if text is None:
        return {}
    try:
        t, *delta = (float(x) for x in text.split(","))
    except ValueError:
        raise InvalidArgumentError(f"--position-reset must be T,DN,DE,DD (numbers), got {text!r}") from None
    if len(delta) != 3 or not all(math.isfinite(x) for x in (t, *delta)):
        raise InvalidArgumentError(f"--position-reset must be T,DN,DE,DD (finite numbers), got {text!r}")
    return {"position_reset_at_s": t, "position_reset_ned": tuple(delta)}


def main(argv: Optional[list[str]] = None) -> int:
    """Run the simulated vehicle as a process. Exit status 0 after SIGTERM/SIGINT or --duration,
    2 for bad arguments, 1 when the link cannot be opened."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        clock = MonotonicClock(speedup=args.speedup, epoch_s=args.epoch, spin_s=0.0)
        config = VehicleConfig(
            start_ned=args.start_ned, start_yaw_rad=args.start_yaw, start_airborne=args.start_airborne,
            start_armed=args.start_armed, start_mode=args.start_mode, boot_time_s=args.boot_time,
            local_position_rate_hz=args.position_rate, attitude_quaternion_rate_hz=args.attitude_rate,
            odometry_rate_hz=args.odometry_rate, camera_rate_hz=args.camera_rate, latency_s=args.latency,
            position_noise_m=args.position_noise, velocity_noise_m_s=args.velocity_noise, seed=args.seed,
            tilt=args.tilt, offboard_loss_timeout_s=args.offboard_loss_timeout,
            **_position_reset(args.position_reset), home_down_m=args.home_down,
            guided_timeout_s=args.guided_timeout, auto_disarm_s=args.auto_disarm,
            ekf_settling_s=args.ekf_settling, ack_in_progress_s=args.ack_in_progress,
            signing_key=read_signing_key(args.signing_key) if args.signing_key else None,
            require_signing=args.require_signing)
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise InvalidArgumentError(f"--duration must be > 0, got {args.duration}")
        vehicle = SimulatedVehicle(args.connect, args.autopilot, clock, config)
    except InvalidArgumentError as error:
        print(f"sim_vehicle: error: {error}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as error:
        print(f"sim_vehicle: cannot open {args.connect}: {error}", file=sys.stderr)
        return 1

    def on_signal(signum, _frame) -> None:
        vehicle.stop()

    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, on_signal)
    if args.duration is not None:
        deadline_s = clock.now_s() + args.duration
        timer = threading.Thread(target=lambda: (clock.sleep_until(deadline_s), vehicle.stop()), daemon=True)
        timer.start()
    print(f"sim_vehicle ready: {args.autopilot} on {args.connect} (speedup {clock.speedup:g}, "
          f"epoch {clock.epoch_s:.6f})", flush=True)
    vehicle.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
