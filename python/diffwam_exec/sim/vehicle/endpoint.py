"""The simulated vehicle behind its MAVLink 2 link: streams, commands, modes, setpoints,
failsafes and the camera trigger on the injected clock (``SimulatedVehicle``), and the end of a
vehicle child process (``stop_process``)."""

from __future__ import annotations

import math
import os
import select
import socket
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported: speak MAVLink 2 from the start

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.mavlink.signing import setup_signing
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.sim.vehicle.config import (
    AUTOPILOTS, CameraFrame, CommandRecord, FORCE_ARM_DISARM_MAGIC, IN_PROGRESS_COMMANDS, MASK_ACCELERATION,
    MASK_AX, MASK_AY, MASK_AZ, MASK_FORCE_SET, MASK_VX, MASK_VY, MASK_VZ, MASK_X, MASK_Y, MASK_YAW,
    MASK_YAW_RATE, MASK_Z, MAX_BACKLOG_S, Setpoint, SetpointCounts, VehicleConfig, VehicleState)
from diffwam_exec.sim.vehicle.dynamics import attitude_of, Dynamics, Target, wrap_pi
from diffwam_exec.sim.vehicle.personas import KIND_EXTERNAL, KIND_HOLD, KIND_LAND, Persona, PERSONAS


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
        if autopilot not in PERSONAS:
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
        self._persona: Persona = PERSONAS[autopilot]()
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

        self._dyn = Dynamics(self.config)
        self._mode = start_mode
        self._armed = bool(self.config.start_armed)
        self._boot_s: Optional[float] = None
        self._t = 0.0  # clock time of the physics state
        self._step_n = 0  # physics steps since boot: self._t = boot + n dt
        self._pending: deque = deque()  # (t_effective_s, Setpoint)
        self._active: Optional[Setpoint] = None  # the setpoint the setpoint mode flies
        self._active_t = 0.0  # clock time it took effect
        self._hold: Optional[Target] = None  # hold / land target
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
                self._hold = Target(position=[*self._takeoff_xy, z_goal], yaw=self._dyn.yaw)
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
        self._hold = Target(velocity=[0.0, 0.0, 0.0], yaw=self._dyn.yaw)
        self._hold_braking = True

    def _target(self, t: float) -> Optional[Target]:
        """What the vehicle flies at clock time ``t``: None with motors off."""
        if not self._armed:
            return None
        kind = self._persona.kind(self._mode)
        if kind == KIND_LAND:
            return self._hold
        if self._takeoff is not None:
            t0, z0, z_goal, _ = self._takeoff
            z = max(z_goal, z0 - self.config.takeoff_speed_m_s * (t - t0))
            vz = -self.config.takeoff_speed_m_s if z > z_goal else 0.0
            return Target(position=[*self._takeoff_xy, z], velocity=[0.0, 0.0, vz], yaw=self._dyn.yaw)
        if kind == KIND_EXTERNAL and self._active is not None:
            return self._setpoint_target(self._active, t - self._active_t)
        if self._hold is None:
            self._start_hold()
        if self._hold_braking and math.sqrt(sum(v * v for v in self._dyn.v)) < 0.05:
            self._hold = Target(position=list(self._dyn.p), yaw=self._hold.yaw)
            self._hold_braking = False
        return self._hold

    def _setpoint_target(self, sp: Setpoint, age_s: float) -> Target:
        """The controller target of a setpoint ``age_s`` after it took effect: PX4 holds it as
        sent; ArduCopter propagates position with velocity and acceleration, velocity with
        acceleration."""
        if self._persona.name == "px4" or age_s <= 0.0:
            return Target(list(sp.position), list(sp.velocity), list(sp.acceleration), sp.yaw, sp.yaw_rate)
        position, velocity = [], []
        for i in range(3):
            p, v, a = sp.position[i], sp.velocity[i], sp.acceleration[i]
            a0 = a or 0.0
            velocity.append(None if v is None else v + a0 * age_s)
            position.append(None if p is None else p + (v or 0.0) * age_s + 0.5 * a0 * age_s * age_s)
        yaw = sp.yaw
        if yaw is not None and sp.yaw_rate is not None:
            yaw = wrap_pi(yaw + sp.yaw_rate * age_s)
        return Target(position, velocity, list(sp.acceleration), yaw, sp.yaw_rate)

    # -- modes ------------------------------------------------------------------------------

    def _set_mode(self, mode: str, t: float) -> None:
        if mode == self._mode:
            return
        self._mode = mode
        kind = self._persona.kind(mode)
        self._takeoff = None
        if kind == KIND_HOLD:
            self._start_hold()
        elif kind == KIND_LAND:
            d = self._dyn
            self._hold = Target(position=[d.p[0], d.p[1], None], velocity=[0.0, 0.0, self.config.land_speed_m_s],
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
                if kind == KIND_LAND or not self._dyn.on_ground or self._ekf_settling(now):
                    return self._persona.refused
                if self._mode == "OFFBOARD" and now - self._last_setpoint_rx > self.parameter("COM_OF_LOSS_T"):
                    return self._persona.refused
            self._armed = True
            self._preflight_timer_s = now if self._dyn.on_ground else None
            self._disarm_timer_s = None
            if not self._dyn.on_ground and self._persona.kind(self._mode) != KIND_LAND:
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
        if self._armed and self._persona.kind(self._mode) == KIND_LAND:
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


def stop_process(process: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Ends a ``python -m diffwam_exec.sim.vehicle`` child: SIGTERM, which it answers by closing
    its endpoint and exiting, then SIGKILL after ``grace_s`` seconds."""
    process.terminate()
    try:
        process.wait(grace_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
