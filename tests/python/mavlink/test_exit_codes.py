"""Every documented exit code of ``diffwam-exec`` (README, ``mavlink.exit_codes.EXIT_*``), each with
its message and, once a flight has started, its summary table: 0 and 1 are in
test_mavlink_e2e.py and test_frames.py, 2 in test_loader_and_cli.py, 6 in test_faults_e2e.py;
here are 3 (no heartbeat, and a link that cannot be opened), 4, 5 and 130."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.mavlink.executor import MavlinkExecutor
from diffwam_exec.mavlink.exit_codes import (
    EXIT_ESTIMATE_LOST,
    EXIT_INTERRUPTED,
    EXIT_NO_ESTIMATE,
    EXIT_NO_HEARTBEAT,
)
from diffwam_exec.mavlink.link import AutopilotLink
from mavlink_harness import SPEEDUP, Flight, config, free_port

pytestmark = [pytest.mark.e2e]

mavlink = mavutil.mavlink


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "diffwam_exec.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_a_refused_tcp_connection_is_exit_3_with_the_reason():
    with_nothing_listening = _cli("--mavlink", f"tcp:127.0.0.1:{free_port()}", "--quiet")
    assert with_nothing_listening.returncode == EXIT_NO_HEARTBEAT
    assert "cannot open the link" in with_nothing_listening.stdout and "refused" in with_nothing_listening.stdout
    assert "Traceback" not in with_nothing_listening.stderr


def test_a_missing_serial_device_is_exit_3_with_the_reason():
    missing = _cli("--mavlink", "/dev/ttyDIFFWAM-none", "--baud", "921600", "--quiet")
    assert missing.returncode == EXIT_NO_HEARTBEAT
    assert "cannot open the link /dev/ttyDIFFWAM-none" in missing.stdout and "Traceback" not in missing.stderr


class SilentAutopilot:
    """A PX4 that sends heartbeats and acknowledges every command, but no telemetry."""

    def __init__(self, port: int) -> None:
        self.connection = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                                     source_component=1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t_heartbeat = 0.0
        while not self._stop.is_set():
            if time.monotonic() - t_heartbeat > 0.2:
                self.connection.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
                t_heartbeat = time.monotonic()
            message = self.connection.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.05)
            if message is not None:
                self.connection.mav.command_ack_send(message.command, mavlink.MAV_RESULT_ACCEPTED)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.connection.close()


def test_no_position_estimate_is_exit_4():
    clock = MonotonicClock()
    port = free_port()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", clock)
    autopilot = SilentAutopilot(port)
    lines = []
    out = type("Out", (), {"write": lambda _, text: lines.append(text), "flush": lambda _: None})()
    try:
        code = MavlinkExecutor(link, config(estimate_timeout_s=2.0), clock, out=out).run()
    finally:
        autopilot.close()
        link.close()
    assert code == EXIT_NO_ESTIMATE, "".join(lines)
    assert "no position estimate within 2 s" in "".join(lines)


def test_telemetry_lost_beyond_the_abort_time_is_exit_5_with_the_summary():
    flight = Flight("ardupilot", config(telemetry_abort_s=3.0))

    def cut():
        time.sleep(8.0 / SPEEDUP)
        flight.relay.drop_telemetry.set()

    threading.Thread(target=cut, daemon=True).start()
    code = flight.run()
    out = flight.output()
    assert code == EXIT_ESTIMATE_LOST, out
    assert "estimate lost for" in out and "summary" in out and "setpoints sent" in out
    assert flight.executor.summary is not None and not flight.executor.summary["mission_completed"]


def test_sigterm_and_ctrl_c_are_exit_130_with_the_summary(tmp_path):
    for signum in (signal.SIGTERM, signal.SIGINT):
        process = subprocess.Popen([sys.executable, "-m", "diffwam_exec.cli", "--sim", "--speedup", str(SPEEDUP),
                                    "--record", str(tmp_path / f"flight-{signum}.mcap")],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   # A suite started in the background (``&``) has SIGINT ignored, and
                                   # a Python that starts with it ignored never raises KeyboardInterrupt.
                                   preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        lines = []
        reader = threading.Thread(target=lambda: lines.extend(process.stdout), daemon=True)
        reader.start()
        deadline = time.monotonic() + 60.0
        while not any("stage 0/" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.1)
        process.send_signal(signum)
        process.wait(30.0)
        reader.join(5.0)
        out = "".join(lines)
        assert process.returncode == EXIT_INTERRUPTED, out + process.stderr.read()
        assert "setpoint stream stopped" in out and "summary" in out and "flight record:" in out
