"""Shared harness for the end-to-end tests: the simulated vehicle as its own process, a UDP
relay that can drop traffic, and one executor flight in this process (clocks 4x real time,
same epoch on both sides)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
from dataclasses import replace

os.environ.setdefault("MAVLINK20", "1")

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.config import ExecutorConfig, LinkConfig, MissionConfig, RatesConfig, TrackingConfig
from diffwam_exec.mavlink.executor import MavlinkExecutor
from diffwam_exec.mavlink.link import AutopilotLink
from diffwam_exec.record.recorder import MemoryRecorder
from diffwam_exec.sim.vehicle import stop_process
from diffwam_exec.mavlink.ports import free_port

# 2x real time: a machine that stalls for a few hundred ms (the shared CI machines do) must not
# look like a telemetry loss; the thresholds below are in clock seconds.
SPEEDUP = 2.0


class UdpRelay:
    """Forwards datagrams between a vehicle (which sends to ``vehicle_port``) and an executor
    listening on ``executor_port``; ``drop_telemetry`` drops everything vehicle -> executor."""

    def __init__(self, executor_port: int) -> None:
        self.drop_commands = threading.Event()  # executor -> vehicle
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.vehicle_port = self.vehicle_side.getsockname()[1]
        self.executor_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.executor_side.bind(("127.0.0.1", 0))
        self.executor_address = ("127.0.0.1", executor_port)
        self.vehicle_address = None
        self.drop_telemetry = threading.Event()
        self.dropped = 0
        self._stop = threading.Event()
        for sock in (self.vehicle_side, self.executor_side):
            sock.settimeout(0.05)
        self._threads = [threading.Thread(target=self._up, daemon=True), threading.Thread(target=self._down, daemon=True)]
        for thread in self._threads:
            thread.start()

    def _up(self) -> None:  # vehicle -> executor
        while not self._stop.is_set():
            try:
                data, self.vehicle_address = self.vehicle_side.recvfrom(65536)
            except socket.timeout:
                continue
            if self.drop_telemetry.is_set():
                self.dropped += 1
            else:
                self.executor_side.sendto(data, self.executor_address)

    def _down(self) -> None:  # executor -> vehicle
        while not self._stop.is_set():
            try:
                data, _ = self.executor_side.recvfrom(65536)
            except socket.timeout:
                continue
            if self.drop_commands.is_set():
                self.dropped += 1
            elif self.vehicle_address is not None:
                self.vehicle_side.sendto(data, self.vehicle_address)

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(1.0)
        self.vehicle_side.close()
        self.executor_side.close()


def start_vehicle(autopilot: str, url: str, clock: MonotonicClock, *extra: str, airborne: bool = True) -> subprocess.Popen:
    """The simulated vehicle hovering 2 m up, armed (``airborne``), or disarmed on the ground."""
    where = ["--start-ned", "0,0,-2", "--start-airborne", "--start-armed"] if airborne else ["--start-ned", "0,0,0"]
    return subprocess.Popen(
        [sys.executable, "-m", "diffwam_exec.sim.vehicle", "--connect", url, "--autopilot", autopilot,
         "--speedup", repr(clock.speedup), "--epoch", repr(clock.epoch_s), *where,
         "--start-mode", "posctl" if autopilot == "px4" else "loiter", *extra],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


stop = stop_process  # the tests' name for it


def config(mission: str = "pass-and-land", **link) -> ExecutorConfig:
    """Telemetry counts as lost after 1 s of clock time (0.5 s wall) unless a test says otherwise.
    The tracking model is the generic one, as ``--sim`` flies it: the built-in vehicle's dynamics
    are the generic model's, whichever autopilot it presents itself as."""
    link = {"telemetry_loss_s": 1.0, **link}
    return ExecutorConfig(link=replace(LinkConfig(), **link), rates=RatesConfig(progress_s=0.0),
                          tracking=TrackingConfig(model="generic"), mission=MissionConfig(name=mission))


class Flight:
    """One executor flight against a simulated vehicle, through a relay."""

    def __init__(self, autopilot: str, cfg: ExecutorConfig, source=None, max_duration_s: float = 120.0,
                 vehicle_args=(), airborne: bool = True, **link_options):
        self.clock = MonotonicClock(SPEEDUP)
        port = free_port()
        self.relay = UdpRelay(port)
        self.vehicle = start_vehicle(autopilot, f"udpout:127.0.0.1:{self.relay.vehicle_port}", self.clock,
                                     *vehicle_args, airborne=airborne)
        self.link = AutopilotLink(f"udpin:127.0.0.1:{port}", self.clock, **link_options)
        self.recorder = MemoryRecorder()
        self.lines: list[str] = []
        out = type("Out", (), {"write": lambda _, text: self.lines.append(text), "flush": lambda _: None})()
        self.executor = MavlinkExecutor(self.link, cfg, self.clock, self.recorder, source=source,
                                        max_duration_s=max_duration_s, out=out)

    def run(self) -> int:
        try:
            return self.executor.run()
        finally:
            self.link.close()
            stop(self.vehicle)
            self.relay.close()

    def output(self) -> str:
        return "".join(self.lines)


