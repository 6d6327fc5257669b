#!/usr/bin/env python3
"""Requests in flight across the paper's six pipelines (tab:runtime_archived), against
stop-and-wait, and the latency margin's miss rate (simulated clock, deterministic).

1. ``SimulatedFlight`` (straight 5 s proposals at 3 m/s, --duration s of flight): for each
   pipeline's P50 / P95 (lognormal trace, the same for every policy), k = 1, 2, 3, 4 and auto,
   and stop-and-wait: waiting fraction, median update interval (between activations),
   handoffs, missed handoffs and superseded results; then the same on a single-slot server
   (processor sharing, ``server_slots = 1``). The latency model starts from the pipeline's own
   P50 / P95 (a user configures the pipeline they run), with terminal tails (R = 0).
2. ``MissionFlight`` of the ``demo`` mission (perfect proposals): mission time and waiting.
3. The conformal margin's miss rate for ε = 1, 5 and 10 % on 2000-request traces: stationary,
   heavy-tailed and a regime change from 1.08 s to 1.6 s, against the old P95 rule.

    .venv/bin/python tools/bench/bench_scheduler.py --write
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter

import numpy as np

from _report import write_section  # this folder's helper (the script's directory is on sys.path)
from diffwam_exec.mission.builtin import BUILT_IN_MISSIONS
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.scheduling.latency import LatencyEstimate, LatencyModel
from diffwam_exec.scheduling.launching import AUTO_ROOM_SHARE, requests_in_flight
from diffwam_exec.scheduling.scheduler import SchedulerConfig
from diffwam_exec.sim import latency_traces
from diffwam_exec.sim.mission_flight import MissionFlight
from diffwam_exec.sim.scheduler_flight import SimulatedFlight
from diffwam_exec.sources import ScriptedSource
from diffwam_exec.sources.scripted import Imperfections
from diffwam_exec.sources.simulated_latency import LatencyDistribution

PIPELINES = (("DiffWAM-Flash, 8xH20", 0.835, 0.912), ("DiffWAM-Flash, AGX Thor", 1.080, 1.101),
             ("DiffWAM-Flash, 2xH20", 3.182, 3.242), ("DiffWAM, 8xH20", 3.605, 3.820),
             ("DiffWAM, AGX Thor", 3.796, 3.851), ("DiffWAM, 2xH20", 11.199, 11.273))
POLICIES = (1, 2, 3, 4, "auto", "stop-and-wait")
HORIZON_S = 5.0
START = (0.0, 0.0, -2.0)


def prior(p50_s: float, p95_s: float) -> LatencyEstimate:
    return LatencyEstimate(p50_s, p95_s - p50_s + 0.01, p50_s, p95_s, samples=1)


def config_for(policy, slots: int | None) -> SchedulerConfig:
    stop_and_wait = policy == "stop-and-wait"
    return SchedulerConfig(policy="stop_and_wait" if stop_and_wait else "fastdreamer", request_timeout_s=60.0,
                           max_in_flight=1 if stop_and_wait else policy, server_slots=slots)


def simulated(p50_s: float, p95_s: float, policy, duration_s: float, slots: int | None) -> dict:
    trace = latency_traces.lognormal(p50_s, p95_s, 400, seed=int(p50_s * 1000))
    flight = SimulatedFlight(trace, config=config_for(policy, slots), horizon_s=6.0, slots=slots,
                             latency=LatencyModel(prior=prior(p50_s, p95_s)))
    flight.run(duration_s)
    outcomes = Counter(r.outcome for r in flight.scheduler.records)
    intervals = flight.update_intervals_s()
    return {"waiting": flight.waiting_fraction(), "interval": float(np.median(intervals)) if intervals else math.nan,
            "handoffs": outcomes["accepted"], "missed": outcomes["missed_handoff"],
            "superseded": outcomes["superseded"]}


def mission(p50_s: float, p95_s: float, policy) -> dict:
    source = ScriptedStageSource(ScriptedSource(0, LatencyDistribution(p50_s, p95_s, timeout_s=60.0), Imperfections()))
    stages = BUILT_IN_MISSIONS["demo"](START, 0.0, 0.0)
    flight = MissionFlight(stages, source, start_ned=START, tick_s=0.02, config=config_for(policy, None),
                           latency=LatencyModel(prior=prior(p50_s, p95_s)))
    summary = flight.run(600.0)
    duration = summary["t_end_s"] - summary["t_start_s"]
    quality = flight.quality()
    return {"completed": summary["mission_completed"], "time": duration,
            "waiting_s": summary["waiting_fraction"] * duration, "jerk": quality.jerk_energy,
            "near_stops": len(quality.near_stops)}


def analytic_limit(p50_s: float, p95_s: float) -> str:
    """What no schedule beats with 5 s proposals: a proposal activates no earlier than L + M
    after its capture, so it covers at most H - L - M of flight."""
    margin = p95_s - p50_s
    left = HORIZON_S - p50_s - margin
    if left <= 0.0:
        return (f"none: a proposal has run out {-left:.1f} s before it is ready; only one captured while "
                f"holding is of use, so at least L / (L + H) = {p50_s / (p50_s + HORIZON_S):.0%} waits")
    k = math.ceil(p50_s / left - 1e-9)
    return f"{left:.2f} s of each proposal left at activation: waiting 0 needs k >= {k} (auto: {requests_in_flight('auto', p50_s, margin, 0.0, HORIZON_S, 0.02)})"


def fmt_policy(policy) -> str:
    return policy if isinstance(policy, str) else f"k = {policy}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=120.0, help="simulated flight time in s (default 120)")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()
    started = time.perf_counter()
    sections = []
    for slots, title in ((None, "enough server slots"), (1, "one server slot (processor sharing)")):
        rows = []
        for name, p50, p95 in PIPELINES:
            for policy in POLICIES:
                r = simulated(p50, p95, policy, args.duration, slots)
                rows.append(f"| {name} | {p50:.3f} / {p95:.3f} | {fmt_policy(policy)} | {r['waiting']:.1%} | "
                            f"{r['interval']:.2f} | {r['handoffs']} | {r['missed']} | {r['superseded']} |")
                print(rows[-1], flush=True)
        sections.append((title, rows))
    limits = [f"| {name} | {p50:.3f} | {analytic_limit(p50, p95)} |" for name, p50, p95 in PIPELINES]
    missions = []
    for name, p50, p95 in PIPELINES:
        cells = []
        for policy in POLICIES:
            m = mission(p50, p95, policy)
            cells.append(f"{m['time']:.0f} s, {m['waiting_s']:.0f} s waiting, ∫‖j‖² {m['jerk']:.0f}, {m['near_stops']} near-stops"
                         + ("" if m["completed"] else " (incomplete)"))
        missions.append(f"| {name} | " + " | ".join(cells) + " |")
        print(missions[-1], flush=True)
    margins = []
    n = 2000
    traces = {"stationary 1.080 / 1.101 s": latency_traces.lognormal(1.080, 1.101, n, seed=1),
              "heavy-tailed (10 % Pareto stalls, index 1.5)": latency_traces.heavy_tailed(1.080, 1.101, n, seed=2),
              "regime change 1.08 -> 1.6 s at request 1000": latency_traces.regime_change(1.080, 1.6, n, seed=3)}
    for epsilon in (0.01, 0.05, 0.10):
        bound = epsilon + 1.96 * math.sqrt(epsilon * (1 - epsilon) / n)
        for trace_name, trace in traces.items():
            conformal = latency_traces.miss_rate(trace, LatencyModel(miss_rate=epsilon))
            p95_rule = latency_traces.miss_rate(trace, LatencyModel(miss_rate=None))
            assert conformal <= bound, (epsilon, trace_name, conformal, bound)
            margins.append(f"| {epsilon:.0%} | {trace_name} | {conformal:.2%} | {bound:.2%} | {p95_rule:.2%} |")
            print(margins[-1], flush=True)
    elapsed = time.perf_counter() - started
    if args.write:
        head = "| pipeline | P50 / P95 (s) | policy | waiting | update interval, median (s) | handoffs | missed | superseded |\n|---|---|---|---:|---:|---:|---:|---:|"
        tables = "\n\n".join(f"**{title}**\n\n{head}\n" + "\n".join(rows) for title, rows in sections)
        body = f"""## Requests in flight across the paper's pipelines (`tools/bench/bench_scheduler.py`)

Command: `.venv/bin/python tools/bench/bench_scheduler.py --write` ({elapsed:.0f} s; {args.duration:.0f} s of
simulated flight per run at 3 m/s, straight 5 s proposals, one lognormal latency trace per pipeline for every
policy; the latency model starts from the pipeline's P50 / P95; terminal tails (R = 0); launches L̂ / k apart;
"auto" spaces them within {AUTO_ROOM_SHARE:.0%} of the room H - L̂ - M). Waiting: time braking or holding in
the fallback over the flight.

{tables}

Launch spacing: evenly by L̂ / k. A launch driven by the handoff it must meet would launch as late as its budget
allows, so updates would come once per proposal horizon (about 5 s - L) instead of every L̂ / k. On one slot a
launch waits for the slot (`server_slots`): a second request on it would stretch both (processor sharing, each at
half speed), so k > 1 behaves as k = 1 there, and gains only from launching while a result is planned or pending.

What no schedule can beat with 5 s proposals (H): a proposal activates no earlier than L + M after its capture.

| pipeline | P50 (s) | the limit |
|---|---:|---|
{chr(10).join(limits)}

At 3.6 and 3.8 s the 1.2-1.4 s of each proposal left at activation is about what a transition needs: the handoff
planner refuses some of them (no feasible transition, or one that flies backwards near the proposal's end), and
the vehicle waits although the requests came in time.

**`MissionFlight`, the `demo` mission** (perfect proposals, scripted latency): mission time, time waiting,
∫‖j‖² of the setpoints (m²/s⁵) and near-stops in cruise stages. Pipelining shortens the slow pipelines' flights
and their waits, but at 3.2-3.8 s they still stop and go: ∫‖j‖² stays some 50-100x the Thor pipeline's.

| pipeline | {" | ".join(fmt_policy(p) for p in POLICIES)} |
|---|{"---|" * len(POLICIES)}
{chr(10).join(missions)}

**The latency margin's miss rate** (`LatencyModel(miss_rate=ε)`, a conformal quantile of the residuals with
adaptive conformal inference, γ = 0.05; {n} requests one after another, each late if its latency exceeded the
L̂ + M given before it). The bound is ε plus the binomial 95 % half-width; the P95 rule is the margin before
(P95 - P50 + 10 ms), which does not adapt.

| ε | trace | conformal miss rate | ε + bound | P95 rule |
|---:|---|---:|---:|---:|
{chr(10).join(margins)}"""
        print(f"wrote {write_section('bench_scheduler', body)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
