"""The built-in simulated vehicle: a multirotor that speaks MAVLink 2 like a PX4 or an ArduCopter
autopilot, over UDP or TCP on loopback, so that the executor's two autopilot code paths can be
exercised without a simulator.

It is an importable class (``SimulatedVehicle``, with a ``run()`` loop and ``start()``/``stop()``
for a daemon thread) and a process (``__main__``)::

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

Dynamics (``Dynamics``): per axis, a cascade that equals a_cmd = a_ff + kp (p_sp - p) +
kd (v_sp - v) until the velocity limit is reached, clipped to the acceleration limit; the true
acceleration follows a_cmd at most ``max_jerk`` per second; yaw follows its setpoint at most
``max_yaw_rate_rad_s``. Setpoints take effect ``latency_s`` after they arrive. Telemetry
carries Gaussian noise (seeded).

Modules: ``config`` (``VehicleConfig`` and the values the accessors return), ``personas`` (what
differs between the two autopilots), ``dynamics`` (the motion), ``endpoint`` (``SimulatedVehicle``:
the link, streams, commands, modes and failsafes) and ``__main__`` (the process).
"""

from __future__ import annotations

from diffwam_exec.sim.vehicle.config import (
    AUTOPILOTS, CameraFrame, CommandRecord, Setpoint, SetpointCounts, VehicleConfig, VehicleState)
from diffwam_exec.sim.vehicle.dynamics import attitude_of
from diffwam_exec.sim.vehicle.endpoint import SimulatedVehicle, stop_process
from diffwam_exec.sim.vehicle.personas import px4_custom_mode

__all__ = ["AUTOPILOTS", "CameraFrame", "CommandRecord", "Setpoint", "SetpointCounts", "SimulatedVehicle",
           "VehicleConfig", "VehicleState", "attitude_of", "build_parser", "main", "px4_custom_mode", "stop_process"]


def __getattr__(name: str):
    # The process's parser and main live in __main__, imported on first use: imported here up
    # front, ``python -m diffwam_exec.sim.vehicle`` would find its __main__ already loaded.
    if name in ("build_parser", "main"):
        from diffwam_exec.sim.vehicle import __main__ as process

        return getattr(process, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
