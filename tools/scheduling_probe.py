#!/usr/bin/env python3
"""The machine's own scheduling stalls, measured beside a real-time run (the real-time soak).

One probe process per CPU, pinned to it and at the control thread's priority (SCHED_FIFO where
permitted, as ``realtime.raise_calling_thread`` raises it), wakes every ``PERIOD_S`` and records
each wake-up more than ``STALL_MIN_S`` late as a stall (monotonic start, duration). What delays
the probe on a CPU delays the control thread there just as much: a virtual machine's CPU taken
back by its host (steal: on the shared 2-core machines, stalls of 15-50 ms while both cores are
busy, and one of about 100 ms in a CI run), or the kernel's own work. What the executor's process
does to itself (its GIL, its locks, its threads) the probe cannot see: it shares none of them.

So a setpoint gap that a probe saw a stall of the same length in is the machine's, and one it
did not is the executor's (``explain_gaps``). Run on its own (``--cpu``), it is one probe; the
soak uses ``SchedulingProbes``.
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

PERIOD_S = 0.001
"""The probe's sleep between wake-ups (s)."""
STALL_MIN_S = 0.0005
"""A wake-up later than this after its sleep (s) is recorded as a stall (a normal one is about
0.1 ms late). Not 2 ms, as at first: a host that takes a vCPU back in many short slices (105 s
of steal in one 3-minute CI soak) delays the probe by 0.5-2 ms again and again, and the
control thread's work by as much, and a 43.7 ms gap with 13.8 ms of stalls over 2 ms was
judged the executor's."""
MAX_STALLS = 200_000
"""Recorded per probe at most (about 3 MB of JSON); more are counted, not kept."""
EXPLAIN_SLACK_S = 0.005
"""A gap is the machine's if it is no longer than a period plus the stall plus this much: the tick's
own work before the stall hit (about 1 ms) and the wake-up's latency."""


def probe(cpu: int, policy: str, fifo_priority: int, nice: int, out_path: str) -> None:
    """One probe on ``cpu`` until SIGTERM, then its stalls written to ``out_path`` (JSON)."""
    from diffwam_exec.mavlink.realtime import raise_calling_thread

    os.sched_setaffinity(0, {cpu})
    priority = raise_calling_thread(policy, fifo_priority, nice)
    stopped = []
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(True))
    stalls: list[tuple[float, float]] = []
    dropped = wakeups = 0
    worst_s = 0.0
    last = time.monotonic()
    while not stopped:
        time.sleep(PERIOD_S)
        now = time.monotonic()
        late_s = now - last - PERIOD_S
        wakeups += 1
        if late_s > STALL_MIN_S:
            if len(stalls) < MAX_STALLS:
                stalls.append((last + PERIOD_S, late_s))
            else:
                dropped += 1
        worst_s = max(worst_s, late_s)
        last = now
    with open(out_path, "w") as out:
        json.dump({"cpu": cpu, "priority": priority, "stalls": stalls, "dropped": dropped, "wakeups": wakeups,
                   "worst_s": worst_s}, out)


@dataclass
class ProbeResult:
    """Per CPU: the stalls (monotonic start s, duration s), what priority the probe got, its
    worst wake-up lateness (s); ``dropped``: stalls over ``MAX_STALLS``, counted only."""

    cpus: list[int]
    stalls: list[list[tuple[float, float]]]
    priorities: list[str]
    worst_s: list[float]
    dropped: int


class SchedulingProbes:
    """One probe per CPU this process may run on, as a context manager: started at entry,
    stopped at exit (``result`` is then set). ``policy``, ``fifo_priority``, ``nice``: the
    control thread's (``RatesConfig``)."""

    def __init__(self, policy: str = "auto", fifo_priority: int = 10, nice: int = -10) -> None:
        self.args = (policy, fifo_priority, nice)
        self.result: ProbeResult | None = None
        self._dir = tempfile.TemporaryDirectory(prefix="scheduling-probe-")
        self._children: list[tuple[int, str, subprocess.Popen]] = []

    def __enter__(self) -> SchedulingProbes:
        policy, fifo_priority, nice = self.args
        for cpu in sorted(os.sched_getaffinity(0)):
            path = os.path.join(self._dir.name, f"cpu{cpu}.json")
            child = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--cpu", str(cpu), "--policy", policy,
                                      "--fifo-priority", str(fifo_priority), "--nice", str(nice), "--out", path])
            self._children.append((cpu, path, child))
        return self

    def __exit__(self, *_exc) -> None:
        for _, _, child in self._children:
            child.send_signal(signal.SIGTERM)
        cpus, stalls, priorities, worst, dropped = [], [], [], [], 0
        for cpu, path, child in self._children:
            try:
                child.wait(10.0)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
            try:
                with open(path) as file:
                    found = json.load(file)
            except (OSError, ValueError):  # it died before writing: nothing it saw is known
                found = {"stalls": [], "priority": f"no result (exit {child.returncode})", "worst_s": float("nan"),
                         "dropped": 0}
            cpus.append(cpu)
            stalls.append([tuple(s) for s in found["stalls"]])
            priorities.append(found["priority"])
            worst.append(found["worst_s"])
            dropped += found["dropped"]
        self._dir.cleanup()
        self.result = ProbeResult(cpus, stalls, priorities, worst, dropped)


def merged_stalls(stalls_per_cpu: list[list[tuple[float, float]]]) -> list[tuple[float, float]]:
    """The times (start, end; s, in order, disjoint) some CPU was stalled."""
    merged: list[list[float]] = []
    for start, duration in sorted(s for stalls in stalls_per_cpu for s in stalls):
        if merged and start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], start + duration)
        else:
            merged.append([start, start + duration])
    return [(a, b) for a, b in merged]


def stalled_within_s(merged: list[tuple[float, float]], t_from: float, t_to: float) -> float:
    """How long (s) of [t_from, t_to] some CPU was stalled (``merged``: ``merged_stalls``)."""
    first = bisect.bisect_left(merged, (t_from,)) - 1  # the one that may have begun before t_from
    total = 0.0
    for start, end in merged[max(first, 0):]:
        if start >= t_to:
            break
        total += max(0.0, min(t_to, end) - max(t_from, start))
    return total


def explain_gaps(gaps: list[tuple[float, float]], stalls_per_cpu: list[list[tuple[float, float]]],
                 period_s: float, slack_s: float = EXPLAIN_SLACK_S) -> list[dict]:
    """Each setpoint gap (the monotonic time its late setpoint was sent, the gap s), with how
    long some CPU's probe was stalled inside it (``stall_s``) and whether the machine explains
    it: without those stalls it would have been no longer than a period (plus ``slack_s``). The
    CPUs' stalls are joined: the control thread stalls with its own CPU, and with the other one
    while it waits there for a thread that holds the GIL or a lock."""
    merged = merged_stalls(stalls_per_cpu)
    explained = []
    for t_sent, gap_s in gaps:
        stall_s = stalled_within_s(merged, t_sent - gap_s, t_sent)
        explained.append({"t_sent_s": t_sent, "gap_s": gap_s, "stall_s": stall_s,
                          "explained": gap_s <= period_s + stall_s + slack_s})
    return explained


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cpu", type=int, required=True)
    parser.add_argument("--policy", default="auto")
    parser.add_argument("--fifo-priority", type=int, default=10)
    parser.add_argument("--nice", type=int, default=-10)
    parser.add_argument("--out", required=True, help="JSON written at SIGTERM")
    args = parser.parse_args(argv)
    probe(args.cpu, args.policy, args.fifo_priority, args.nice, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
