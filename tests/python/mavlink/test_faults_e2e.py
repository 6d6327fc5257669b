"""Faults and security end to end, against the simulated vehicle over loopback: a source that
crashes, hangs and answers with a heavy tail; the link going away and coming back; the
executor killed with SIGKILL and restarted; MAVLink 2 signing; senders not on the allowlist;
malformed and truncated frames."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink import mavutil

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.record.flight_record import read_record
from diffwam_exec.mavlink.exit_codes import EXIT_MODE_REFUSED, EXIT_NO_HEARTBEAT, EXIT_OK
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.record.recorder import ESTIMATE, FALLBACK, LINK, PLAN, REQUEST
from diffwam_exec.sources import ScriptedSource
from mavlink_harness import SPEEDUP, Flight, config, free_port, start_vehicle, stop

pytestmark = [pytest.mark.e2e]

mavlink = mavutil.mavlink


class Misbehaving:
    """Request 2 raises, request 4 never returns, every 5th from 6 on answers in 3 s (a heavy
    tail), the rest answer normally."""

    def __init__(self) -> None:
        self.inner = ScriptedStageSource(ScriptedSource(1))
        self.calls = 0
        self.release = threading.Event()

    def request(self, image, t_capture_s, condition):
        self.calls += 1
        n = self.calls
        result = self.inner.request(image, t_capture_s, condition)
        if n == 2:
            raise RuntimeError("model server crashed")
        if n == 4:
            self.release.wait()  # hangs until the test ends
        if n >= 6 and n % 5 == 0:
            from dataclasses import replace

            timings = dict(result.stage_timings_s)
            timings["backbone"] += 3.0 - result.latency_s
            return replace(result, latency_s=3.0, stage_timings_s=timings)
        return result


def test_a_crashing_hanging_slow_source_never_stops_the_flight():
    source = Misbehaving()
    flight = Flight("px4", config(), source=source, max_duration_s=120.0)
    try:
        code = flight.run()
    finally:
        source.release.set()
    records = {m["request_id"]: m for _, m in flight.recorder.on(REQUEST)}
    assert code == EXIT_OK, flight.output()  # the mission still completes
    crashed = records[1]
    assert crashed["outcome"] == "unfinished" and "model server crashed" in crashed["reason"]
    hung = records[3]
    assert hung["outcome"] == "unfinished" and hung["reason"] == "timeout"
    assert records[4]["outcome"] in ("accepted", "superseded")  # answered despite the hung call
    slow = [r for i, r in records.items() if i >= 5 and (i + 1) % 5 == 0]
    assert slow and all(r["outcome"] in ("accepted", "missed_handoff", "superseded") for r in slow)


def test_the_link_going_away_and_coming_back():
    flight = Flight("px4", config(reengage=True), max_duration_s=120.0)

    def cut():
        time.sleep(14.0 / SPEEDUP)
        flight.relay.drop_telemetry.set()
        flight.relay.drop_commands.set()
        time.sleep(3.0 / SPEEDUP)  # 3 s of clock time: PX4's 1 s offboard loss has acted
        flight.relay.drop_telemetry.clear()
        flight.relay.drop_commands.clear()

    threading.Thread(target=cut, daemon=True).start()
    code = flight.run()
    events = [m["event"] for _, m in flight.recorder.on(LINK)]
    assert "telemetry_lost" in events and "telemetry_restored" in events
    assert events.count("engaged") >= 2 and "disengaged" in events, events  # PX4 fell back; re-engaged
    assert "requesting the setpoint mode again" in flight.output()
    assert [m for _, m in flight.recorder.on(FALLBACK) if m["event"] == "entered"]
    assert code == EXIT_OK, flight.output()


def test_a_restart_after_sigkill_starts_from_a_safe_hold_and_never_reuses_an_old_plan(tmp_path):
    clock = MonotonicClock()
    port = free_port()
    vehicle = start_vehicle("px4", f"udpout:127.0.0.1:{port}", clock)
    command = [sys.executable, "-m", "diffwam_exec.cli", "--mavlink", f"udpin:127.0.0.1:{port}", "--quiet"]
    try:
        first = subprocess.Popen(command + ["--record", str(tmp_path / "first.mcap")], stdout=subprocess.PIPE,
                                 text=True)
        for line in first.stdout:
            if "follows the executor" in line:
                break
        time.sleep(4.0)
        first.send_signal(signal.SIGKILL)
        first.wait()
        time.sleep(1.5)  # PX4's offboard loss: the vehicle brakes and holds in POSCTL
        second = subprocess.Popen(command + ["--record", str(tmp_path / "second.mcap"), "--duration", "6"],
                                  stdout=subprocess.PIPE, text=True)
        out, _ = second.communicate(timeout=60)
    finally:
        stop(vehicle)
    old = read_record(tmp_path / "first.mcap")
    new = read_record(tmp_path / "second.mcap")
    assert not old.complete and new.complete
    assert len([m for _, m in old.on(PLAN) if m["why"] == "handoff"]) >= 2  # it was flying proposals
    plans = [m for _, m in new.on(PLAN)]
    assert plans[0]["why"] == "initial"
    start = np.array(plans[0]["p_ned"][0])
    first_estimate = np.array(new.on(ESTIMATE)[0][1]["s"][:3])
    assert np.linalg.norm(start - first_estimate) < 0.3  # a hold where the vehicle is
    assert np.allclose(plans[0]["v_ned"][-1], 0.0, atol=1e-9)  # that ends at rest
    # Every later plan comes from the new process's own requests.
    new_requests = {m["request_id"] for _, m in new.on(REQUEST)}
    assert all(m["request_id"] in new_requests for m in plans[1:] if m["why"] == "handoff")
    assert "follows the executor" in out


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "signing.key"
    path.write_text(os.urandom(32).hex() + "\n")
    path.chmod(0o600)
    return path


def test_signed_link_flies_and_an_unsigned_executor_is_ignored_by_a_vehicle_requiring_signing(key_file):
    from diffwam_exec.mavlink.signing import read_signing_key

    key = read_signing_key(key_file)
    vehicle_args = ("--signing-key", str(key_file), "--require-signing")
    signed = Flight("px4", config(), max_duration_s=8.0, vehicle_args=vehicle_args, signing_key=key,
                    require_signing=True)
    signed.run()
    assert "follows the executor" in signed.output()
    assert signed.executor.summary["outcomes"]["accepted"] >= 2
    unsigned = Flight("px4", config(), max_duration_s=8.0, vehicle_args=vehicle_args)
    assert unsigned.run() == EXIT_MODE_REFUSED  # its OFFBOARD request never reached the vehicle
    assert "not acknowledged" in unsigned.output()


def test_an_executor_requiring_signing_hears_no_unsigned_autopilot(key_file):
    from diffwam_exec.mavlink.signing import read_signing_key

    flight = Flight("px4", config(heartbeat_timeout_s=2.0), signing_key=read_signing_key(key_file),
                    require_signing=True)
    assert flight.run() == EXIT_NO_HEARTBEAT
    assert flight.link.rejected["bad_signature_or_unsigned"] > 0


def test_a_key_file_readable_by_others_or_malformed_is_refused(tmp_path):
    from diffwam_exec.errors import InvalidArgumentError
    from diffwam_exec.mavlink.signing import read_signing_key

    loose = tmp_path / "loose.key"
    loose.write_text("00" * 32)
    loose.chmod(0o644)
    with pytest.raises(InvalidArgumentError, match="chmod 600"):
        read_signing_key(loose)
    short = tmp_path / "short.key"
    short.write_text("abcd")
    short.chmod(0o600)
    with pytest.raises(InvalidArgumentError, match="64 hex"):
        read_signing_key(short)


class Impostor:
    """Another 'autopilot' (system 2) on the same link: heartbeats, telemetry far away, ACKs
    for everything, and garbage and truncated frames between them."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=2, source_component=1)
        self.raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.received = 0  # bytes the executor sent to either of its sockets
        self.port = port
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        rng = np.random.default_rng(0)
        t0 = time.monotonic()
        while not self.stop.is_set():
            t_ms = int((time.monotonic() - t0) * 1000)
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                         mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16, mavlink.MAV_STATE_ACTIVE)
            self.conn.mav.local_position_ned_send(t_ms, 100.0, 100.0, -50.0, 0, 0, 0)
            self.conn.mav.command_ack_send(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED)
            frame = self.conn.mav.local_position_ned_encode(t_ms, 1.0, 2.0, 3.0, 0, 0, 0).pack(self.conn.mav)
            self.raw.sendto(frame[: len(frame) // 2], ("127.0.0.1", self.port))  # truncated
            self.raw.sendto(bytes(rng.integers(0, 256, 64, dtype=np.uint8)), ("127.0.0.1", self.port))  # garbage
            self.raw.sendto(b"\xfd" + bytes(rng.integers(0, 256, 20, dtype=np.uint8)), ("127.0.0.1", self.port))
            time.sleep(0.05)
            for sock in (self.conn.port, self.raw):
                sock.setblocking(False)
                try:
                    while True:
                        self.received += len(sock.recv(65535))
                except (BlockingIOError, OSError):
                    pass

    def close(self) -> None:
        self.stop.set()
        self.thread.join(1.0)
        self.conn.close()
        self.raw.close()


def test_senders_off_the_allowlist_and_malformed_frames_change_nothing():
    flight = Flight("px4", config(), max_duration_s=10.0, allowed_ids=[(1, 1)])
    impostor = Impostor(int(flight.link.url.rsplit(":", 1)[1]))
    try:
        flight.run()
    finally:
        impostor.close()
    assert flight.link.autopilot.system_id == 1
    assert flight.link.rejected["unexpected_sender"] > 10
    assert impostor.received == 0  # udpin answers the pinned autopilot only (issue 19)
    assert flight.link.rejected["malformed"] > 0
    assert "OFFBOARD accepted" in flight.output()  # the impostor's DENIED ACKs did not count
    positions = np.array([m["s"][:3] for _, m in flight.recorder.on(ESTIMATE)])
    assert np.all(np.abs(positions[:, 0]) < 20.0)  # the impostor's telemetry (100 m north) never got in
    assert flight.executor.summary["outcomes"]["accepted"] >= 2
