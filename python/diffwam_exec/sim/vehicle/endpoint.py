"""The simulated vehicle behind its MAVLink 2 link: its state, physics steps, modes and
failsafes on the injected clock (``SimulatedVehicle``; what it receives is ``receiving.py``, what
it streams ``telemetry.py``), and the end of a vehicle child process (``stop_process``)."""

from __future__ import annotations

import math
import os
import subprocess
import threading
from collections import deque
from typing import Optional

import numpy as np

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported: speak MAVLink 2 from the start

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.mavlink.signing import setup_signing
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.sim.vehicle.config import (AUTOPILOTS, CameraFrame, CommandRecord, Setpoint,
    SetpointCounts, VehicleConfig, VehicleState)
from diffwam_exec.sim.vehicle.dynamics import Dynamics, Target, wrap_pi
from diffwam_exec.sim.vehicle.personas import KIND_EXTERNAL, KIND_HOLD, KIND_LAND, Persona, PERSONAS
from diffwam_exec.sim.vehicle.receiving import LinkReceiving
from diffwam_exec.sim.vehicle.telemetry import TelemetrySending


# ----------------------------------------------------------------------------------------------
# The vehicle


class SimulatedVehicle(LinkReceiving, TelemetrySending):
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


def stop_process(process: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Ends a ``python -m diffwam_exec.sim.vehicle`` child: SIGTERM, which it answers by closing
    its endpoint and exiting, then SIGKILL after ``grace_s`` seconds."""
    process.terminate()
    try:
        process.wait(grace_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
