#!/usr/bin/env python3
"""FastDreamer against stop-and-wait on the same latency traces (simulated clock).

For each P50 latency (the paper's measured pipelines: 0.8, 1.1, 3.2 and 11.2 s; P95 2 % above
P50, lognormal), a simulated flight of --duration seconds at 3 m/s runs with both policies on the
same trace: FastDreamer prepares the next proposal while the committed plan is flown;
stop-and-wait requests only once the plan has ended and the vehicle holds. The waiting fraction
is the time spent braking or holding in the fallback over the flight time.

    .venv/bin/python tools/bench/bench_scheduler.py --write
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter

import numpy as np

from _report import write_section  # this folder's helper (the script's directory is on sys.path)
from diffwam_exec.scheduling.scheduler import SchedulerConfig
from diffwam_exec.sim.scheduler_flight import SimulatedFlight

P50S = (0.8, 1.1, 3.2, 11.2)


def trace(p50_s: float, n: int, seed: int) -> np.ndarray:
    sigma = np.log(1.02) / 1.6449  # P95 / P50 = 1.02
    return p50_s * np.exp(sigma * np.random.default_rng(seed).standard_normal(n))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=120.0, help="simulated flight time in s (default 120)")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()
    rows = []
    for p50 in P50S:
        latencies = trace(p50, 200, seed=int(p50 * 10))
        results = {}
        for policy in ("fastdreamer", "stop_and_wait"):
            config = SchedulerConfig(policy=policy, request_timeout_s=60.0)
            flight = SimulatedFlight(latencies, config=config, horizon_s=6.0)
            flight.run(args.duration)
            outcomes = Counter(r.outcome for r in flight.scheduler.records)
            results[policy] = (flight.waiting_fraction(), outcomes)
        # Does the next request fit? After a handoff Delta ~ L after capture, a 5 s proposal leaves
        # a committed horizon of about 5 - L; the request needs L + M + R of it.
        # L and M as the scheduler itself estimated them (the margin grows with the latency's spread).
        reserve = max(r.reserve_s for r in flight.scheduler.records)
        margin = max(r.margin_s for r in flight.scheduler.records)
        fits = p50 + margin + reserve < 5.0 - p50
        if fits:
            assert results["fastdreamer"][0] == 0.0, "FastDreamer waited although latency + margin + reserve fit"
        results["fits"] = fits
        rows.append((p50, results))
        fd, sw = results["fastdreamer"], results["stop_and_wait"]
        print(f"P50 {p50:5.1f} s: waiting fraction FastDreamer {fd[0]:6.1%} ({dict(fd[1])}), "
              f"stop-and-wait {sw[0]:6.1%} ({dict(sw[1])})")
    if args.write:
        table = "\n".join(
            f"| {p50:.1f} | {'yes' if r['fits'] else 'no'} | {r['fastdreamer'][0]:.1%} | {r['fastdreamer'][1].get('accepted', 0)} | "
            f"{r['stop_and_wait'][0]:.1%} | {r['stop_and_wait'][1].get('accepted', 0)} |" for p50, r in rows)
        body = f"""## FastDreamer against stop-and-wait (`tools/bench/bench_scheduler.py`)

Command: `.venv/bin/python tools/bench/bench_scheduler.py --write` ({args.duration:.0f} s of simulated
flight at 3 m/s per run, 5 s proposals, the same lognormal latency trace (P95 = 1.02 x P50) for
both policies; the waiting fraction is the time braking or holding in the fallback over the flight).

| latency P50 (s) | L + M + R fits in the horizon left (≈ 5 s − L) | FastDreamer waiting | FastDreamer handoffs | stop-and-wait waiting | stop-and-wait handoffs |
|---:|:---:|---:|---:|---:|---:|
{table}

Where latency + margin + reserve fits in the horizon a handoff leaves (0.8 and 1.1 s), FastDreamer
never waits (the script asserts it) while stop-and-wait holds for every proposal's latency. At
3.2 s a 5 s proposal activated ~3.3 s after its capture leaves ~1.7 s, less than the next
request needs (3.2 s + the 1.3 s brake reserve), so FastDreamer too brakes and holds between
proposals, though it still hands off more often; at 11.2 s both mostly hold."""
        print(f"wrote {write_section('bench_scheduler', body)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
