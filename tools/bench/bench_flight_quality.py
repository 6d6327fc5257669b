#!/usr/bin/env python3
"""Flight quality: how smooth the flown reference is, ours against the peers' handoff policies.

Every built-in mission on ``MissionFlight`` (the executor's whole decision path on a simulated
clock; the vehicle flies the setpoints exactly), seeds 0-9, proposals ``none`` (perfect),
``mild`` and ``model_like`` (``sources.Imperfections``), DiffWAM-Flash latency on AGX Thor. Each
flight is flown once per handoff policy (``handoff.HANDOFF_POLICIES``) on the same proposals:
the scripted source draws the same answers for the same seed and request sequence, and the
requests stay in step as long as the policies keep the same cadence.

Metrics from the setpoints (``diffwam_exec.record.flight_quality``): near-stops in cruise stages,
reversals, the integral of |j|^2, mission time and path length against our own perfect-proposal
flight of the same mission and seed, the orbit radius's spread, the waiting fraction, and the
handoffs that joined with p and v only (an acceleration step). With perfect proposals, each
mission's deviation from its ideal path.

With ``--sim``, instead: one ``diffwam-exec --sim`` demo flight per autopilot persona through
MAVLink (its simulated vehicle lags the setpoints; mild proposals, as the demo flies), the same
metrics from each flight record (``report.summarize``).

    .venv/bin/python tools/bench/bench_flight_quality.py --write
    .venv/bin/python tools/bench/bench_flight_quality.py --sim --write
    .venv/bin/python tools/bench/bench_flight_quality.py --seeds 3 --missions square   # quick look
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from diffwam_exec.planning.handoff_config import HANDOFF_POLICIES, HandoffConfig
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.sim.mission_flight import MissionFlight
from diffwam_exec.mission.builtin import BUILT_IN_MISSIONS
from diffwam_exec.record.flight_record import read_record
from diffwam_exec.record.flight_quality import polyline_deviation_m
from diffwam_exec.record.recorder import PLAN, MemoryRecorder
from diffwam_exec.record.report import summarize
from diffwam_exec.scheduling.scheduler import SchedulerConfig
from diffwam_exec.sources import Imperfections, ScriptedSource

from _report import write_section  # this folder's helper (the script's directory is on sys.path)

START_NED = np.array([0.0, 0.0, -2.0])
IMPERFECTIONS = {"none": Imperfections(), "mild": Imperfections.mild(), "model_like": Imperfections.model_like()}
POLICY_NAMES = {"progress": "ours", "replace": "replace at arrival", "elapsed": "drop elapsed prefix",
                "ensemble": "ACT ensembling"}
TARGETS = {"none": (0, 0, 1.0, 1.0), "mild": (0, 0, 1.5, 1.1), "model_like": (0, 1, 2.0, 1.2)}
"""The issue's targets per imperfection: reversals, near-stops, jerk energy and mission time
(both against the perfect-proposal flight)."""

PACE_EXPONENT = 5
"""The same path flown k times slower (t -> k t) has its jerk divided by k^3 and lasts k times
longer, so its integral of |j|^2 dt is divided by k^5: a flight's jerk ratio times its time
ratio to the fifth is its jerk at the perfect flight's pace (a slower policy is not smoother
for that alone)."""


@dataclass
class Flight:
    mission: str
    imperfection: str
    seed: int
    policy: str
    completed: bool
    quality: dict
    waiting_fraction: float
    pv_joins: int
    handoffs: int
    path_deviation_m: float | None
    seconds: float


def ideal_deviation_m(mission: str, p_ned: np.ndarray, stage_index: np.ndarray, stages) -> float | None:
    """Largest horizontal distance of the flown path from the mission's ideal path (m):
    ``square``, the 5 m square of its legs; ``demo``, the orbit's circle (radius the median
    distance to the tree) during the orbit stage; None for others."""
    if mission == "square":
        corners = START_NED[:2] + np.array([[0, 0], [5, 0], [5, 5], [0, 5], [0, 0]], dtype=float)
        return polyline_deviation_m(p_ned[:, :2], corners)
    if mission == "demo":
        orbit = [i for i, stage in enumerate(stages) if stage.maneuver == "orbit"][0]
        inside = stage_index == orbit
        radius = np.hypot(*(p_ned[inside, :2] - stages[orbit].target_w[:2]).T)
        return float(np.max(np.abs(radius - np.median(radius))))
    return None


def fly(mission: str, imperfection: str, seed: int, policy: str, max_s: float = 150.0) -> Flight:
    stages = BUILT_IN_MISSIONS[mission](START_NED, 0.0, 0.0)
    source = ScriptedStageSource(ScriptedSource(seed, None, IMPERFECTIONS[imperfection]))
    recorder = MemoryRecorder()
    config = SchedulerConfig(tick_period_s=0.02, handoff=HandoffConfig(policy=policy))
    flight = MissionFlight(stages, source, start_ned=START_NED, tick_s=0.02, config=config, recorder=recorder,
                           mission_id=f"{mission}-{seed}")
    start = time.perf_counter()
    summary = flight.run(max_s)
    seconds = time.perf_counter() - start
    quality = flight.quality()
    handoffs = [m for _, m in recorder.on(PLAN) if m["why"] == "handoff"]
    deviation = None
    if imperfection == "none":
        deviation = ideal_deviation_m(mission, flight.log.positions_ned(), np.array(flight.log.stage_indices), stages)
    return Flight(mission, imperfection, seed, policy, bool(summary["mission_completed"]), quality.row(),
                  float(summary["waiting_fraction"]), sum(1 for m in handoffs if m["acceleration_continuous"] is False),
                  len(handoffs), deviation, seconds)


def table(flights: list[Flight], missions: list[str]) -> str:
    perfect = {(f.mission, f.seed): f for f in flights if f.imperfection == "none" and f.policy == "progress"}
    groups = defaultdict(list)
    for f in flights:
        groups[(f.mission, f.imperfection, f.policy)].append(f)
    lines = ["| mission | proposals | policy | completed | reversals max (mean) | near-stops max (mean) | "
             "∫‖j‖², median (m²/s⁵) | ∫‖j‖² vs perfect, median (max) | ∫‖j‖² at the perfect pace, median | "
             "time vs perfect, median (max) | "
             "path vs perfect, median | orbit radius σ, median (m) | waiting, max | p+v-only joins |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for mission in missions:
        for imperfection in IMPERFECTIONS:
            for policy in HANDOFF_POLICIES:
                group = groups.get((mission, imperfection, policy))
                if not group:
                    continue
                reversals = [f.quality["reversals"] for f in group]
                stops = [f.quality["near_stops"] for f in group]
                jerk = [f.quality["jerk_energy"] / perfect[(f.mission, f.seed)].quality["jerk_energy"] for f in group]
                duration = [f.quality["duration_s"] / perfect[(f.mission, f.seed)].quality["duration_s"] for f in group]
                at_pace = [j * d**PACE_EXPONENT for j, d in zip(jerk, duration)]
                path = [f.quality["path_length_m"] / perfect[(f.mission, f.seed)].quality["path_length_m"] for f in group]
                orbit = [f.quality["orbit_radius_std_m"] for f in group if f.quality["orbit_radius_std_m"] is not None]
                lines.append(
                    f"| {mission} | {imperfection} | {POLICY_NAMES[policy]} | {sum(f.completed for f in group)}/{len(group)} "
                    f"| {max(reversals)} ({np.mean(reversals):.1f}) | {max(stops)} ({np.mean(stops):.1f}) "
                    f"| {np.median([f.quality['jerk_energy'] for f in group]):.1f} "
                    f"| {np.median(jerk):.2f}x ({max(jerk):.2f}x) | {np.median(at_pace):.2f}x "
                    f"| {np.median(duration):.2f}x ({max(duration):.2f}x) "
                    f"| {np.median(path):.2f}x | {f'{np.median(orbit):.3f}' if orbit else '-'} "
                    f"| {100 * max(f.waiting_fraction for f in group):.1f} % "
                    f"| {sum(f.pv_joins for f in group)} of {sum(f.handoffs for f in group)} |")
    return "\n".join(lines)


def targets_table(flights: list[Flight], missions: list[str]) -> str:
    """Per mission and proposals: how many of ours' seeds meet each of the issue's targets."""
    missed = targets_met(flights)
    names = ("reversals", "near-stops", "jerk", "time", "waiting", "completed")
    lines = ["| mission | proposals | seeds | " + " | ".join(f"{n} met" for n in names) + " |",
             "|---|---|---:|" + "---:|" * len(names)]
    for mission in missions:
        for imperfection in IMPERFECTIONS:
            seeds = sorted({f.seed for f in flights if f.mission == mission and f.imperfection == imperfection
                            and f.policy == "progress"})
            if not seeds:
                continue
            cells = []
            for name in names:
                failed = sum(1 for seed in seeds if f"{mission}/{imperfection}/seed {seed}: {name}" in missed)
                cells.append(f"{len(seeds) - failed}/{len(seeds)}")
            lines.append(f"| {mission} | {imperfection} | {len(seeds)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def targets_met(flights: list[Flight]) -> list[str]:
    """The issue's targets for our policy, per (mission, imperfection): the ones missed."""
    perfect = {(f.mission, f.seed): f for f in flights if f.imperfection == "none" and f.policy == "progress"}
    missed = []
    for f in flights:
        if f.policy != "progress":
            continue
        reversals, stops, jerk, duration = TARGETS[f.imperfection]
        base = perfect[(f.mission, f.seed)]
        checks = {"reversals": f.quality["reversals"] <= reversals, "near-stops": f.quality["near_stops"] <= stops,
                  "jerk": f.quality["jerk_energy"] <= jerk * base.quality["jerk_energy"] * (1 + 1e-9),
                  "time": f.quality["duration_s"] <= duration * base.quality["duration_s"] * (1 + 1e-9),
                  "waiting": f.waiting_fraction == 0.0, "completed": f.completed}
        missed += [f"{f.mission}/{f.imperfection}/seed {f.seed}: {name}" for name, ok in checks.items() if not ok]
    return missed


def geometry(flights: list[Flight]) -> str:
    lines = ["| mission | ideal path | largest deviation, median (max) over seeds |", "|---|---|---:|"]
    ideal = {"square": "the 5 m square of its legs", "demo": "the orbit's circle (orbit stage)"}
    for mission, what in ideal.items():
        values = [f.path_deviation_m for f in flights if f.mission == mission and f.policy == "progress"
                  and f.path_deviation_m is not None]
        if values:
            lines.append(f"| {mission} | {what} | {np.median(values):.3f} m ({max(values):.3f} m) |")
    return "\n".join(lines)


def sim_flights(speedup: float) -> str:
    """One --sim demo flight per persona through MAVLink; a table of their records' metrics."""
    lines = ["| autopilot persona | completed | flight time | reversals | near-stops | ∫‖j‖² (setpoints) | "
             "waiting | p+v-only joins |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    with tempfile.TemporaryDirectory() as directory:
        for autopilot in ("px4", "ardupilot"):
            path = f"{directory}/{autopilot}.mcap"
            subprocess.run([sys.executable, "-m", "diffwam_exec.cli", "--sim", "--autopilot", autopilot, "--speedup",
                            str(speedup), "--quiet", "--mission", "demo", "--record", path],
                           check=True, capture_output=True, text=True, timeout=600)
            s = summarize(read_record(path))
            lines.append(f"| {autopilot} | {'yes' if s['mission_completed'] else 'no'} | {s['t_end_s'] - s['t_start_s']:.1f} s "
                         f"| {s['reversals']} | {s['near_stops']} | {s['jerk_energy']:.1f} "
                         f"| {100 * s['waiting_fraction']:.1f} % | {s['pv_only_joins']} of {s['handoffs']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--missions", default=",".join(BUILT_IN_MISSIONS))
    parser.add_argument("--policies", default=",".join(HANDOFF_POLICIES))
    parser.add_argument("--sim", action="store_true", help="the two --sim flights through MAVLink instead")
    parser.add_argument("--speedup", type=float, default=4.0, help="--sim's clock speed-up (default 4)")
    parser.add_argument("--write", action="store_true", help="write the results into docs/BENCHMARKS.md")
    args = parser.parse_args(argv)
    if args.sim:
        start = time.perf_counter()
        table_sim = sim_flights(args.speedup)
        body = ("## Flight quality through MAVLink: the --sim demo per autopilot persona\n\n"
                f"`.venv/bin/python tools/bench/bench_flight_quality.py --sim --write` (`diffwam-exec --sim --mission demo "
                f"--speedup {args.speedup:g}`, mild proposals; the simulated vehicle lags the setpoints; "
                f"{time.perf_counter() - start:.0f} s). Metrics from each flight record's setpoints.\n\n" + table_sim)
        print(body)
        if args.write:
            print(f"\nwritten to {write_section('flight_quality_sim', body)}")
        return 0
    missions = args.missions.split(",")
    policies = args.policies.split(",")
    if "progress" not in policies:
        policies.insert(0, "progress")  # the perfect-proposal flights of ours are the reference
    start = time.perf_counter()
    flights = [fly(mission, imperfection, seed, policy) for mission in missions for imperfection in IMPERFECTIONS
               for seed in range(args.seeds) for policy in policies]
    elapsed = time.perf_counter() - start
    body = (f"## Flight quality: ours against the peers' handoff policies\n\n"
            f"`.venv/bin/python tools/bench/bench_flight_quality.py --write` ({len(flights)} flights on "
            f"`MissionFlight`, seeds 0-{args.seeds - 1}, DiffWAM-Flash latency; {elapsed:.0f} s on "
            f"{platform.machine()}, Python {platform.python_version()}). Metrics from the setpoints "
            "(`diffwam_exec.record.flight_quality`); ratios against our own perfect-proposal flight of the same mission "
            "and seed. Policies on the same proposals: ours (`progress`), replace at arrival (FUEL, EGO-Planner), "
            "drop the time-elapsed prefix (RTC, LeRobot), ACT-style temporal ensembling. "
            "\"∫‖j‖² at the perfect pace\" is the ratio times the time ratio to the fifth: the same path "
            "flown k times slower has k^-5 of the integral of |j|^2, so a policy that flies slower is not "
            "smoother for that alone.\n\n"
            + table(flights, missions) + "\n\n### Geometry with perfect proposals (ours)\n\n" + geometry(flights))
    body += ("\n\n### The issue's targets (ours)\n\nPer seed: reversals 0 (`none`, `mild`, `model_like`), "
             "near-stops 0 / 0 / ≤ 1, ∫‖j‖² ≤ 1x / 1.5x / 2x and mission time ≤ 1x / 1.1x / 1.2x of the "
             "perfect-proposal flight, waiting 0 %, mission completed.\n\n" + targets_table(flights, missions))
    print(body)
    if args.write:
        print(f"\nwritten to {write_section('flight_quality', body)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
