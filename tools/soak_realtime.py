#!/usr/bin/env python3
"""Real-time soak (issue 19 item 4): the executor against the simulated vehicle as its own
process, over UDP on loopback, in real time, for a set duration (default 30 min), with faults.

The executor flies an endless mission (``diffwam_exec.sim.soak``'s cycles without the landing: through
MAVLink a landing hands the vehicle to the autopilot) with its proposal source in a child
process, through a relay that can cut the link. A fault is injected every ``--fault-every-s``,
in turn:

* ``link_cut``: both directions dropped for 2-5 s (the fallback takes over; PX4 leaves OFFBOARD
  after COM_OF_LOSS_T and the executor asks for it again, ``reengage = true``);
* ``source_kill``: the proposal source's process killed with SIGKILL (the worker restarts it);
* ``garbage``: a burst of 200 random and cut MAVLink frames from the autopilot's own address;
* ``impostor``: a host that sends the autopilot's heartbeat and a spoofed position from another
  address for 5 s (it must receive 0 bytes, and the spoof never reaches the estimate);
* ``cpu_load``: one busy process per core for 30 s.

Sampled every 5 s: RSS and open file descriptors of this process. Beside the flight, a
scheduling probe per CPU at the control thread's priority (``tools/scheduling_probe.py``) records
the machine's own stalls: a tick skipped in a gap that the machine stalled through as long is the
machine's (a shared virtual machine's host takes its CPUs back for 15-100 ms at a time), one
skipped otherwise fails the soak. At the end it reports the longest setpoint gap, tick lateness P50/P99/P99.9, time in fallback, each fault and how it was
survived, and reads the flight record back (every event written must be there), and writes
``report.json``, ``report.md`` and ``soak_realtime.png`` into ``--out``. Exit 0 when every check
holds, 1 otherwise.

    .venv/bin/python tools/soak_realtime.py --duration 1800 --out runs/soak-realtime
    .venv/bin/python tools/soak_realtime.py --duration 180 --fault-every-s 25   # the CI version
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
from array import array
from dataclasses import dataclass, field, replace
from functools import partial

os.environ.setdefault("MAVLINK20", "1")

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scheduling_probe import SchedulingProbes, explain_gaps  # noqa: E402

from diffwam_exec.mavlink.clock import MonotonicClock  # noqa: E402
from diffwam_exec.sim.soak import mission_cycle  # noqa: E402  (the endless mission's cycles)
from diffwam_exec.config import ExecutorConfig, LinkConfig, MissionConfig, RatesConfig, TrackingConfig  # noqa: E402
from diffwam_exec.record.distribution import Distribution  # noqa: E402
from diffwam_exec.record.flight_record import McapRecorder, read_record  # noqa: E402
from diffwam_exec.mavlink.executor import MavlinkExecutor  # noqa: E402
from diffwam_exec.mavlink.flight_stats import LONG_GAPS_KEPT  # noqa: E402
from diffwam_exec.mavlink.link import AutopilotLink  # noqa: E402
from diffwam_exec.mission.builtin import proposal_source  # noqa: E402
from diffwam_exec.record.recorder import FALLBACK, TELEMETRY  # noqa: E402
from diffwam_exec.mavlink.realtime import host_steal_s, raise_helper_thread  # noqa: E402
from diffwam_exec.sim.vehicle import stop_process  # noqa: E402
from diffwam_exec.mavlink.ports import free_port

FAULTS = ("link_cut", "source_kill", "garbage", "impostor", "cpu_load")
FAULT_SPAN_S = {"link_cut": 20.0, "source_kill": 35.0, "garbage": 10.0, "impostor": 10.0, "cpu_load": 40.0}
"""A fault starts only this long (s) before the end: it and its recovery fit in the flight."""
COM_OF_LOSS_T_S = 1.0
"""PX4's offboard-loss timeout: the longest setpoint gap must stay below half of it."""
SPOOF_NORTH_M = 555.0
"""The impostor's spoofed position (north, m): nowhere the mission goes."""
RSS_GROWTH_LIMIT_MB = 5.0
"""Per 30 min, after the first sample."""


class FaultRelay:
    """Forwards datagrams between the vehicle (which sends to ``vehicle_port``) and the executor
    (listening on ``executor_address``); ``cut`` drops both directions. ``inject`` sends to the
    executor from the address it knows as the autopilot's. Its threads run just below the
    executor's control thread (``rates``: the executor's ``RatesConfig``)."""

    def __init__(self, executor_port: int, rates: RatesConfig) -> None:
        self.rates = rates
        self.cut = threading.Event()
        self.dropped = 0
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.vehicle_port = self.vehicle_side.getsockname()[1]
        self.executor_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.executor_side.bind(("127.0.0.1", 0))
        self.executor_address = ("127.0.0.1", executor_port)
        self.vehicle_address = None
        self._stop = threading.Event()
        for sock in (self.vehicle_side, self.executor_side):
            sock.settimeout(0.05)
        self._threads = [threading.Thread(target=self._forward, args=(True,), daemon=True),
                         threading.Thread(target=self._forward, args=(False,), daemon=True)]
        for thread in self._threads:
            thread.start()

    def _forward(self, up: bool) -> None:
        # The relay is the network: in the executor's process only for the test's sake, it must
        # not hold the GIL the control thread waits for while the CPU-load fault preempts it.
        rates = self.rates
        raise_helper_thread("relay", rates.control_priority, rates.fifo_priority, rates.control_nice)
        source = self.vehicle_side if up else self.executor_side
        while not self._stop.is_set():
            try:
                data, address = source.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            if up:
                self.vehicle_address = address
            if self.cut.is_set():
                self.dropped += 1
            elif up:
                self.executor_side.sendto(data, self.executor_address)
            elif self.vehicle_address is not None:
                self.vehicle_side.sendto(data, self.vehicle_address)

    def inject(self, data: bytes) -> None:
        self.executor_side.sendto(data, self.executor_address)

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(1.0)
        self.vehicle_side.close()
        self.executor_side.close()


@dataclass
class Fault:
    kind: str
    t_start_s: float
    t_end_s: float = math.nan
    detail: str = ""
    survived: bool | None = None
    how: str = ""


@dataclass
class Samples:
    t_s: list[float] = field(default_factory=list)
    rss_mb: list[float] = field(default_factory=list)
    fds: list[int] = field(default_factory=list)
    fd_maps: list[dict[int, str]] = field(default_factory=list)


class LatenessWindows(Distribution):
    """The executor's tick-lateness distribution, and for the figure the largest lateness of each
    ``ticks_per_window`` ticks (1800 numbers in 30 minutes at 1 s, not the 90,000 ticks: an array
    of every tick would itself be growth the RSS check sees)."""

    def __init__(self, ticks_per_window: int) -> None:
        super().__init__()
        self.ticks_per_window = ticks_per_window
        self.window_max_s = array("d")
        self._in_window = 0

    def append(self, value: float) -> None:
        super().append(value)
        if self._in_window == 0:
            self.window_max_s.append(value)
        else:
            self.window_max_s[-1] = max(self.window_max_s[-1], value)
        self._in_window = (self._in_window + 1) % self.ticks_per_window


def rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def open_fds() -> dict[int, str]:
    """This process's open file descriptors and what each is (a socket, a pipe, a file)."""
    found = {}
    for name in os.listdir("/proc/self/fd"):
        try:
            found[int(name)] = os.readlink(f"/proc/self/fd/{name}")
        except OSError:  # closed meanwhile (listdir's own descriptor)
            pass
    return found


def endless_stages(duration_s: float) -> list:
    """Cycles of ``diffwam_exec.sim.soak``'s mission without its landing (a MAVLink landing hands the
    vehicle to the autopilot), enough for ``duration_s`` at about 60 s a cycle and more."""
    stages = []
    k = 0
    while len(stages) < 3 or k * 30.0 < duration_s:
        stages += [stage for stage in mission_cycle(k) if stage.maneuver != "land"]
        k += 1
    return stages


def soak_config() -> ExecutorConfig:
    """The defaults, with: telemetry lost after 0.5 s, the flight aborted only after 30 s without
    it (a cut lasts up to 5 s), the setpoint mode asked for again after a failsafe, no progress
    lines, the generic tracking model the built-in vehicle flies, the source in its own process."""
    config = ExecutorConfig()
    link = replace(LinkConfig(), telemetry_abort_s=30.0, reengage=True)
    return replace(config, link=link, rates=replace(RatesConfig(), progress_s=0.0),
                   tracking=replace(TrackingConfig(), model="generic"), mission=replace(MissionConfig(), name="demo"),
                   source=replace(config.source, process=True))


class Impostor:
    """Another host: the autopilot's heartbeat and a spoofed position at 10 Hz from its own
    address; counts the bytes it receives."""

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.mavlink = mavutil.mavlink
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = port
        self.mav = self.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.received_bytes = 0

    def speak(self, duration_s: float, stop: threading.Event) -> None:
        deadline = time.monotonic() + duration_s
        boot = time.monotonic()
        while time.monotonic() < deadline and not stop.is_set():
            m = self.mavlink
            for message in (m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0x81, 6 << 16, 4, 3),
                            m.MAVLink_local_position_ned_message(int((time.monotonic() - boot) * 1e3) + 10**6,
                                                                 SPOOF_NORTH_M, 0.0, -2.0, 0.0, 0.0, 0.0)):
                self.sock.sendto(message.pack(self.mav), ("127.0.0.1", self.port))
            self.drain()
            time.sleep(0.1)
        time.sleep(0.5)
        self.drain()

    def drain(self) -> None:
        while True:
            try:
                self.received_bytes += len(self.sock.recv(65536))
            except BlockingIOError:
                return

    def close(self) -> None:
        self.sock.close()


def garbage_burst(relay: FaultRelay, rng: np.random.Generator, count: int = 200) -> None:
    """Random bytes (half with a frame marker first) and cut copies of a heartbeat frame."""
    from pymavlink import mavutil

    m = mavutil.mavlink
    frame = m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, 4, 3).pack(
        m.MAVLink(None, srcSystem=1, srcComponent=1))
    for i in range(count):
        if i % 3 == 0:
            data = frame[:int(rng.integers(1, len(frame)))]
        else:
            data = rng.bytes(int(rng.integers(1, 280)))
            data = b"\xfd" + data[1:] if rng.random() < 0.5 else data
        relay.inject(data)
        time.sleep(0.002)


def cpu_load(duration_s: float, stop: threading.Event) -> None:
    """One busy process per core for ``duration_s``."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 1)]
    try:
        stop.wait(duration_s)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def _fly_with_faults(executor, link, relay, impostor, flight: threading.Thread, stop: threading.Event,
                     faults: list, samples, rng, t0: float, clock, duration_s: float, fault_every_s: float,
                     say) -> None:
    """While the flight runs: a resource sample every 5 s and a fault every ``fault_every_s``
    (appended to ``faults``, each judged on what it must not break), until the flight ends or
    ``duration_s`` plus 30 s have passed."""
    def elapsed() -> float:
        return time.monotonic() - t0

    def survive(fault: Fault, check, within_s: float, how: str) -> None:
        deadline = time.monotonic() + within_s
        while time.monotonic() < deadline and flight.is_alive():
            if check():
                fault.survived, fault.how = True, f"{how} {elapsed() - fault.t_end_s:.1f} s after it ended"
                return
            time.sleep(0.05)
        fault.survived, fault.how = False, f"not within {within_s:.0f} s: {how}"

    def telemetry_fresh() -> bool:
        t_last = executor._t_last_position_s
        return t_last is not None and clock.now_s() - t_last < 0.2

    def accepted() -> int:
        core = executor.core
        return 0 if core is None else core.scheduler.outcome_counts().get("accepted", 0)

    next_sample = 0.0
    next_fault = fault_every_s
    k = 0
    while flight.is_alive() and elapsed() < duration_s + 30.0:
        now = elapsed()
        if now >= next_sample:
            samples.t_s.append(now)
            samples.rss_mb.append(rss_mb())
            fds = open_fds()
            samples.fds.append(len(fds))
            samples.fd_maps.append(fds)
            next_sample += 5.0
        kind = FAULTS[k % len(FAULTS)]
        if now >= next_fault and now + FAULT_SPAN_S[kind] < duration_s and executor.core is not None:
            k += 1
            fault = Fault(kind, now)
            faults.append(fault)
            say(f"[{now:7.1f} s] fault: {kind}")
            if kind == "link_cut":
                cut_s = float(rng.uniform(2.0, 5.0))
                relay.cut.set()
                time.sleep(cut_s)
                relay.cut.clear()
                fault.t_end_s, fault.detail = elapsed(), f"{cut_s:.1f} s"
                survive(fault, telemetry_fresh, 10.0, "telemetry back")
            elif kind == "source_kill":
                worker = executor._worker
                before, accepted_before = worker.restarts, accepted()
                os.kill(worker._child.pid, signal.SIGKILL)
                fault.t_end_s, fault.detail = elapsed(), f"pid {worker._child.pid}"
                survive(fault, lambda: worker.restarts > before and accepted() > accepted_before, 30.0,
                        "source restarted and a plan accepted")
            elif kind == "garbage":
                dropped_before = sum(link.rejected.values())
                garbage_burst(relay, rng)
                fault.t_end_s = elapsed()
                survive(fault, telemetry_fresh, 5.0, "telemetry flowing")
                fault.detail = f"{sum(link.rejected.values()) - dropped_before} messages dropped by the link"
            elif kind == "impostor":
                impostor.speak(5.0, stop)
                fault.t_end_s = elapsed()
                fault.detail = f"impostor received {impostor.received_bytes} bytes"
                fault.survived = impostor.received_bytes == 0
                fault.how = "it heard nothing" if fault.survived else "it was answered"
            else:
                cpu_load(30.0, stop)
                fault.t_end_s, fault.detail = elapsed(), f"{os.cpu_count()} busy processes for 30 s"
                survive(fault, telemetry_fresh, 5.0, "telemetry flowing")
            say(f"[{elapsed():7.1f} s]   {fault.detail}; survived: {fault.survived} ({fault.how})")
            next_fault = elapsed() + fault_every_s
        time.sleep(0.05)
    flight.join(timeout=60.0)


def run(duration_s: float, out_dir: str, fault_every_s: float, seed: int, say=print) -> dict:
    """The soak; returns the report (also written to ``out_dir``)."""
    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(seed)
    clock = MonotonicClock(1.0)
    config = soak_config()
    rates = config.rates
    # Every resource is closed on the way out, in the reverse order of its opening, also when a
    # later one fails to open (no probe or vehicle process left behind).
    with contextlib.ExitStack() as resources:
        # Beside the flight from before it starts: the machine's own stalls, to tell them from ours.
        probes = resources.enter_context(SchedulingProbes(rates.control_priority, rates.fifo_priority,
                                                          rates.control_nice))
        steal_before_s = host_steal_s()
        port = free_port()
        relay = FaultRelay(port, rates)
        resources.callback(relay.close)
        vehicle = subprocess.Popen(
            [sys.executable, "-m", "diffwam_exec.sim.vehicle", "--connect", f"udpout:127.0.0.1:{relay.vehicle_port}",
             "--autopilot", "px4", "--speedup", "1", "--epoch", repr(clock.epoch_s), "--start-ned", "0,0,-2",
             "--start-airborne", "--start-armed", "--start-mode", "posctl"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        resources.callback(stop_process, vehicle)
        link = resources.enter_context(contextlib.closing(
            AutopilotLink(f"udpin:127.0.0.1:{port}", clock, repin_silence_s=config.link.telemetry_abort_s)))
        record_path = os.path.join(out_dir, "soak_realtime.mcap")
        recorder = resources.enter_context(contextlib.closing(
            McapRecorder(record_path, {"tool": "soak_realtime", "duration_s": str(duration_s)})))
        log = resources.enter_context(open(os.path.join(out_dir, "executor.log"), "w"))
        executor = MavlinkExecutor(link, config, clock, recorder, stages=endless_stages(duration_s),
                                   max_duration_s=duration_s, out=log, source_factory=partial(proposal_source, config))
        ticks_per_second = max(1, round(config.rates.setpoint_hz))
        executor.stats.tick_lateness_s = LatenessWindows(ticks_per_second)
        stop = threading.Event()
        faults: list[Fault] = []
        samples = Samples()
        impostor = resources.enter_context(contextlib.closing(Impostor(port)))
        code: list[int] = []
        flight = threading.Thread(target=lambda: code.append(executor.run()), name="soak-flight", daemon=True)

        def end_flight() -> None:
            stop.set()
            executor.stop()
            flight.join(timeout=10.0)

        t0, t0_clock = time.monotonic(), clock.now_s()
        flight.start()
        resources.callback(end_flight)
        _fly_with_faults(executor, link, relay, impostor, flight, stop, faults, samples, rng, t0, clock,
                         duration_s, fault_every_s, say)
    machine = Machine(probes.result, host_steal_s() - steal_before_s, clock.epoch_s)
    return report(executor, recorder, record_path, faults, samples, duration_s, code[0] if code else None, out_dir,
                  t0_clock, machine)


def _fallback_time_s(record, t_end_s: float) -> float:
    total, entered = 0.0, None
    for t_s, message in record.on(FALLBACK):
        if message["event"] == "entered" and entered is None:
            entered = t_s
        elif message["event"] == "left" and entered is not None:
            total += t_s - entered
            entered = None
    return total + (t_end_s - entered if entered is not None else 0.0)


@dataclass
class Machine:
    """What the machine did beside the flight: the scheduling probes' result, the CPU time its
    host took (steal, s), and the monotonic time of the clock's zero."""

    probes: object  # scheduling_probe.ProbeResult
    steal_s: float
    epoch_s: float


def report(executor, recorder, record_path: str, faults: list[Fault], samples: Samples, duration_s: float,
           exit_code, out_dir: str, t0_clock_s: float, machine: Machine) -> dict:
    stats = executor.stats
    record = read_record(record_path)
    summary = executor.summary or {}
    t_end = summary.get("t_end_s", math.nan)
    spoofed = sum(1 for _, m in record.on(TELEMETRY) if m["p_ned"][0] == SPOOF_NORTH_M)
    # Every tick sends a setpoint sampled from the committed, validated reference (a plan or the
    # fallback's brake-and-hold); a tick without one would be a skipped or a missing setpoint.
    ticks = (t_end - summary.get("t_start_s", math.nan)) * executor.config.rates.setpoint_hz
    # Growth after the first third: the start (imports, the first plans, the allocator's pools)
    # is no leak. The target is per 30 min, and at least that for a shorter run.
    base = len(samples.rss_mb) // 3
    rss_growth = samples.rss_mb[-1] - samples.rss_mb[base] if samples.rss_mb else math.nan
    span_min = (samples.t_s[-1] - samples.t_s[base]) / 60.0 if samples.t_s else 0.0
    allowed_growth = RSS_GROWTH_LIMIT_MB * max(span_min / 30.0, 1.0)
    base_fds, last_fds = (samples.fd_maps[base], samples.fd_maps[-1]) if samples.fd_maps else ({}, {})
    # A gap over two periods is a tick skipped or nearly (a skip is counted when the loop is a
    # whole period behind after its work). Each such gap is set beside the probes' stalls: one the machine stalled through as long is its own,
    # not the executor's (scheduling_probe; the clock runs at 1x, so monotonic = epoch + t).
    period_s = 1.0 / executor.config.rates.setpoint_hz
    probes = machine.probes
    skips = explain_gaps([(machine.epoch_s + t_s, gap_s) for t_s, gap_s in stats.long_setpoint_gaps
                          if gap_s > 2.0 * period_s], probes.stalls, period_s)
    longest_stall_s = max((d for stalls in probes.stalls for _, d in stalls), default=0.0)
    result = {
        "duration_s": duration_s,
        "flown_s": t_end - summary.get("t_start_s", math.nan),
        "exit_code": exit_code,
        "setpoints_sent": stats.setpoints_sent,
        "ticks_skipped": stats.ticks_skipped,
        "longest_setpoint_gap_ms": 1e3 * stats.max_setpoint_gap_s,
        "tick_lateness_ms": {q: 1e3 * stats.tick_lateness_s.percentile(float(q)) for q in ("50", "99", "99.9")},
        "fallback_s": _fallback_time_s(record, t_end),
        "requests": summary.get("requests"),
        "outcomes": summary.get("outcomes"),
        "stages_completed": len(summary.get("stages_completed", [])),
        "faults": [vars(f) for f in faults],
        "rss_mb": {"first": samples.rss_mb[0] if samples.rss_mb else math.nan,
                   "last": samples.rss_mb[-1] if samples.rss_mb else math.nan, "growth": rss_growth,
                   "growth_from_s": samples.t_s[base] if samples.t_s else math.nan},
        "fds": {"min": min(samples.fds, default=0), "max": max(samples.fds, default=0),
                "first": samples.fds[base] if samples.fds else 0, "last": samples.fds[-1] if samples.fds else 0,
                "opened": sorted(f"{n}: {what}" for n, what in last_fds.items() if base_fds.get(n) != what),
                "closed": sorted(f"{n}: {what}" for n, what in base_fds.items() if last_fds.get(n) != what)},
        "record_events_written": recorder.written,
        "record_events_read": len(record.events),
        "spoofed_positions_in_record": spoofed,
        "link_rejected": dict(executor.link.rejected),
        "machine": {"probe_priorities": probes.priorities, "longest_stall_ms": 1e3 * longest_stall_s,
                    "stalls_over_10_ms": sum(1 for stalls in probes.stalls for _, d in stalls if d > 0.01),
                    "steal_s": machine.steal_s},
        "skips": [{**gap, "t_sent_s": gap["t_sent_s"] - machine.epoch_s - t0_clock_s} for gap in skips],
    }
    checks = {
        "the flight ran its duration": exit_code == 1 and result["flown_s"] >= duration_s - 2.0,
        "every fault survived": bool(faults) and all(f.survived for f in faults),
        "a setpoint from a validated reference for 99.5 % of ticks": stats.setpoints_sent >= 0.995 * ticks,
        # ... and every long gap kept: a full record may have let the earliest go unjudged.
        "no setpoint gap over two periods but in the machine's own stall": all(gap["explained"] for gap in skips)
        and len(stats.long_setpoint_gaps) < LONG_GAPS_KEPT,
        f"longest setpoint gap < {COM_OF_LOSS_T_S / 2 * 1e3:.0f} ms": result["longest_setpoint_gap_ms"]
        < COM_OF_LOSS_T_S / 2 * 1e3,
        f"RSS growth <= {allowed_growth:.1f} MB": rss_growth <= allowed_growth,
        "file descriptors constant": result["fds"]["last"] <= result["fds"]["first"] + 2,
        "record read back complete": result["record_events_read"] == result["record_events_written"],
        "no spoofed position recorded": spoofed == 0,
    }
    result["checks"] = checks
    result["passed"] = all(checks.values())
    with open(os.path.join(out_dir, "scheduling_probe.json"), "w") as out:  # each stall, for a closer look
        json.dump({"epoch_s": machine.epoch_s, "t0_clock_s": t0_clock_s, "cpus": probes.cpus,
                   "priorities": probes.priorities, "stalls": probes.stalls, "dropped": probes.dropped}, out)
    with open(os.path.join(out_dir, "report.json"), "w") as out:
        json.dump(result, out, indent=2, default=float)
    t_first_tick = summary.get("t_start_s", t0_clock_s) - t0_clock_s  # s since the soak began
    lateness = stats.tick_lateness_s
    stalls = [(start - machine.epoch_s - t0_clock_s, duration) for cpu in probes.stalls for start, duration in cpu]
    figure(samples, 1e3 * np.asarray(lateness.window_max_s), t_first_tick, lateness.ticks_per_window / executor.config.rates.setpoint_hz, faults,
           os.path.join(out_dir, "soak_realtime.png"), stalls)
    with open(os.path.join(out_dir, "report.md"), "w") as out:
        out.write(markdown(result))
    return result


def markdown(result: dict) -> str:
    lateness = result["tick_lateness_ms"]
    rows = [("flown", f"{result['flown_s']:.0f} s of {result['duration_s']:.0f} s, exit {result['exit_code']}"),
            ("setpoints sent", str(result["setpoints_sent"])),
            ("longest setpoint gap", f"{result['longest_setpoint_gap_ms']:.1f} ms"),
            ("tick lateness P50 / P99 / P99.9", f"{lateness['50']:.2f} / {lateness['99']:.2f} / {lateness['99.9']:.2f} ms"),
            ("time in fallback", f"{result['fallback_s']:.1f} s"),
            ("requests", f"{result['requests']}: {result['outcomes']}"),
            ("stages completed", str(result["stages_completed"])),
            ("RSS", f"{result['rss_mb']['first']:.1f} -> {result['rss_mb']['last']:.1f} MB "
                    f"(growth {result['rss_mb']['growth']:+.1f} MB from {result['rss_mb']['growth_from_s']:.0f} s on)"),
            ("open file descriptors", f"{result['fds']['first']} -> {result['fds']['last']} from "
                                      f"{result['rss_mb']['growth_from_s']:.0f} s on (min {result['fds']['min']}, "
                                      f"max {result['fds']['max']})"),
            ("flight record", f"{result['record_events_read']} of {result['record_events_written']} events read back"),
            ("link messages dropped", ", ".join(f"{n} {why}" for why, n in sorted(result["link_rejected"].items()))),
            ("the machine's own stalls", f"longest {result['machine']['longest_stall_ms']:.1f} ms, "
                                         f"{result['machine']['stalls_over_10_ms']} over 10 ms (probes: "
                                         f"{', '.join(sorted(set(result['machine']['probe_priorities'])))}); "
                                         f"steal {result['machine']['steal_s']:.1f} s"),
            ("setpoint gaps over two periods", f"{len(result['skips'])} ({result['ticks_skipped']} ticks skipped), "
                                               f"{sum(1 for g in result['skips'] if not g['explained'])} "
                                               "not in a stall of the machine")]
    lines = ["| measure | value |", "|---|---|", *(f"| {a} | {b} |" for a, b in rows), "",
             "| fault | at | lasted | detail | survived |", "|---|---:|---:|---|---|"]
    for f in result["faults"]:
        lines.append(f"| {f['kind']} | {f['t_start_s']:.0f} s | {f['t_end_s'] - f['t_start_s']:.1f} s | {f['detail']} | "
                     f"{'yes' if f['survived'] else 'NO'}: {f['how']} |")
    if result["skips"]:
        lines += ["", "| gap ended at | gap | the machine stalled | the machine's |", "|---:|---:|---:|---|"]
        lines += [f"| {g['t_sent_s']:.2f} s | {1e3 * g['gap_s']:.1f} ms | {1e3 * g['stall_s']:.1f} ms | "
                  f"{'yes' if g['explained'] else 'NO'} |" for g in result["skips"]]
    lines += ["", "| check | |", "|---|---|", *(f"| {name} | {'ok' if ok else 'FAILED'} |"
                                              for name, ok in result["checks"].items())]
    return "\n".join(lines) + "\n"


def figure(samples: Samples, window_max_ms: np.ndarray, t_first_tick_s: float, window_s: float,
           faults: list[Fault], path: str, stalls: list[tuple[float, float]] = ()) -> None:
    """The lateness as each window's largest (window i starts about i * window_s after the
    first tick: a skipped tick shifts the rest by a period) beside the machine's own longest
    stall of each second (``stalls``: start since the soak began, duration, in s), RSS and
    descriptors over time, faults shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), dpi=100, sharex=True)
    t_window = t_first_tick_s + np.arange(window_max_ms.size) * window_s
    axes[0].step(t_window, window_max_ms, where="post", lw=0.7, label="tick lateness")
    if len(stalls):
        start = np.array([t for t, _ in stalls])
        second = np.floor(start).astype(int)
        worst_ms = np.zeros(max(int(second.max()), 0) + 1)
        np.maximum.at(worst_ms, np.clip(second, 0, None), 1e3 * np.array([d for _, d in stalls]))
        axes[0].step(np.arange(worst_ms.size), worst_ms, where="post", lw=0.7, color="0.5",
                     label="the machine's own stall (probe)")
    axes[0].set_ylabel(f"lateness, stall (ms),\nlargest per {window_s:g} s")
    axes[1].plot(samples.t_s, samples.rss_mb)
    axes[1].set_ylabel("RSS (MB)")
    axes[2].plot(samples.t_s, samples.fds)
    axes[2].set_ylabel("open fds")
    axes[2].set_xlabel("time since start (s)")
    colours = dict(zip(FAULTS, ("tab:red", "tab:purple", "tab:brown", "tab:olive", "tab:orange")))
    for ax in axes:
        for f in faults:
            ax.axvspan(f.t_start_s, max(f.t_end_s, f.t_start_s + 1.0), color=colours[f.kind], alpha=0.25, lw=0)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.25) for c in colours.values()]
    lines, names = axes[0].get_legend_handles_labels()
    axes[0].legend(lines + handles, names + list(colours), loc="upper right", fontsize=8, ncol=4)
    fig.suptitle("real-time soak: tick lateness, memory and descriptors, faults shaded")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=1800.0, help="seconds of flight (default 1800)")
    parser.add_argument("--fault-every-s", type=float, default=60.0, help="seconds between faults (default 60)")
    parser.add_argument("--out", default=os.path.join("runs", f"soak-realtime-{time.strftime('%Y%m%d-%H%M%S')}"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    result = run(args.duration, args.out, args.fault_every_s, args.seed)
    print(markdown(result))
    print(f"report: {os.path.join(args.out, 'report.md')}; figure: {os.path.join(args.out, 'soak_realtime.png')}")
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))  # a killed child leaves no core file
    sys.exit(main())
