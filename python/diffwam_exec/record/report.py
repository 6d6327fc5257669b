"""Figures and a summary table from a flight record alone (``diffwam-exec report RECORD``).

The summary is recomputed from the raw events (requests, fallbacks, the flight's span), not
copied from the executor's own summary, so that comparing the two checks the record. Figures
(matplotlib, Agg: no display needed), PNG:

* ``top_view.png``: north/east of the executed path, each committed plan, each proposal as
  lifted, each transition (thick) and handoff point, and the mission's targets;
* ``timeline.png``: how many requests are in flight over time, then one row per request as in the paper's fig:async: t_n, u_n, r_n, t_h, e_n,
  the fallback deadline e - R and the outcome; fallback intervals shaded;
* ``kinematics.png``: speed, acceleration and jerk of the reference (setpoints) and of the
  vehicle (estimates) over time, handoffs, near-stops and reversals (``record.flight_quality``) marked;
* ``latency.png``: per-stage latency P50/P95 measured in this flight beside the paper's
  pipeline latencies (tab:runtime_archived).
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Sequence
from functools import partial

import numpy as np

from diffwam_exec.core.reference import SAMPLE
from diffwam_exec.record.flight_quality import FlightQuality, finite_difference_jerk, flight_quality
from diffwam_exec.record.flight_record import FlightRecord, read_record
from diffwam_exec.record.recorder import CONFIG, ESTIMATE, FALLBACK, PLAN, PROPOSAL, REQUEST, SETPOINT, STAGE, SUMMARY

OUTCOMES = ("accepted", "rejected", "missed_handoff", "unfinished", "superseded")
OUTCOME_COLOURS = {"accepted": "tab:green", "rejected": "tab:red", "missed_handoff": "tab:orange",
                   "unfinished": "tab:gray", "superseded": "tab:purple"}

# tab:runtime_archived: (configuration, P50 s, P95 s), BF16 model-pipeline latencies.
PAPER_PIPELINES = (("DiffWAM, 2x H20", 11.199, 11.273), ("DiffWAM-Flash, 2x H20", 3.182, 3.242),
                   ("DiffWAM, 8x H20", 3.605, 3.820), ("DiffWAM-Flash, 8x H20", 0.835, 0.912),
                   ("DiffWAM, AGX Thor", 3.796, 3.851), ("DiffWAM-Flash, AGX Thor", 1.080, 1.101))
FIGURES = ("top_view.png", "timeline.png", "kinematics.png", "latency.png")


def flight_span(record: FlightRecord) -> tuple[float, float]:
    """[start, end] of the flight (s): the initial plan's commit to the summary (or last event)."""
    initial = [t for t, m in record.on(PLAN) if m["why"] == "initial"]
    summary = record.on(SUMMARY)
    t_start = initial[0] if initial else min(t for _, t, _ in record.events)
    t_end = summary[-1][1]["t_end_s"] if summary else max(t for _, t, _ in record.events)
    return t_start, t_end


def fallback_intervals(record: FlightRecord, t_end_s: float) -> list[tuple[float, float]]:
    intervals, start = [], None
    for t, message in record.on(FALLBACK):
        if message["event"] == "entered" and start is None:
            start = t
        elif message["event"] == "left" and start is not None:
            intervals.append((start, t))
            start = None
    if start is not None:
        intervals.append((start, t_end_s))
    return intervals


def record_quality(record: FlightRecord) -> FlightQuality | None:
    """The flight-quality metrics (``diffwam_exec.record.flight_quality``) of the record's setpoints,
    jerk by finite differences of their acceleration, each setpoint's stage from the STAGE
    events and the stages' maneuvers and targets from CONFIG; None without setpoints."""
    setpoints = [(ts, m) for ts, m in record.on(SETPOINT) if all(key in m for key in ("p_ned", "v_ned", "a_ned"))]
    if len(setpoints) < 3:
        return None
    t = _array([ts for ts, _ in setpoints])
    order = np.argsort(t, kind="stable")
    t = t[order]
    p, v, a = (_array([m[key] for _, m in setpoints])[order] for key in ("p_ned", "v_ned", "a_ned"))
    keep = np.concatenate([[True], np.diff(t) > 1e-6])
    t, p, v, a = t[keep], p[keep], v[keep], a[keep]
    j = np.zeros_like(a)
    later, jerk = finite_difference_jerk(t, a)
    j[later] = jerk
    completed = sorted(ts for ts, m in record.on(STAGE) if m["event"] == "completed")
    stage_index = np.searchsorted(np.array(completed), t, side="right")
    configs = record.on(CONFIG)
    stages = configs[-1][1].get("stages", []) if configs else []
    maneuvers = [stage["maneuver"] for stage in stages]
    targets = [np.array(stage["params"]["target_w"], dtype=np.float64) if "target_w" in stage.get("params", {})
               else None for stage in stages]
    return flight_quality(t, p, v, j, stage_index, maneuvers, targets)


def summarize(record: FlightRecord, quality: FlightQuality | None = None) -> dict:
    """The flight's figures recomputed from the record: outcome counts, preparation latency
    P50/P95 (s), waiting fraction (fallback time over flight time), stages completed, and the
    flight quality of the setpoints (near-stops, reversals, the integral of |j|^2; ``record_quality``)
    with the handoffs that joined with p and v only. ``quality``: ``record_quality(record)`` if
    the caller has it already."""
    requests = [m for _, m in record.on(REQUEST)]
    t_start, t_end = flight_span(record)
    counts = Counter(r["outcome"] for r in requests)
    preparation = [r["preparation_s"] for r in requests if r["preparation_s"] is not None]
    waited = sum(max(0.0, min(b, t_end) - max(a, t_start)) for a, b in fallback_intervals(record, t_end))
    stages = [m["stage_index"] for _, m in record.on(STAGE) if m["event"] == "completed"]
    quality = record_quality(record) if quality is None else quality
    handoffs = [m for _, m in record.on(PLAN) if m["why"] == "handoff"]
    return {"near_stops": None if quality is None else len(quality.near_stops),
            "reversals": None if quality is None else len(quality.reversals),
            "jerk_energy": None if quality is None else quality.jerk_energy,
            "pv_only_joins": sum(1 for m in handoffs if m.get("acceleration_continuous") is False),
            "handoffs": len(handoffs),
            "outcomes": {name: counts.get(name, 0) for name in OUTCOMES}, "requests": len(requests),
            "preparation_p50_s": float(np.percentile(preparation, 50)) if preparation else None,
            "preparation_p95_s": float(np.percentile(preparation, 95)) if preparation else None,
            "waiting_fraction": waited / (t_end - t_start) if t_end > t_start else 0.0,
            "stages_completed": stages, "t_start_s": t_start, "t_end_s": t_end,
            "mission_completed": any(m["event"] == "mission_completed" for _, m in record.on(STAGE))}


def summary_table(summary: dict, extra_rows: Sequence[tuple[str, str]] = ()) -> str:
    """The summary as aligned "name  value" lines (the executor adds its own rows, the tick's)."""
    rows = [("flight time", f"{summary['t_end_s'] - summary['t_start_s']:.1f} s"),
            ("mission completed", "yes" if summary["mission_completed"] else "no"),
            ("stages completed", ", ".join(map(str, summary["stages_completed"])) or "none"),
            ("requests", str(summary["requests"]))]
    rows += [(f"  {name}", str(count)) for name, count in summary["outcomes"].items()]
    p50, p95 = summary["preparation_p50_s"], summary["preparation_p95_s"]
    rows += [("preparation P50 / P95", "-" if p50 is None else f"{p50:.3f} / {p95:.3f} s"),
             ("waiting fraction", f"{100 * summary['waiting_fraction']:.1f} %")]
    if summary.get("reversals") is not None:
        rows += [("near-stops (cruise stages)", str(summary["near_stops"])), ("reversals", str(summary["reversals"])),
                 ("integral of |jerk|^2", f"{summary['jerk_energy']:.1f} m^2/s^5"),
                 ("p+v-only joins", f"{summary['pv_only_joins']} of {summary['handoffs']} handoffs")]
    rows += list(extra_rows)
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"  {name:<{width}}  {value}" for name, value in rows)


# -- figures -------------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # no display
    import matplotlib.pyplot as plt

    return plt


def _array(values) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def top_view(record: FlightRecord, path: str) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 8), dpi=100)
    plans = record.on(PLAN)
    for i, (t, plan) in enumerate(plans):
        p = _array(plan["p_ned"])
        ax.plot(p[:, 1], p[:, 0], color="tab:blue", lw=0.6, alpha=0.35, label="committed plans" if i == 0 else None)
    first_proposal = True
    for _, proposal in record.on(PROPOSAL):
        if "p_w_bk" in proposal:
            p = _array(proposal["p_w_bk"])
            ax.plot(p[:, 1], p[:, 0], ":", color="tab:orange", lw=0.8, alpha=0.6,
                    label="proposals (lifted)" if first_proposal else None)
            first_proposal = False
    first = True
    for _, plan in plans:
        duration = plan.get("transition_duration_s")
        if plan["why"] != "handoff" or duration is None:
            continue
        t = _array(plan["t_s"])
        p = _array(plan["p_ned"])
        inside = t <= plan["start_s"] + duration + 1e-9
        ax.plot(p[inside, 1], p[inside, 0], color="tab:red", lw=2.0, label="transitions" if first else None)
        ax.plot(p[0, 1], p[0, 0], "o", color="tab:red", ms=3, label="handoff points" if first else None)
        first = False
    fallbacks = [(t, m) for t, m in record.on(FALLBACK) if m["event"] == "entered"]
    for i, (_, m) in enumerate(fallbacks):
        hold = m["hold_position_ned"]
        ax.plot(hold[1], hold[0], "s", color="black", ms=6, mfc="none", label="fallback hold" if i == 0 else None)
    estimates = record.on(ESTIMATE)
    if estimates:
        p = _array([m["s"][:3] for _, m in estimates])
        ax.plot(p[:, 1], p[:, 0], color="black", lw=1.4, label="executed (estimate)")
    config = record.first(CONFIG) or {}
    targets: dict[tuple, list[str]] = {}  # one marker per target, naming every stage about it
    for i, stage in enumerate(config.get("stages", [])):
        target = stage["params"].get("target_w")
        if target is not None:
            name = stage["params"].get("target_id", "")
            targets.setdefault(tuple(target), []).append(f"{i}: {stage['maneuver']}" + (f" ({name})" if name else ""))
    for i, (target, labels) in enumerate(targets.items()):
        ax.plot(target[1], target[0], "*", color="tab:green", ms=14, label="mission targets" if i == 0 else None)
        ax.annotate("\n".join(labels), (target[1], target[0]), textcoords="offset points", xytext=(8, 6), fontsize=8)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Top view: executed path, plans, proposals, transitions")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def requests_in_flight_over_time(requests: list[dict], t_end_s: float) -> tuple[list[float], list[int]]:
    """Step points (time, count) of the requests launched and not yet ready (or ended without a
    result) over the flight, from the REQUEST records."""
    events = []
    for r in requests:
        end = r["t_ready_s"] if r["t_ready_s"] is not None else t_end_s
        events += [(r["t_launch_s"], 1), (end, -1)]
    times, counts, count = [], [], 0
    for t_s, change in sorted(events, key=lambda event: (event[0], event[1])):
        count += change
        times.append(t_s)
        counts.append(count)
    return times, counts


def timeline(record: FlightRecord, path: str) -> None:
    plt = _pyplot()
    requests = [m for _, m in record.on(REQUEST)]
    t_start, t_end = flight_span(record)
    height = max(5.0, 0.22 * len(requests) + 1.5)  # room for the legend even in a short flight
    fig, (count_ax, ax) = plt.subplots(2, 1, figsize=(11, min(height, 30.0) + 1.2), dpi=100, sharex=True,
                                       gridspec_kw={"height_ratios": [1.2, min(height, 30.0)]})
    # Requests in flight at once (launched, not yet ready): with max_in_flight > 1 the rows overlap
    # in time, and this shows by how much.
    times, counts = requests_in_flight_over_time(requests, t_end)
    count_ax.step(np.asarray(times) - t_start, counts, where="post", color="tab:blue", lw=1.2)
    count_ax.set_ylabel("in flight", fontsize=8)
    count_ax.set_ylim(0, max([1, *counts]) + 0.5)
    count_ax.grid(True, alpha=0.3)
    for a, b in fallback_intervals(record, t_end):
        ax.axvspan(a - t_start, b - t_start, color="tab:red", alpha=0.12, lw=0)
    for r in requests:
        y = r["request_id"]
        colour = OUTCOME_COLOURS.get(r["outcome"], "black")
        ready = r["t_ready_s"] if r["t_ready_s"] is not None else r["t_handoff_s"]
        ax.plot([r["t_launch_s"] - t_start, ready - t_start], [y, y], color=colour, lw=3, solid_capstyle="butt")
        ax.plot(r["t_capture_s"] - t_start, y, "|", color="black", ms=7)
        ax.plot(r["t_handoff_s"] - t_start, y, "v", color=colour, ms=5)
        ax.plot(r["t_expiry_s"] - t_start, y, "x", color="gray", ms=5)
        ax.plot(r["t_expiry_s"] - r["reserve_s"] - t_start, y, "|", color="tab:red", ms=9)
        if r["t_activated_s"] is not None:
            ax.plot(r["t_activated_s"] - t_start, y, ".", color="black", ms=4)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color=c, lw=3, label=f"{name}: u_n to r_n") for name, c in OUTCOME_COLOURS.items()]
    handles += [Line2D([], [], marker="|", ls="", color="black", label="t_n capture"),
                Line2D([], [], marker="v", ls="", color="tab:green", label="t_h handoff"),
                Line2D([], [], marker=".", ls="", color="black", label="activated"),
                Line2D([], [], marker="x", ls="", color="gray", label="e_n expiry"),
                Line2D([], [], marker="|", ls="", color="tab:red", label="e_n - R fallback deadline"),
                Patch(color="tab:red", alpha=0.12, label="fallback")]
    ax.legend(handles=handles, loc="lower left", fontsize=7, ncol=2)  # requests run top left to bottom right
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("request")
    ax.invert_yaxis()
    ax.grid(True, axis="x", alpha=0.3)
    count_ax.set_title("Requests: capture, launch, ready, handoff, expiry (fig:async), and how many are in flight")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _norms_and_jerk(t: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """|v|, |a|, and |j| by finite differences of a (at the midpoints' times)."""
    later, j = finite_difference_jerk(t, a)
    tj = 0.5 * (t[later] + t[later - 1])
    return np.linalg.norm(v, axis=1), np.linalg.norm(a, axis=1), tj, np.linalg.norm(j, axis=1)


def kinematics(record: FlightRecord, path: str, quality: FlightQuality | None = None) -> None:
    """Speed, acceleration and jerk of the setpoints and the estimate, with the handoffs and the
    near-stops and reversals of ``quality`` (default: ``record_quality(record)``) marked."""
    plt = _pyplot()
    t_start, _ = flight_span(record)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), dpi=100, sharex=True)
    setpoints = record.on(SETPOINT)
    estimates = record.on(ESTIMATE)
    series = []
    if setpoints:
        t = _array([ts for ts, _ in setpoints]) - t_start
        series.append(("reference (setpoints)", "tab:blue", t, _array([m["v_ned"] for _, m in setpoints]),
                       _array([m["a_ned"] for _, m in setpoints])))
    if estimates:
        t = _array([ts for ts, _ in estimates]) - t_start
        s = _array([m["s"] for _, m in estimates])
        series.append(("vehicle (estimate)", "black", t, s[:, SAMPLE.v], s[:, SAMPLE.a]))
    for label, colour, t, v, a in series:
        speed, accel, tj, jerk = _norms_and_jerk(t, v, a)
        axes[0].plot(t, speed, color=colour, lw=0.9, label=label)
        axes[1].plot(t, accel, color=colour, lw=0.9, label=label)
        axes[2].plot(tj, jerk, color=colour, lw=0.7, label=label, alpha=0.8)
    handoffs = [m["start_s"] - t_start for _, m in record.on(PLAN) if m["why"] == "handoff"]
    quality = record_quality(record) if quality is None else quality
    episodes = [] if quality is None else [
        *(("near-stop", "tab:orange", e) for e in quality.near_stops), *(("reversal", "tab:red", e) for e in quality.reversals)]
    for ax in axes:
        for i, th in enumerate(handoffs):
            ax.axvline(th, color="tab:gray", lw=0.5, alpha=0.4, label="handoff" if i == 0 and ax is axes[0] else None)
        labelled = set()
        for kind, colour, episode in episodes:
            ax.axvspan(episode.t_start_s - t_start, max(episode.t_end_s, episode.t_start_s + 0.05) - t_start,
                       color=colour, alpha=0.25, lw=0,
                       label=f"{kind} ({sum(1 for k, _, _ in episodes if k == kind)})"
                       if ax is axes[0] and kind not in labelled else None)
            labelled.add(kind)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("speed (m/s)")
    axes[1].set_ylabel("|acceleration| (m/s²)")
    axes[2].set_ylabel("|jerk| (m/s³)")
    axes[2].set_xlabel("time since start (s)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title("Speed, acceleration and jerk: reference and vehicle; handoffs, near-stops and reversals marked")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def stage_latency(record: FlightRecord) -> dict[str, tuple[float, float]]:
    """Stage -> (P50, P95) s over the flight's results with timings, plus "total" (the reported
    latency) and "preparation" (d_n = r_n - u_n from the requests)."""
    timings: dict[str, list[float]] = {}
    totals = []
    for _, m in record.on(PROPOSAL):
        for name, value in m.get("stage_timings_s", {}).items():
            timings.setdefault(name, []).append(value)
        if m.get("stage_timings_s"):
            totals.append(m["latency_s"])
    out = {name: (float(np.percentile(v, 50)), float(np.percentile(v, 95))) for name, v in timings.items()}
    if totals:
        out["source total"] = (float(np.percentile(totals, 50)), float(np.percentile(totals, 95)))
    preparation = [m["preparation_s"] for _, m in record.on(REQUEST) if m["preparation_s"] is not None]
    if preparation:
        out["preparation d_n"] = (float(np.percentile(preparation, 50)), float(np.percentile(preparation, 95)))
    return out


def latency(record: FlightRecord, path: str) -> None:
    plt = _pyplot()
    measured = stage_latency(record)
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 5), dpi=100, gridspec_kw={"width_ratios": [1.2, 1]})
    names = list(measured)
    x = np.arange(len(names))
    p50 = [measured[n][0] for n in names]
    p95 = [measured[n][1] for n in names]
    left.bar(x - 0.2, p50, 0.4, label="P50", color="tab:blue")
    left.bar(x + 0.2, p95, 0.4, label="P95", color="tab:cyan")
    left.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    left.set_ylabel("seconds")
    left.set_title("This flight: latency per stage")
    left.legend(fontsize=8)
    left.grid(True, axis="y", alpha=0.3)
    labels = [name for name, _, _ in PAPER_PIPELINES]
    y = np.arange(len(labels))
    right.barh(y - 0.2, [p for _, p, _ in PAPER_PIPELINES], 0.4, color="tab:gray", label="paper P50")
    right.barh(y + 0.2, [p for _, _, p in PAPER_PIPELINES], 0.4, color="silver", label="paper P95")
    if "source total" in measured:
        right.axvline(measured["source total"][0], color="tab:blue", ls="--", label="this flight, source P50")
    right.set_yticks(y, labels, fontsize=8)
    right.set_xlabel("seconds")
    right.set_title("Paper: model-pipeline latency (tab:runtime_archived)")
    right.legend(fontsize=8)
    right.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def make_figures(record: FlightRecord, out_dir: str, quality: FlightQuality | None = None) -> list[str]:
    """All four figures into ``out_dir`` (created); returns their paths. ``quality``:
    ``record_quality(record)`` if the caller has it already."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, draw in zip(FIGURES, (top_view, timeline, partial(kinematics, quality=quality), latency)):
        path = os.path.join(out_dir, name)
        draw(record, path)
        paths.append(path)
    return paths


def report(record_path: str, out_dir: str | None = None, out=None) -> dict:
    """Reads ``record_path``, writes the figures (default: a folder beside the record named like
    it) and prints the summary table; returns the recomputed summary."""
    import sys

    out = sys.stdout if out is None else out
    record = read_record(record_path)
    if not record.events:
        raise ValueError(f"{record_path}: no events in the record")
    quality = record_quality(record)
    summary = summarize(record, quality)
    out_dir = out_dir or os.path.splitext(record_path)[0]
    paths = make_figures(record, out_dir, quality)
    status = "complete" if record.complete else "cut off (read up to its last complete event)"
    print(f"record {record_path}: {len(record.events)} events, {status}", file=out)
    print(summary_table(summary), file=out)
    print("figures:\n" + "\n".join(f"  {p}" for p in paths), file=out)
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="diffwam-exec report", description="Figures and a summary table "
                                     "from a flight record (.mcap) alone.")
    parser.add_argument("record", help="the flight record (.mcap)")
    parser.add_argument("--out", metavar="DIR", help="where the figures go (default: beside the record)")
    args = parser.parse_args(argv)
    if not os.path.isfile(args.record):
        print(f"diffwam-exec report: error: no such record: {args.record}")
        return 2
    try:
        report(args.record, args.out)
    except ValueError as error:
        print(f"diffwam-exec report: error: {error}")
        return 2
    return 0
