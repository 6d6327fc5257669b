"""One soak: the flight (``SoakFlight``), its run and report (``run_soak``, ``SoakReport``) and
its outputs (``write_outputs``, ``print_summary``)."""

from __future__ import annotations

import collections
import json
import math
import os
import re
import resource
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from diffwam_exec.errors import OutOfRangeError
from diffwam_exec.record.flight_record import McapRecorder, read_record
from diffwam_exec.mission.stages import Stage
from diffwam_exec.sim.mission_flight import MissionFlight
from diffwam_exec.record.recorder import LAUNCH, PLAN, REQUEST, STAGE
from diffwam_exec.scheduling.requests import ACCEPTED
from diffwam_exec.scheduling.scheduler import SchedulerConfig
from diffwam_exec.sources import STATUS_FAILED, STATUS_TIMEOUT
from diffwam_exec.sim.soak.checks import (
    Check,
    check_plans,
    check_requests,
    compare_record,
    first_violations,
    HANDOFFS_PER_HOUR,
    OUTCOMES,
    RSS_SLOPE_LIMIT_MB_PER_10_MIN,
    rss_slope_mb_per_10_min,
)
from diffwam_exec.sim.soak.faults import (
    DropoutRates,
    FAULT_KINDS,
    FaultInjectingSource,
    FaultRates,
    INJECTED_MESSAGE,
    OutageRates,
)
from diffwam_exec.sim.soak.mission import endless_mission, HOME_NED, MAX_STAGE_S, TICK_S
from diffwam_exec.sim.soak.monitors import CountingRecorder, rss_mb, RssSample, SetpointMonitor, Violation


RSS_PERIOD_S = 60.0
"""RSS sampling period in simulated seconds."""
# --------------------------------------------------------------------------------------------
# The flight

class SoakFlight(MissionFlight):
    """``MissionFlight`` with the soak's instruments: the setpoint log replaced by a
    ``SetpointMonitor``, telemetry dropouts (``DropoutRates``: the shell calls
    ``on_estimate_lost`` / ``on_estimate_restored``; the simulated estimate stream itself keeps
    coming, as MissionFlight feeds it every tick), a check after every tick that the committed
    plan covers the present, the fault kind of every request (one byte per request id) and the
    RSS every ``rss_period_s`` simulated seconds."""

    def __init__(self, stages: Sequence[Stage], source: FaultInjectingSource, seed: int,
                 dropouts: DropoutRates | None = None, rss_period_s: float = RSS_PERIOD_S, **kwargs) -> None:
        super().__init__(stages, source, **kwargs)
        self.fault_source = source
        self.monitor = SetpointMonitor(self.executor.config.handoff.limits, self.log.setpoints[0])
        self.log.setpoints = self.monitor  # type: ignore[assignment]  # MissionFlight only appends
        self.log.stage_indices = collections.deque(maxlen=1)  # type: ignore[assignment]  # bounded memory
        self.fault_codes = bytearray()  # FAULT_KINDS index per request id
        self.coverage_violations: list[Violation] = []
        self.dropouts = DropoutRates() if dropouts is None else dropouts
        self._dropout_rng = np.random.default_rng([seed, 3])
        self._next_dropout_s = self._draw_dropout_start(0.0)
        self._dropout_end_s: float | None = None
        self.dropouts_injected = 0
        self.rss_every = max(1, round(rss_period_s / self.tick_s))
        self._t_wall0 = time.perf_counter()
        self.rss: list[RssSample] = []
        self._sample_rss()

    def _draw_dropout_start(self, after_s: float) -> float:
        return after_s + float(self._dropout_rng.exponential(self.dropouts.mean_interval_s))

    def _sample_rss(self) -> None:
        self.rss.append(RssSample(self.now_s, time.perf_counter() - self._t_wall0, rss_mb(),
                                  len(self.executor.scheduler.records), len(self.executor.conditions)))

    def step(self) -> None:
        t_next = (self._step + 1) * self.tick_s
        if self._dropout_end_s is None and t_next >= self._next_dropout_s:
            self.executor.on_estimate_lost(t_next, "soak: injected telemetry dropout")
            self._dropout_end_s = t_next + float(self._dropout_rng.uniform(*self.dropouts.duration_s))
            self.dropouts_injected += 1
        elif self._dropout_end_s is not None and t_next >= self._dropout_end_s:
            self.executor.on_estimate_restored(t_next)
            self._next_dropout_s = self._draw_dropout_start(t_next)
            self._dropout_end_s = None
        super().step()
        committed = self.executor.scheduler.committed
        if not committed.start_s - 1e-9 <= self.now_s <= committed.expiry_s:
            self.coverage_violations.append(Violation(self.now_s, f"committed plan covers "
                                                      f"[{committed.start_s}, {committed.expiry_s}] s only"))
        if self._step % self.rss_every == 0:
            self._sample_rss()

    def _launch(self, now_s: float, request) -> None:
        super()._launch(now_s, request)
        if request.request_id != len(self.fault_codes):
            raise AssertionError(f"request {request.request_id} launched after {len(self.fault_codes)} requests")
        self.fault_codes.append(FAULT_KINDS.index(self.fault_source.last_fault))


# --------------------------------------------------------------------------------------------
# The soak


@dataclass
class SoakReport:
    """What a soak found: ``checks`` (all must pass), ``metrics`` (figures for the summary) and
    the RSS curve."""

    checks: list[Check]
    metrics: dict
    rss: list[RssSample] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(check.passed for check in self.checks)


@dataclass(frozen=True)
class SoakConfig:
    """One soak: ``duration_s`` simulated seconds with ``seed``; RSS every ``rss_period_s``
    simulated seconds, flat if its second-half slope is below ``rss_slope_limit_mb_per_10_min``;
    at least ``handoffs_per_hour`` accepted requests per simulated hour; the faults."""

    duration_s: float = 3600.0
    seed: int = 0
    rss_period_s: float = RSS_PERIOD_S
    rss_slope_limit_mb_per_10_min: float = RSS_SLOPE_LIMIT_MB_PER_10_MIN
    handoffs_per_hour: float = HANDOFFS_PER_HOUR
    faults: FaultRates = field(default_factory=FaultRates)
    outages: OutageRates = field(default_factory=OutageRates)
    dropouts: DropoutRates = field(default_factory=DropoutRates)


def run_soak(config: SoakConfig = SoakConfig(), record_path: str | None = None, progress: bool = False) -> SoakReport:
    """Fly the soak of ``config`` and check it (see the module docstring). ``record_path``:
    where the MCAP record goes (kept); None: a temporary file, removed afterwards.
    ``progress``: a line on stderr every 10 simulated minutes."""
    temporary = None
    if record_path is None:
        temporary = tempfile.TemporaryDirectory(prefix="diffwam-soak-")
        record_path = os.path.join(temporary.name, "soak.mcap")
    try:
        return _soak(config, record_path, progress)
    finally:
        if temporary is not None:
            temporary.cleanup()


def _soak(config: SoakConfig, record_path: str, progress: bool) -> SoakReport:
    wall0 = time.perf_counter()
    duration_s, seed = config.duration_s, config.seed
    mcap = McapRecorder(record_path, metadata={"soak_seed": str(seed), "soak_duration_s": str(duration_s)})
    recorder = CountingRecorder(mcap)
    source = FaultInjectingSource(seed, config.faults, config.outages)
    flight = SoakFlight(endless_mission(duration_s), source, seed, config.dropouts, config.rss_period_s,
                        start_ned=HOME_NED, tick_s=TICK_S, config=SchedulerConfig(tick_period_s=TICK_S),
                        recorder=recorder, mission_id=f"soak-{seed}")
    checks: list[Check] = []
    crash = None
    summary: dict = {}
    next_progress_s = 600.0
    try:
        while flight.now_s < duration_s - 1e-9:
            flight.step()
            if progress and flight.now_s >= next_progress_s:
                print(f"  {flight.now_s:6.0f} s simulated, {time.perf_counter() - wall0:6.1f} s wall, "
                      f"{flight.rss[-1].rss_mb:.1f} MB RSS, {len(flight.executor.scheduler.records)} requests",
                      file=sys.stderr, flush=True)
                next_progress_s += 600.0
    except Exception as error:  # noqa: BLE001 - a crash is a finding, reported with the rest
        crash = f"{type(error).__name__} at t={flight.now_s:.2f} s: {error}"
        if INJECTED_MESSAGE in str(error):
            crash += " (an exception of the source escaped MissionFlight: it must become a failed result)"
        if isinstance(error, OutOfRangeError):
            flight.coverage_violations.append(Violation(flight.now_s, str(error)))
    t_end_s = flight.now_s
    if flight.rss[-1].t_s < t_end_s:
        flight._sample_rss()
    try:
        summary = flight.executor.finish(t_end_s)
    except Exception as error:  # noqa: BLE001
        crash = crash or f"finish raised {type(error).__name__}: {error}"
    wall_flight_s = time.perf_counter() - wall0
    mcap.close()
    wall_record_s = time.perf_counter() - wall0

    checks.append(Check("flight ran to the end", crash is None, crash or f"{t_end_s:.1f} s simulated"))
    checks.append(Check("mission endless", not flight.mission.completed,
                        f"stage {flight.mission.active_index} of {len(flight.mission.stages)} active at the end"))
    checks.append(Check("committed plan covers the present", not flight.coverage_violations,
                        f"{len(flight.coverage_violations)} ticks uncovered" +
                        (f": {first_violations(flight.coverage_violations)}" if flight.coverage_violations else "")))
    monitor = flight.monitor
    checks.append(Check("setpoint continuity and limits", monitor.violation_count == 0,
                        f"{monitor.count} setpoints, {monitor.violation_count} violations; worst ratio to the limit "
                        + ", ".join(f"{k} {v:.3f}" for k, v in monitor.worst.items())
                        + (f": {first_violations(monitor.violations)}" if monitor.violations else "")))

    # The record read back, against what was written.
    record = read_record(record_path)
    wall_read_s = time.perf_counter() - wall0
    record_checks, read_counts = compare_record(recorder, record)
    checks += record_checks

    requests = [m for _, m in record.on(REQUEST)]
    launches = [m for _, m in record.on(LAUNCH)]
    n_requests = summary.get("requests", len(flight.executor.scheduler.records))
    checks += check_requests(requests, launches, bytes(flight.fault_codes), n_requests, TICK_S)
    checks += check_plans(record.on(PLAN), requests, record.on(STAGE))

    outcomes = Counter(r["outcome"] for r in requests)
    handoffs = outcomes[ACCEPTED]
    required = int(math.ceil(config.handoffs_per_hour * t_end_s / 3600.0))
    checks.append(Check(f"handoffs >= {required}", handoffs >= required, f"{handoffs} accepted"))
    slope = rss_slope_mb_per_10_min(flight.rss)
    limit = config.rss_slope_limit_mb_per_10_min
    checks.append(Check("memory flat", slope < limit,
                        f"RSS {flight.rss[0].rss_mb:.1f} -> {flight.rss[-1].rss_mb:.1f} MB; second-half slope "
                        f"{slope:+.3f} MB / 10 min (limit {limit})"))

    stage_times = [t for t, m in record.on(STAGE) if m["event"] == "completed"]
    stage_gaps = np.diff([0.0, *stage_times, t_end_s])
    longest = int(np.argmax(stage_gaps))
    checks.append(Check("mission keeps progressing", stage_gaps[longest] <= MAX_STAGE_S,
                        f"{len(stage_times)} stages completed; longest stage {longest} "
                        f"({flight.mission.stages[longest].maneuver}) {stage_gaps[longest]:.0f} s "
                        f"(limit {MAX_STAGE_S:.0f} s)"))
    reasons = Counter(_reason_class(r) for r in requests if r["outcome"] != ACCEPTED)
    latencies = np.array(source.latencies_s) if source.latencies_s else np.zeros(1)
    metrics = {
        "seed": seed, "simulated_s": t_end_s, "tick_s": TICK_S,
        "wall_flight_s": round(wall_flight_s, 1), "wall_record_close_s": round(wall_record_s - wall_flight_s, 1),
        "wall_read_s": round(wall_read_s - wall_record_s, 1), "wall_total_s": round(time.perf_counter() - wall0, 1),
        "requests": n_requests, "handoffs": handoffs, "handoffs_required": required,
        "outcomes": {name: outcomes[name] for name in OUTCOMES},
        "accepted_rescheduled": sum(1 for r in requests if r["outcome"] == ACCEPTED and r["rescheduled"]),
        "non_accepted_reasons": dict(reasons.most_common()),
        "faults_injected": {kind: source.counts[kind] for kind in FAULT_KINDS},
        "latency_draws": dict(source.trace.draws),
        "latency_ok_answers_s": {"p50": float(np.percentile(latencies, 50)), "p95": float(np.percentile(latencies, 95)),
                                 "p99": float(np.percentile(latencies, 99)), "max": float(latencies.max())},
        "latency_regime_time_s": {k: round(v, 1) for k, v in source.trace.finish(t_end_s).items()},
        "telemetry_dropouts": flight.dropouts_injected,
        "levelled_landings": source.levelled_landings,
        "source_outages": [(round(a, 1), round(b, 1)) for a, b in source.outage_spans_s if a < t_end_s],
        "fallbacks_entered": sum(1 for _, m in record.on("fallback") if m["event"] == "entered"),
        "waiting_fraction": summary.get("waiting_fraction"),
        "preparation_p50_s": summary.get("preparation_p50_s"), "preparation_p95_s": summary.get("preparation_p95_s"),
        "stages_completed": len(stage_times), "longest_stage_s": float(stage_gaps.max()),
        "setpoints": monitor.count, "setpoint_worst_ratio": monitor.worst,
        "records_written": dict(recorder.counts), "records_read": dict(read_counts),
        "record_bytes": os.path.getsize(record_path), "record_complete": record.complete,
        "rss_start_mb": flight.rss[0].rss_mb, "rss_end_mb": flight.rss[-1].rss_mb,
        "rss_max_mb": max(s.rss_mb for s in flight.rss), "rss_slope_second_half_mb_per_10_min": slope,
        "rss_peak_after_read_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6,
    }
    return SoakReport(checks, metrics, flight.rss)


def _reason_class(request: dict) -> str:
    """A request's outcome with the first words of its reason (for the summary)."""
    reason = request["reason"] or ""
    if reason.startswith(f"{STATUS_FAILED}: source raised"):
        reason = "failed: source raised"
    elif reason.startswith((f"{STATUS_FAILED}: ", f"{STATUS_TIMEOUT}: ")):
        reason = reason.split(":")[0] + " (source)"
    else:
        reason = re.sub(r"-?\d+(\.\d+)?", "N", reason.split(":")[0])
    return f"{request['outcome']}: {reason}"


# --------------------------------------------------------------------------------------------
# Output


def write_outputs(report: SoakReport, out_dir: str) -> list[str]:
    """``rss.csv``, ``rss.png`` (if matplotlib is there) and ``summary.json`` into ``out_dir``;
    returns the paths written."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    csv_path = os.path.join(out_dir, "rss.csv")
    with open(csv_path, "w") as csv:
        csv.write("simulated_s,wall_s,rss_mb,requests,conditions\n")
        for s in report.rss:
            csv.write(f"{s.t_s:.2f},{s.wall_s:.2f},{s.rss_mb:.3f},{s.requests},{s.conditions}\n")
    paths.append(csv_path)
    summary_path = os.path.join(out_dir, "summary.json")
    with open(summary_path, "w") as handle:
        json.dump({"passed": report.passed, "checks": [vars(c) for c in report.checks], "metrics": report.metrics},
                  handle, indent=2, default=float)
    paths.append(summary_path)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return paths
    t_min = np.array([s.t_s for s in report.rss]) / 60.0
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t_min, [s.rss_mb for s in report.rss], marker=".", label="RSS")
    ax.set_xlabel("simulated time (min)")
    ax.set_ylabel("RSS (MB)")
    ax2 = ax.twinx()
    ax2.plot(t_min, [s.requests for s in report.rss], color="tab:gray", linestyle="--", label="requests")
    ax2.set_ylabel("requests so far")
    m = report.metrics
    ax.set_title(f"soak seed {m['seed']}: {m['handoffs']} handoffs, second-half slope "
                 f"{m['rss_slope_second_half_mb_per_10_min']:+.2f} MB / 10 min")
    ax.grid(True, alpha=0.3)
    lines = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    ax.legend(lines, [line.get_label() for line in lines], loc="lower right")
    fig.tight_layout()
    png_path = os.path.join(out_dir, "rss.png")
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    paths.append(png_path)
    return paths


def print_summary(report: SoakReport, out=sys.stdout) -> None:
    m = report.metrics
    width = max(len(c.name) for c in report.checks)
    print(f"soak: {m['simulated_s']:.0f} s simulated (seed {m['seed']}) in {m['wall_total_s']:.0f} s wall "
          f"(flight {m['wall_flight_s']:.0f} s, record read-back {m['wall_read_s']:.0f} s)", file=out)
    for check in report.checks:
        print(f"  {'PASS' if check.passed else 'FAIL'}  {check.name:<{width}}  {check.detail}", file=out)
    print(f"  requests {m['requests']}: " + ", ".join(f"{k} {v}" for k, v in m["outcomes"].items()), file=out)
    print("  faults injected: " + ", ".join(f"{k} {v}" for k, v in m["faults_injected"].items())
          + f"; telemetry dropouts {m['telemetry_dropouts']}; fallbacks {m['fallbacks_entered']}", file=out)
    lat = m["latency_ok_answers_s"]
    print(f"  ok-answer latency P50 {lat['p50']:.2f} s, P95 {lat['p95']:.2f} s, P99 {lat['p99']:.2f} s, "
          f"max {lat['max']:.2f} s; waiting fraction {m['waiting_fraction']:.3f}", file=out)
    print(f"  stages completed {m['stages_completed']} (longest {m['longest_stage_s']:.0f} s); "
          f"records {sum(m['records_written'].values())} written / {sum(m['records_read'].values())} read, "
          f"{m['record_bytes'] / 1e6:.0f} MB", file=out)
    print(f"  RSS {m['rss_start_mb']:.1f} -> {m['rss_end_mb']:.1f} MB (max {m['rss_max_mb']:.1f}), "
          f"slope {m['rss_slope_second_half_mb_per_10_min']:+.3f} MB / 10 min; "
          f"{'PASSED' if report.passed else 'FAILED'}", file=out)
