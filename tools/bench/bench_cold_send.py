#!/usr/bin/env python3
"""What a UDP sendto costs right after a sleep, and what warms it (the executor's warm send).

One 65-byte datagram (a setpoint frame's size) to a socket on loopback every 20 ms (the 50 Hz
tick), the sender's CPU time (time.thread_time_ns) per sendto, after:

* sleep: a plain 20 ms sleep;
* sleep, spin: a 19 ms sleep, then 1 ms of spinning (the executor's spin before the tick);
* sleep, warm send, spin: the same with a sendto to another socket of ours before the spin
  (``mavlink.send_path.SendPathWarmer``);
* spin: 20 ms of spinning, no sleep at all.

    .venv/bin/python tools/bench/bench_cold_send.py --write
"""

from __future__ import annotations

import argparse
import socket
import sys
import time

import numpy as np

from _report import write_section  # this folder's helper

FRAME = b"\xfd" + bytes(64)


def spin(duration_s: float) -> None:
    deadline = time.perf_counter() + duration_s
    while time.perf_counter() < deadline:
        pass


def drain(sock: socket.socket) -> None:
    try:
        while True:
            sock.recv(100)
    except BlockingIOError:
        pass


def measure(mode: str, rounds: int) -> np.ndarray:
    target, sink, sender = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3))
    for sock in (target, sink):
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
    target_address, sink_address = target.getsockname(), sink.getsockname()
    cost = []
    try:
        for i in range(rounds):
            if mode == "spin":
                spin(0.020)
            else:
                time.sleep(0.020 if mode == "sleep" else 0.019)
                if mode == "sleep, warm send, spin":  # as SendPathWarmer.warm: send, read back
                    sender.sendto(FRAME, sink_address)
                    drain(sink)
                if mode != "sleep":
                    spin(0.001)
            t0 = time.thread_time_ns()
            sender.sendto(FRAME, target_address)
            cost.append(time.thread_time_ns() - t0)
            if i % 50 == 0:
                drain(target)
    finally:
        for sock in (target, sink, sender):
            sock.close()
    return np.array(cost[20:]) / 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=500, help="sends per mode (default 500)")
    parser.add_argument("--repeats", type=int, default=2, help="passes over the modes, interleaved (default 2)")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()
    modes = ["sleep", "sleep, spin", "sleep, warm send, spin", "spin"]
    costs: dict[str, list[np.ndarray]] = {mode: [] for mode in modes}
    for _ in range(args.repeats):
        for mode in modes:
            costs[mode].append(measure(mode, args.rounds))
    table = ["| before the sendto | sends | sendto CPU P50 / P90 | against sleep (P50) |", "|---|---|---|---|"]
    base = np.median(np.concatenate(costs["sleep"]))
    for mode in modes:
        c = np.concatenate(costs[mode])
        table.append(f"| {mode} | {c.size} | {np.median(c):.0f} / {np.percentile(c, 90):.0f} µs | "
                     f"{np.median(c) / base:.2f} |")
        print(table[-1], flush=True)
    body = "\n".join([
        "## A sendto after a sleep (`tools/bench/bench_cold_send.py`)", "",
        f"`.venv/bin/python tools/bench/bench_cold_send.py --write`: a 65-byte datagram to a loopback socket every "
        f"20 ms, the sender's CPU time per sendto; {args.repeats} interleaved passes of {args.rounds} sends per mode. "
        "The warm send is a sendto to another socket of ours 1 ms before (what the executor's warm-up does, "
        "`mavlink.send_path.SendPathWarmer`).", "", *table])
    if args.write:
        write_section("bench_cold_send", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
