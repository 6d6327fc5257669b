"""The simulated vehicle, driven over loopback by a raw pymavlink peer that plays the executor, as
PX4 and as ArduPilot. Runs on a sped-up clock; timing assertions are in clock seconds and
generous."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from diffwam_exec.mavlink.clock import MonotonicClock  # noqa: E402
from diffwam_exec.errors import InvalidArgumentError  # noqa: E402
from diffwam_exec.mavlink.ports import free_port  # noqa: E402
from diffwam_exec.sim.vehicle import SimulatedVehicle, VehicleConfig, attitude_of, main, px4_custom_mode  # noqa: E402
from diffwam_exec.sim.vehicle.config import (  # noqa: E402
    MASK_ACCELERATION, MASK_POSITION, MASK_VELOCITY, MASK_Y, MASK_YAW, MASK_YAW_RATE, MASK_Z)

pytestmark = [pytest.mark.e2e]

SPEEDUP = 10.0
RATE_SPEEDUP = 2.0  # where messages are counted: a late loop's skipped sends stay rare (below)
PERSONAS = ["px4", "ardupilot"]
AUTOPILOT_FIELD = {"px4": mav.MAV_AUTOPILOT_PX4, "ardupilot": mav.MAV_AUTOPILOT_ARDUPILOTMEGA}
REFUSED = {"px4": mav.MAV_RESULT_TEMPORARILY_REJECTED, "ardupilot": mav.MAV_RESULT_FAILED}
SETPOINT_MODE = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
LAND_MODE = {"px4": "AUTO.LAND", "ardupilot": "LAND"}
REPO = Path(__file__).resolve().parents[3]


def mask_of(p=None, v=None, a=None, yaw=None, yaw_rate=None) -> int:
    """The type_mask that ignores every field left None."""
    mask = 0
    if p is None:
        mask |= MASK_POSITION
    if v is None:
        mask |= MASK_VELOCITY
    if a is None:
        mask |= MASK_ACCELERATION
    if yaw is None:
        mask |= MASK_YAW
    if yaw_rate is None:
        mask |= MASK_YAW_RATE
    return mask


class Gcs:
    """A raw pymavlink peer in the executor's place (system 255, component 191). A thread reads
    the link all the time, as the executor does: a UDP socket left unread overflows its receive
    buffer (a few hundred datagrams) within a second of sped-up telemetry and drops messages."""

    def __init__(self, url: str, clock: MonotonicClock, source_system: int = 255) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=191,
                                               dialect="ardupilotmega")
        self.clock = clock
        self.send_lock = threading.Lock()
        self.streams: list[tuple[threading.Event, threading.Thread]] = []
        self._inbox: deque = deque()
        self._arrived = threading.Condition()
        self._closing = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._closing.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except OSError:
                return
            if msg is not None and msg.get_type() != "BAD_DATA":
                with self._arrived:
                    self._inbox.append(msg)
                    self._arrived.notify_all()

    def recv(self, kind, timeout_s: float = 3.0, condition=None):
        """The next message of ``kind`` (a type name or list) for which ``condition`` holds, or None
        after ``timeout_s`` wall seconds; the messages before it are discarded."""
        kinds = {kind} if isinstance(kind, str) else set(kind)
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while True:
                while self._inbox:
                    msg = self._inbox.popleft()
                    if msg.get_type() in kinds and (condition is None or condition(msg)):
                        return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._arrived.wait(remaining)

    def drain(self) -> None:
        with self._arrived:
            self._inbox.clear()

    def collect(self, kinds, clock_s: float) -> list:
        """Every message of ``kinds`` arriving over the next ``clock_s`` clock seconds."""
        self.drain()
        self.clock.sleep_until(self.clock.now_s() + clock_s)
        with self._arrived:
            out = [m for m in self._inbox if m.get_type() in set(kinds)]
            self._inbox.clear()
        return out

    def heartbeat(self, condition=None, timeout_s: float = 3.0):
        return self.recv("HEARTBEAT", timeout_s, condition)

    def command(self, command: int, *params: float, target_system: int = 1, timeout_s: float = 3.0):
        """Send COMMAND_LONG; the MAV_RESULT of its COMMAND_ACK (None: no answer)."""
        p = list(params) + [0.0] * (7 - len(params))
        with self.send_lock:
            self.conn.mav.command_long_send(target_system, 1, command, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout_s, lambda m: m.command == command)
        return None if ack is None else ack.result

    def setpoint(self, p=None, v=None, a=None, yaw=None, yaw_rate=None, mask=None, frame=mav.MAV_FRAME_LOCAL_NED,
                 target_system=1) -> None:
        mask = mask_of(p, v, a, yaw, yaw_rate) if mask is None else mask
        p, v, a = (x if x is not None else (0.0, 0.0, 0.0) for x in (p, v, a))
        with self.send_lock:
            self.conn.mav.set_position_target_local_ned_send(
                int(self.clock.now_s() * 1000) & 0xFFFFFFFF, target_system, 1, frame, mask, *p, *v, *a,
                0.0 if yaw is None else yaw, 0.0 if yaw_rate is None else yaw_rate)

    def stream(self, setpoint_at, rate_hz: float = 50.0):
        """Send ``setpoint_at(t)`` (keyword arguments of ``setpoint``) every 1/rate_hz clock seconds
        from a thread; returns a function that stops it."""
        stop = threading.Event()

        def loop() -> None:
            t = self.clock.now_s()
            while not stop.is_set():
                self.setpoint(**setpoint_at(t))
                t += 1.0 / rate_hz
                self.clock.sleep_until(t)

        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        self.streams.append((stop, thread))

        def halt() -> None:
            stop.set()
            thread.join(2.0)

        return halt

    def close(self) -> None:
        for stop, thread in self.streams:
            stop.set()
            thread.join(2.0)
        self._closing.set()
        self._reader.join(2.0)
        self.conn.close()


def wait_clock(clock: MonotonicClock, t_s: float) -> None:
    clock.sleep_until(t_s)


def wait_for(predicate, timeout_s: float = 5.0, poll_s: float = 0.002) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


# Light telemetry by default: the tests that measure rates set their own.
LIGHT = dict(local_position_rate_hz=20.0, attitude_quaternion_rate_hz=10.0, odometry_rate_hz=10.0)


@pytest.fixture
def sim():
    made = []

    def make(autopilot: str, speedup: float = SPEEDUP, tcp: bool = False, **config):
        clock = MonotonicClock(speedup=speedup, spin_s=0.0)
        if tcp:
            port = free_port(socket.SOCK_STREAM)
            vehicle = SimulatedVehicle(f"tcpin:127.0.0.1:{port}", autopilot, clock, VehicleConfig(**{**LIGHT, **config}))
            vehicle.start()
            gcs = Gcs(f"tcp:127.0.0.1:{port}", clock)
        else:
            port = free_port()
            gcs = Gcs(f"udpin:127.0.0.1:{port}", clock)
            vehicle = SimulatedVehicle(f"udpout:127.0.0.1:{port}", autopilot, clock, VehicleConfig(**{**LIGHT, **config}))
            vehicle.start()
        made.append((vehicle, gcs))
        assert gcs.heartbeat() is not None, "no heartbeat from the simulated vehicle"
        return vehicle, gcs, clock

    yield make
    for vehicle, gcs in made:
        for stop, thread in gcs.streams:
            stop.set()
        vehicle.stop()
        gcs.close()


def airborne(autopilot: str, mode: str = "offboard", **config) -> dict:
    return dict(start_ned=(0.0, 0.0, -2.0), start_airborne=True, start_armed=True, start_mode=mode, **config)


# ----------------------------------------------------------------------------------------------
# Heartbeat, modes, arming


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_heartbeat_names_the_autopilot_and_its_mode(sim, autopilot):
    vehicle, gcs, _ = sim(autopilot)
    hb = gcs.heartbeat()
    assert hb.get_msgbuf()[0] == 0xFD, "not MAVLink 2"
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.autopilot == AUTOPILOT_FIELD[autopilot]
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert hb.custom_mode == {"px4": 0x00030000, "ardupilot": 0}[autopilot]  # POSCTL / STABILIZE
    assert vehicle.mode == {"px4": "POSCTL", "ardupilot": "STABILIZE"}[autopilot]


def test_px4_custom_mode_packing():
    assert px4_custom_mode(6) == 0x00060000
    assert px4_custom_mode(4, 3) == 0x03040000
    assert px4_custom_mode(4, 6) == 0x06040000


MODE_CASES = {
    # (DO_SET_MODE params, expected result, expected custom_mode or None)
    "px4": [((1, 4, 3), mav.MAV_RESULT_ACCEPTED, 0x03040000),
            ((1, 3, 0), mav.MAV_RESULT_ACCEPTED, 0x00030000),
            ((1, 4, 6), mav.MAV_RESULT_ACCEPTED, 0x06040000),
            ((1, 2, 0), mav.MAV_RESULT_DENIED, None),        # ALTCTL: not simulated
            ((0, 3, 0), mav.MAV_RESULT_DENIED, None)],       # custom mode flag missing
    "ardupilot": [((1, 5), mav.MAV_RESULT_ACCEPTED, 5),
                  ((1, 4), mav.MAV_RESULT_ACCEPTED, 4),
                  ((1, 9), mav.MAV_RESULT_ACCEPTED, 9),
                  ((1, 3), mav.MAV_RESULT_FAILED, None),     # AUTO: not simulated
                  ((1, 0), mav.MAV_RESULT_ACCEPTED, 0)],
}


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_do_set_mode_and_set_mode(sim, autopilot):
    vehicle, gcs, _ = sim(autopilot)
    for params, result, custom in MODE_CASES[autopilot]:
        assert gcs.command(mav.MAV_CMD_DO_SET_MODE, *params) == result, params
        if custom is not None:
            assert gcs.heartbeat(lambda m: m.custom_mode == custom) is not None, (params, hex(custom))
            assert vehicle.custom_mode == custom
    # SET_MODE (11) carries the HEARTBEAT encoding; PX4 acknowledges it as DO_SET_MODE, ArduPilot as 11.
    loiter = {"px4": px4_custom_mode(4, 3), "ardupilot": 5}[autopilot]
    ack_for = {"px4": mav.MAV_CMD_DO_SET_MODE, "ardupilot": mav.MAVLINK_MSG_ID_SET_MODE}[autopilot]
    with gcs.send_lock:
        gcs.conn.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, loiter)
    ack = gcs.recv("COMMAND_ACK", condition=lambda m: m.command == ack_for)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
    assert gcs.heartbeat(lambda m: m.custom_mode == loiter) is not None


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_arming_and_disarming(sim, autopilot):
    vehicle, gcs, _ = sim(autopilot)
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    hb = gcs.heartbeat(lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None and hb.system_status == mav.MAV_STATE_ACTIVE
    assert vehicle.armed
    # Armed in a hold mode on the ground: it stays there.
    assert vehicle.state().on_ground and vehicle.state().position[2] == 0.0
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
    assert gcs.heartbeat(lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    assert not vehicle.armed
    # No arming in the land mode.
    assert gcs.command(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    assert vehicle.mode == LAND_MODE[autopilot]
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REFUSED[autopilot]
    assert not vehicle.armed


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_disarm_in_the_air_needs_force(sim, autopilot):
    vehicle, gcs, clock = sim(autopilot, **airborne(autopilot, mode="loiter"))
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == REFUSED[autopilot]
    assert vehicle.armed
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mav.MAV_RESULT_ACCEPTED
    assert wait_for(lambda: vehicle.state().on_ground, timeout_s=3.0), "a disarmed vehicle falls"


def test_unknown_commands_are_unsupported_and_others_ignored(sim):
    vehicle, gcs, _ = sim("px4")
    assert gcs.command(mav.MAV_CMD_DO_SET_SERVO, 1, 1500) == mav.MAV_RESULT_UNSUPPORTED
    assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == mav.MAV_RESULT_UNSUPPORTED  # PX4
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=7, timeout_s=0.5) is None
    assert not vehicle.armed
    assert gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE) == mav.MAV_RESULT_ACCEPTED
    assert gcs.recv("EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert [c.command for c in vehicle.commands()][:2] == [mav.MAV_CMD_DO_SET_SERVO, mav.MAV_CMD_NAV_TAKEOFF]


# ----------------------------------------------------------------------------------------------
# Telemetry, message intervals, time


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_set_message_interval_changes_the_rates(sim, autopilot):
    # Counted rates at 2x, not 10x: a late loop skips sends more than MAX_BACKLOG_S (0.25 clock s)
    # behind, 25 ms of wall time at 10x, which a busy CI machine exceeded (30 of 50 counted).
    vehicle, gcs, clock = sim(autopilot, speedup=RATE_SPEEDUP, local_position_rate_hz=50.0,
                              attitude_quaternion_rate_hz=50.0, odometry_rate_hz=50.0)
    gcs.drain()
    before = gcs.collect(["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ODOMETRY"], 1.0)
    kinds = [m.get_type() for m in before]
    assert 40 <= kinds.count("LOCAL_POSITION_NED") <= 56
    assert 40 <= kinds.count("ATTITUDE_QUATERNION") <= 56
    if autopilot == "px4":
        assert 40 <= kinds.count("ODOMETRY") <= 56
    else:
        assert kinds.count("ODOMETRY") == 0

    interval = mav.MAV_CMD_SET_MESSAGE_INTERVAL
    assert gcs.command(interval, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000) == mav.MAV_RESULT_ACCEPTED
    assert gcs.command(interval, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1) == mav.MAV_RESULT_ACCEPTED
    odometry = gcs.command(interval, mav.MAVLINK_MSG_ID_ODOMETRY, 40_000)
    assert odometry == {"px4": mav.MAV_RESULT_ACCEPTED, "ardupilot": mav.MAV_RESULT_DENIED}[autopilot]
    assert gcs.command(interval, mav.MAVLINK_MSG_ID_BATTERY_STATUS, 100_000) == mav.MAV_RESULT_DENIED
    assert vehicle.message_interval_s(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == pytest.approx(0.1)
    wait_clock(clock, clock.now_s() + 0.1)
    gcs.drain()
    after = gcs.collect(["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ODOMETRY"], 2.0)
    positions = [m for m in after if m.get_type() == "LOCAL_POSITION_NED"]
    assert 17 <= len(positions) <= 22
    spacing_ms = {b.time_boot_ms - a.time_boot_ms for a, b in zip(positions, positions[1:])}
    assert spacing_ms <= {100, 200}  # on the grid (a late loop may skip one, never bursts)
    assert not [m for m in after if m.get_type() == "ATTITUDE_QUATERNION"]
    odometry_count = len([m for m in after if m.get_type() == "ODOMETRY"])
    assert (40 <= odometry_count <= 55) if autopilot == "px4" else odometry_count == 0
    # 0 restores the default rate.
    assert gcs.command(interval, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 0) == mav.MAV_RESULT_ACCEPTED
    assert gcs.recv("ATTITUDE_QUATERNION") is not None


def test_px4_odometry_frames_and_body_velocity(sim):
    vehicle, gcs, clock = sim("px4", **airborne("px4", start_yaw_rad=math.pi / 2, position_noise_m=0.0,
                                                velocity_noise_m_s=0.0))
    stop = gcs.stream(lambda t: dict(v=(1.0, 0.0, 0.0), yaw=math.pi / 2))  # north, facing east
    wait_clock(clock, clock.now_s() + 2.0)
    gcs.drain()
    odo = gcs.recv("ODOMETRY")
    stop()
    assert odo.frame_id == mav.MAV_FRAME_LOCAL_NED and odo.child_frame_id == mav.MAV_FRAME_BODY_FRD
    # Flying north while facing east: north is the body's left, -y in FRD.
    assert odo.vx == pytest.approx(0.0, abs=0.05) and odo.vy == pytest.approx(-1.0, abs=0.05)
    assert odo.q[0] == pytest.approx(math.cos(math.pi / 4), abs=1e-3)
    assert odo.q[3] == pytest.approx(math.sin(math.pi / 4), abs=1e-3)


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_timesync_is_answered_with_vehicle_boot_time(sim, autopilot):
    vehicle, gcs, clock = sim(autopilot, boot_time_s=0.0)
    with gcs.send_lock:
        gcs.conn.mav.timesync_send(0, 123456789)
    reply = gcs.recv("TIMESYNC", condition=lambda m: m.ts1 == 123456789)
    now = clock.now_s()
    assert reply is not None and reply.tc1 > 0
    assert vehicle.boot_s == 0.0
    assert reply.tc1 * 1e-9 + vehicle.boot_s == pytest.approx(now, abs=0.3)
    # With boot_time_s = 0 and a shared epoch, time since boot is the shared clock's time.
    shared = MonotonicClock(speedup=clock.speedup, epoch_s=clock.epoch_s)
    gcs.drain()
    position = gcs.recv("LOCAL_POSITION_NED")
    assert position.time_boot_ms * 1e-3 == pytest.approx(shared.now_s(), abs=0.3)


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_camera_trigger_times_are_capture_times_on_the_clock(sim, autopilot):
    vehicle, gcs, clock = sim(autopilot, speedup=RATE_SPEEDUP, camera_rate_hz=10.0)  # counted: see above
    gcs.drain()
    triggers = []
    end = clock.now_s() + 1.5
    while clock.now_s() < end:
        msg = gcs.recv("CAMERA_TRIGGER", timeout_s=1.0)
        if msg is not None:
            triggers.append((msg, clock.now_s()))
    assert 13 <= len(triggers) <= 17
    seqs = [m.seq for m, _ in triggers]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    for (a, _), (b, _) in zip(triggers, triggers[1:]):
        assert b.time_usec - a.time_usec == 100_000
    for msg, received_s in triggers:
        captured_s = vehicle.boot_s + msg.time_usec * 1e-6
        assert received_s - 0.3 <= captured_s <= received_s + 1e-3
    frames = {f.seq: f for f in vehicle.camera_frames()}
    assert all(frames[m.seq].time_usec == m.time_usec for m, _ in triggers)


# ----------------------------------------------------------------------------------------------
# Setpoint modes and following setpoints


def test_px4_offboard_needs_a_setpoint_stream_first(sim):
    vehicle, gcs, clock = sim("px4")
    offboard = (mav.MAV_CMD_DO_SET_MODE, 1, 6)
    assert gcs.command(*offboard) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    ground = lambda t: dict(p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0))  # noqa: E731
    stop = gcs.stream(ground, rate_hz=1.0)  # too slow
    wait_clock(clock, clock.now_s() + 2.5)
    assert gcs.command(*offboard) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    stop()
    wait_clock(clock, clock.now_s() + 1.0)
    t0 = clock.now_s()
    gcs.stream(ground, rate_hz=10.0)
    wait_clock(clock, t0 + 0.4)
    assert gcs.command(*offboard) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # not yet a second
    wait_clock(clock, t0 + 1.4)
    assert gcs.command(*offboard) == mav.MAV_RESULT_ACCEPTED
    assert gcs.heartbeat(lambda m: m.custom_mode == 0x00060000) is not None
    assert vehicle.mode == "OFFBOARD"


def test_px4_armed_in_offboard_climbs_from_the_ground_and_disarmed_sits(sim):
    vehicle, gcs, clock = sim("px4")
    gcs.stream(lambda t: dict(p=(0.0, 0.0, -1.5), v=(0.0, 0.0, 0.0)))
    wait_clock(clock, clock.now_s() + 1.3)
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 6) == mav.MAV_RESULT_ACCEPTED
    wait_clock(clock, clock.now_s() + 1.0)
    assert vehicle.state().on_ground and vehicle.state().position[2] == 0.0  # disarmed: does not move
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert wait_for(lambda: abs(vehicle.state().position[2] + 1.5) < 0.05, timeout_s=6.0 / SPEEDUP + 2.0)
    assert not vehicle.state().on_ground


def test_ardupilot_takes_off_in_guided_to_param7_and_holds(sim):
    vehicle, gcs, clock = sim("ardupilot")
    takeoff = (mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED
    assert gcs.command(*takeoff) == mav.MAV_RESULT_FAILED  # not armed
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    # Setpoints on the ground are not flown before the take-off.
    for _ in range(5):
        gcs.setpoint(p=(0.0, 0.0, -3.0), v=(0.0, 0.0, 0.0))
    wait_clock(clock, clock.now_s() + 1.0)
    assert vehicle.state().on_ground
    assert gcs.command(*takeoff) == mav.MAV_RESULT_ACCEPTED
    assert gcs.recv("EXTENDED_SYS_STATE", condition=lambda m: m.landed_state == mav.MAV_LANDED_STATE_TAKEOFF)
    assert wait_for(lambda: abs(vehicle.state().position[2] + 2.0) < 0.05 and abs(vehicle.state().velocity[2]) < 0.1,
                    timeout_s=2.0)
    t = clock.now_s()
    samples = []
    while clock.now_s() < t + 1.0:
        samples.append(vehicle.state().position)
        time.sleep(0.005)
    assert all(abs(p[2] + 2.0) < 0.06 and math.hypot(p[0], p[1]) < 0.01 for p in samples)
    assert vehicle.mode == "GUIDED"
    assert gcs.command(*takeoff) == mav.MAV_RESULT_FAILED  # already flying
    assert gcs.recv("EXTENDED_SYS_STATE", condition=lambda m: m.landed_state == mav.MAV_LANDED_STATE_IN_AIR)


@pytest.mark.parametrize("autopilot", PERSONAS)
@pytest.mark.parametrize("with_acceleration", [True, False], ids=["pva-yaw-2048", "pv-yaw"])
def test_follows_a_moving_setpoint(sim, autopilot, with_acceleration):
    vehicle, gcs, clock = sim(autopilot, **airborne(autopilot))
    t0 = clock.now_s() + 0.05
    speed, yaw = 1.0, 0.5

    def reference(t):
        s = max(0.0, t - t0)
        return dict(p=(speed * s, 0.3 * s, -2.0), v=(speed, 0.3, 0.0),
                    a=(0.0, 0.0, 0.0) if with_acceleration else None, yaw=yaw)

    gcs.stream(reference)
    if with_acceleration:
        assert gcs.recv("HEARTBEAT") is not None
        assert vehicle.setpoint_log()[-1][1].type_mask == 2048
    wait_clock(clock, t0 + 4.0)
    state = vehicle.state()
    ref = reference(state.t_s - vehicle.config.latency_s)
    # On a busy machine the stream's thread sends late, each setpoint still for its own time:
    # the vehicle then follows a reference that much behind. Measured, from the setpoints'
    # arrival against the time their position stands for (x = speed (t - t0)), over the last second.
    log = vehicle.setpoint_log()
    late_s = max([0.0] + [t_arrival - (t0 + sp.position[0] / speed) for t_arrival, sp in log
                          if t_arrival >= state.t_s - 1.0])
    slack_m = math.hypot(speed, 0.3) * late_s
    assert state.mode == SETPOINT_MODE[autopilot]
    assert math.dist(state.position, ref["p"]) < 0.15 + slack_m, f"setpoints up to {late_s * 1e3:.0f} ms late"
    assert math.dist(state.velocity, ref["v"]) < 0.1
    assert state.yaw == pytest.approx(yaw, abs=0.02)
    last_setpoint = log[-1][1]
    assert math.dist(state.position, last_setpoint.position) < 0.15 + slack_m
    # Telemetry reports the same state, with small noise. The report was sent after the drain
    # began (what was sent before, the drain read); the vehicle flew on from then until ``now``,
    # by more on a machine that stalls us in between (0.15 m once, in a CI run with heavy steal).
    t_drain = clock.now_s()
    gcs.drain()
    lpn = gcs.recv("LOCAL_POSITION_NED")
    now = vehicle.state()
    flown_m = math.hypot(speed, 0.3) * max(0.0, now.t_s - t_drain)
    assert math.dist((lpn.x, lpn.y, lpn.z), now.position) < 0.1 + 0.05 * speed + flown_m
    quat = gcs.recv("ATTITUDE_QUATERNION")
    assert quat.q1 == pytest.approx(math.cos(yaw / 2), abs=1e-3) and quat.q4 == pytest.approx(math.sin(yaw / 2), abs=1e-3)
    assert quat.q2 == 0.0 and quat.q3 == 0.0  # level (tilt=False)


def test_px4_offboard_loss_switches_to_position_mode_and_holds(sim):
    vehicle, gcs, clock = sim("px4", **airborne("px4"))
    t0 = clock.now_s()
    stop = gcs.stream(lambda t: dict(p=(t - t0, 0.0, -2.0), v=(1.0, 0.0, 0.0)))
    wait_clock(clock, t0 + 2.0)
    stop()
    last_s = vehicle.setpoint_log()[-1][0]
    wait_clock(clock, last_s + 0.7)
    assert vehicle.mode == "OFFBOARD"
    assert wait_for(lambda: vehicle.mode == "POSCTL", timeout_s=1.0)
    switched_s = vehicle.state().t_s
    assert 0.95 <= switched_s - last_s <= 1.4
    assert gcs.heartbeat(lambda m: m.custom_mode == 0x00030000) is not None
    wait_clock(clock, switched_s + 2.5)
    held = vehicle.state()
    assert abs(held.velocity).max() < 0.05
    wait_clock(clock, clock.now_s() + 1.0)
    assert math.dist(vehicle.state().position, held.position) < 0.03
    assert held.position[2] == pytest.approx(-2.0, abs=0.1)


def test_ardupilot_guided_timeout_stops_and_holds_in_guided(sim):
    vehicle, gcs, clock = sim("ardupilot", **airborne("ardupilot", mode="guided"))
    t0 = clock.now_s()
    stop = gcs.stream(lambda t: dict(p=(t - t0, 0.0, -2.0), v=(1.0, 0.0, 0.0)))
    wait_clock(clock, t0 + 2.0)
    stop()
    last_s = vehicle.setpoint_log()[-1][0]
    x_last = vehicle.state().position[0]
    # Until GUID_TIMEOUT it keeps flying the propagated target ...
    wait_clock(clock, last_s + 2.5)
    flying = vehicle.state()
    assert flying.velocity[0] == pytest.approx(1.0, abs=0.15)
    assert flying.position[0] - x_last > 2.0
    assert vehicle.mode == "GUIDED"
    # ... then it brakes and holds, still in GUIDED.
    wait_clock(clock, last_s + 3.0 + 2.5)
    held = vehicle.state()
    assert abs(held.velocity).max() < 0.05
    assert held.mode == "GUIDED"
    assert held.position[0] - x_last < 3.0 + 1.0
    wait_clock(clock, clock.now_s() + 1.0)
    assert math.dist(vehicle.state().position, held.position) < 0.03


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_type_mask_handling(sim, autopilot):
    vehicle, gcs, clock = sim(autopilot, **airborne(autopilot))
    # Position with z ignored, plus a velocity.
    stop = gcs.stream(lambda t: dict(p=(5.0, 0.0, 0.0), v=(0.5, 0.0, 0.0), mask=MASK_Z | MASK_ACCELERATION | MASK_YAW
                                     | MASK_YAW_RATE))
    wait_clock(clock, clock.now_s() + 1.0)
    stop()
    setpoint = vehicle.setpoint_log()[-1][1]
    if autopilot == "ardupilot":  # one ignored axis drops the whole position
        assert setpoint.position == (None, None, None)
    else:  # PX4 keeps the axes it was given
        assert setpoint.position == (5.0, 0.0, None)
    assert setpoint.velocity == (0.5, 0.0, 0.0)
    assert setpoint.acceleration == (None, None, None) and setpoint.yaw is None
    counts = vehicle.setpoint_counts()
    assert counts.rejected == 0 and counts.accepted == counts.received > 0

    # Position only with y ignored; position + acceleration without velocity.
    gcs.setpoint(p=(1.0, 1.0, -2.0), mask=MASK_Y | MASK_VELOCITY | MASK_ACCELERATION | MASK_YAW | MASK_YAW_RATE)
    gcs.setpoint(p=(1.0, 1.0, -2.0), a=(0.0, 0.0, 0.0))
    # Another frame, and a setpoint addressed to another system.
    gcs.setpoint(p=(1.0, 1.0, -2.0), v=(0.0, 0.0, 0.0), frame=mav.MAV_FRAME_BODY_NED)
    gcs.setpoint(p=(1.0, 1.0, -2.0), v=(0.0, 0.0, 0.0), target_system=9)
    assert wait_for(lambda: vehicle.setpoint_counts().received == counts.received + 4, timeout_s=2.0)
    after = vehicle.setpoint_counts()
    if autopilot == "ardupilot":
        assert after.rejected_by_reason == {"mask": 2, "frame": 1, "target": 1}
        assert vehicle.mode == "GUIDED"  # an invalid setpoint stops it: it brakes and holds
        wait_clock(clock, clock.now_s() + 2.0)
        assert abs(vehicle.state().velocity).max() < 0.05
    else:
        assert after.rejected_by_reason == {"frame": 1, "target": 1}
        assert vehicle.setpoint_log()[-1][1].position == (1.0, 1.0, -2.0)  # p + a is fine for PX4
    assert after.accepted + after.rejected == after.received


def test_ardupilot_ignores_setpoints_outside_guided_and_from_other_systems(sim):
    vehicle, gcs, clock = sim("ardupilot", setpoint_system=42)
    gcs.setpoint(p=(0.0, 0.0, -1.0), v=(0.0, 0.0, 0.0))  # STABILIZE: ignored
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 4) == mav.MAV_RESULT_ACCEPTED
    gcs.setpoint(p=(0.0, 0.0, -1.0), v=(0.0, 0.0, 0.0))  # from system 255, not 42
    assert wait_for(lambda: vehicle.setpoint_counts().received == 2, timeout_s=2.0)
    assert vehicle.setpoint_counts().rejected_by_reason == {"mode": 1, "system": 1}
    assert vehicle.setpoint_log() == []


def test_the_first_sender_becomes_the_executor(sim):
    vehicle, gcs, clock = sim("px4")
    gcs.setpoint(p=(0.0, 0.0, -1.0), v=(0.0, 0.0, 0.0))
    assert wait_for(lambda: vehicle.setpoint_counts().accepted == 1, timeout_s=2.0)
    host, port = next(iter(gcs.conn.clients))  # the vehicle's (udpout) socket, as the GCS heard it
    intruder = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=254, source_component=191)
    try:
        intruder.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask_of(p=1, v=1),
                                                        5, 5, -5, 0, 0, 0, 0, 0, 0, 0, 0)
        assert wait_for(lambda: vehicle.setpoint_counts().received == 2, timeout_s=2.0)
        assert vehicle.setpoint_counts().rejected_by_reason == {"system": 1}
        assert [sp.source for _, sp in vehicle.setpoint_log()] == [(255, 191)]
    finally:
        intruder.close()


# ----------------------------------------------------------------------------------------------
# Dynamics


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_acceleration_jerk_and_velocity_limits_hold_in_the_true_state(sim, autopilot):
    limits = dict(max_velocity_m_s=(3.0, 3.0, 1.5), max_acceleration_m_s2=(2.0, 2.0, 1.0),
                  max_jerk_m_s3=(5.0, 5.0, 4.0))
    vehicle, gcs, clock = sim(autopilot, **airborne(autopilot, **limits))
    gcs.stream(lambda t: dict(p=(20.0, -10.0, -6.0), v=(0.0, 0.0, 0.0)))  # a big step
    samples = []
    end = clock.now_s() + 4.0
    while clock.now_s() < end:
        samples.append(vehicle.state())
        time.sleep(0.0005)
    v_max, a_max, j_max = (limits[k] for k in ("max_velocity_m_s", "max_acceleration_m_s2", "max_jerk_m_s3"))
    for s in samples:
        for i in range(3):
            assert abs(s.acceleration[i]) <= a_max[i] + 1e-9
            assert abs(s.velocity[i]) <= v_max[i] + 1e-9
    steepest = [0.0, 0.0, 0.0]
    for s0, s1 in zip(samples, samples[1:]):
        if s1.t_s > s0.t_s:
            for i in range(3):
                jerk = abs(s1.acceleration[i] - s0.acceleration[i]) / (s1.t_s - s0.t_s)
                assert jerk <= j_max[i] + 1e-6
                steepest[i] = max(steepest[i], jerk)
    # The limits were reached, so the checks above meant something.
    assert max(abs(s.acceleration[0]) for s in samples) > 0.95 * a_max[0]
    assert max(abs(s.velocity[0]) for s in samples) > 0.95 * v_max[0]
    assert steepest[0] > 0.5 * j_max[0]


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_land_descends_touches_down_and_disarms(sim, autopilot):
    vehicle, gcs, clock = sim(autopilot, **airborne(autopilot, mode="loiter", auto_disarm_s=1.0))
    assert gcs.command(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    assert vehicle.mode == LAND_MODE[autopilot]
    t0 = clock.now_s()
    wait_clock(clock, t0 + 1.5)
    assert vehicle.state().velocity[2] == pytest.approx(0.5, abs=0.05)
    assert gcs.recv("EXTENDED_SYS_STATE", condition=lambda m: m.landed_state == mav.MAV_LANDED_STATE_LANDING)
    assert wait_for(lambda: vehicle.state().on_ground, timeout_s=5.0 / SPEEDUP + 2.0)
    touchdown_s = vehicle.state().t_s
    assert 3.5 <= touchdown_s - t0 <= 5.5
    assert wait_for(lambda: not vehicle.armed, timeout_s=3.0)
    assert vehicle.state().t_s - touchdown_s == pytest.approx(1.0, abs=0.3)
    assert gcs.recv("STATUSTEXT", condition=lambda m: "Disarmed" in m.text) is not None
    assert gcs.heartbeat(lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED) is not None


def test_speedup_runs_the_scenario_faster_than_real_time(sim):
    speedup = 5.0
    vehicle, gcs, clock = sim("ardupilot", speedup=speedup, local_position_rate_hz=10.0)
    gcs.drain()
    wall0 = time.monotonic()
    first = gcs.recv("LOCAL_POSITION_NED")
    heartbeats = 0
    while True:
        msg = gcs.recv(["LOCAL_POSITION_NED", "HEARTBEAT"])
        assert msg is not None
        if msg.get_type() == "HEARTBEAT":
            heartbeats += 1
        elif msg.time_boot_ms - first.time_boot_ms >= 10_000:
            break
    wall = time.monotonic() - wall0
    assert 10.0 / speedup * 0.85 <= wall <= 10.0 / speedup * 1.4
    assert 9 <= heartbeats <= 11


# ----------------------------------------------------------------------------------------------
# Links, the process, configuration


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_tcp_link_and_reconnect(sim, autopilot):
    vehicle, gcs, clock = sim(autopilot, tcp=True)
    assert gcs.heartbeat().autopilot == AUTOPILOT_FIELD[autopilot]
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    port = int(vehicle.connection.rsplit(":", 1)[1])
    gcs.close()
    time.sleep(0.1)
    again = Gcs(f"tcp:127.0.0.1:{port}", clock)
    try:
        assert again.heartbeat(lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED) is not None
        assert again.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
    finally:
        again.close()


def subprocess_env() -> dict:
    """The child sees the package this test process imports (installed, or the source tree with
    DIFFWAM_CORE_LIBRARY when the caller set PYTHONPATH): never the bare tree, which has no core."""
    return dict(os.environ)


@pytest.mark.parametrize("autopilot,signum", [("px4", signal.SIGTERM), ("ardupilot", signal.SIGINT)])
def test_process_sends_heartbeats_and_exits_cleanly_on_signal(autopilot, signum):
    clock = MonotonicClock(speedup=4.0, spin_s=0.0)
    port = free_port()
    gcs = Gcs(f"udpin:127.0.0.1:{port}", clock)
    process = subprocess.Popen(
        [sys.executable, "-m", "diffwam_exec.sim.vehicle", "--connect", f"udpout:127.0.0.1:{port}",
         "--autopilot", autopilot, "--speedup", "4", "--epoch", repr(clock.epoch_s)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=subprocess_env())
    try:
        hb = gcs.heartbeat(timeout_s=20.0)
        assert hb is not None, process.stderr.read() if process.poll() is not None else "no heartbeat"
        assert hb.autopilot == AUTOPILOT_FIELD[autopilot]
        assert gcs.heartbeat(timeout_s=2.0) is not None  # it keeps beating (4 Hz in wall time)
        process.send_signal(signum)
        out, err = process.communicate(timeout=10)
        assert process.returncode == 0, err
        assert out.startswith("sim_vehicle ready:")
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        gcs.close()


def test_process_exits_after_duration_on_a_tcp_server():
    port = free_port(socket.SOCK_STREAM)
    started = time.monotonic()
    process = subprocess.Popen(
        [sys.executable, "-m", "diffwam_exec.sim.vehicle", "--connect", f"tcpin:127.0.0.1:{port}",
         "--autopilot", "ardupilot", "--speedup", "10", "--duration", "5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=subprocess_env())
    try:
        assert process.stdout.readline().startswith("sim_vehicle ready:")  # listening from here on
        gcs = Gcs(f"tcp:127.0.0.1:{port}", MonotonicClock(speedup=10.0, spin_s=0.0))
        try:
            assert gcs.heartbeat(timeout_s=5.0).autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        finally:
            gcs.close()
        assert process.wait(timeout=10) == 0, process.stderr.read()
        assert time.monotonic() - started < 8.0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


@pytest.mark.parametrize("argv", [["--speedup", "-1"], ["--start-mode", "acro"], ["--autopilot", "inav"],
                                  ["--position-rate", "-5"], ["--start-ned", "0,0"]])
def test_cli_rejects_bad_arguments(argv, capsys):
    try:
        status = main(["--connect", f"udpout:127.0.0.1:{free_port()}", *argv])
    except SystemExit as exit_:  # argparse's own errors
        status = exit_.code
    assert status == 2
    assert "error" in capsys.readouterr().err


@pytest.mark.parametrize("config", [
    dict(physics_rate_hz=0.0), dict(local_position_rate_hz=-1.0), dict(max_jerk_m_s3=(1.0, 2.0)),
    dict(tracking_zeta=0.0), dict(latency_s=float("nan")), dict(start_airborne=True, start_ned=(0, 0, -2)),
    dict(start_ned=(0, 0, -2)), dict(start_airborne=True, start_armed=True), dict(setpoint_system=0),
    dict(auto_disarm_s=-1.0), dict(system_id=300),
])
def test_bad_config_is_an_invalid_argument(config):
    with pytest.raises(InvalidArgumentError):
        VehicleConfig(**config)


def test_bad_vehicle_arguments_are_invalid_arguments():
    clock = MonotonicClock()
    url = f"udpout:127.0.0.1:{free_port()}"
    with pytest.raises(InvalidArgumentError, match="autopilot"):
        SimulatedVehicle(url, "inav", clock)
    with pytest.raises(InvalidArgumentError, match="mode"):
        SimulatedVehicle(url, "px4", clock, VehicleConfig(start_mode="acro"))
    with pytest.raises(InvalidArgumentError, match="clock"):
        SimulatedVehicle(url, "px4", object())
    with pytest.raises(InvalidArgumentError, match="boot_time_s"):
        SimulatedVehicle(url, "px4", clock, VehicleConfig(boot_time_s=clock.now_s() + 100.0))


def test_attitude_is_level_by_default_and_tilts_on_request():
    q, rates = attitude_of((3.0, 1.0, 0.0), 0.4, yaw_rate_rad_s=0.2)
    assert q == pytest.approx((math.cos(0.2), 0.0, 0.0, math.sin(0.2)))
    assert rates == (0.0, 0.0, 0.2)
    # Accelerating north while facing north: nose down by atan(a / g), no roll.
    (w, x, y, z), _ = attitude_of((1.0, 0.0, 0.0), 0.0, tilt=True)
    pitch = math.asin(2.0 * (w * y - z * x))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    assert pitch == pytest.approx(-math.atan2(1.0, 9.80665), abs=1e-9)
    assert roll == pytest.approx(0.0, abs=1e-12)
    # Accelerating east while facing east: the same pitch, and the yaw is kept.
    (w, x, y, z), _ = attitude_of((0.0, 1.0, 0.0), math.pi / 2, tilt=True)
    assert math.asin(2.0 * (w * y - z * x)) == pytest.approx(-math.atan2(1.0, 9.80665), abs=1e-9)
    assert math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)) == pytest.approx(math.pi / 2)
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)


@pytest.mark.parametrize("autopilot", PERSONAS)
def test_while_the_ekf_settles_arming_and_the_setpoint_mode_are_refused_for_now(sim, autopilot):
    """``ekf_settling_s``: as the autopilots do until their estimator and GPS checks pass, for
    that long after boot arming and OFFBOARD/GUIDED are refused with the "not now" result, and a
    STATUSTEXT says why; afterwards the same commands pass."""
    vehicle, gcs, clock = sim(autopilot, ekf_settling_s=3.0)
    with gcs.send_lock:
        gcs.conn.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    text = gcs.recv("STATUSTEXT", 3.0, lambda m: "settled" in m.text)  # the reason, then the answer
    assert text is not None and ("PreArm: EKF" if autopilot == "ardupilot" else "ekf2") in text.text
    ack = gcs.recv("COMMAND_ACK", 3.0, lambda m: m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack is not None and ack.result == REFUSED[autopilot]
    if autopilot == "ardupilot":
        guided = (mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        assert gcs.command(*guided) == REFUSED[autopilot]
    assert not vehicle.armed
    wait_clock(clock, 3.2)
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED and vehicle.armed


def test_commands_acknowledged_in_progress_get_their_result_later(sim):
    """``ack_in_progress_s``: arming is acknowledged IN_PROGRESS at once and ACCEPTED that long
    after; a command outside the set (SET_MESSAGE_INTERVAL) is answered at once."""
    vehicle, gcs, clock = sim("ardupilot", ack_in_progress_s=1.0)
    gcs.drain()
    t_sent = clock.now_s()
    with gcs.send_lock:
        gcs.conn.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    acks = []
    while len(acks) < 2 and clock.now_s() < t_sent + 4.0:
        ack = gcs.recv("COMMAND_ACK", 3.0, lambda m: m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM)
        if ack is not None:
            acks.append((clock.now_s() - t_sent, ack.result))
    assert [result for _, result in acks] == [mav.MAV_RESULT_IN_PROGRESS, mav.MAV_RESULT_ACCEPTED]
    assert acks[0][0] < 0.5 and 0.9 <= acks[1][0] < 2.0
    assert gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 1e5) == mav.MAV_RESULT_ACCEPTED
