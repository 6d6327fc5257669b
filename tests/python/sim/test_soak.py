"""The soak (``diffwam_exec.sim.soak``) in CI: ten simulated minutes through the same code as the one-hour run
(every check must pass), the command line, and the checkers themselves catching what they are
there to catch. The hour is run by hand; its figures are in docs/RELIABILITY.md."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import diffwam_exec
import diffwam_exec.sim.soak as soak
from diffwam_exec.record.flight_record import McapRecorder, read_record
from diffwam_exec.planning.limits import MotionLimits
from diffwam_exec.record.recorder import PLAN, REQUEST, NullRecorder
from diffwam_exec.planning.trajectory import ReferenceSample

pytestmark = [pytest.mark.e2e, pytest.mark.soak]


SHORT_S = 600.0
# A short run's second half still carries the warm-up's tail (allocator arenas, caches): it
# cannot resolve the hour's sub-MB slope, only a gross leak. The hour is judged at 1 MB / 10 min.
SHORT_RSS_SLOPE_LIMIT = 3.0


@pytest.fixture(scope="module")
def short_soak(tmp_path_factory):
    record = tmp_path_factory.mktemp("soak") / "soak.mcap"
    config = soak.SoakConfig(duration_s=SHORT_S, seed=1, rss_period_s=10.0,
                             rss_slope_limit_mb_per_10_min=SHORT_RSS_SLOPE_LIMIT,
                             outages=soak.OutageRates(mean_interval_s=200.0))  # at least one outage in 10 min
    return soak.run_soak(config, str(record)), record


def test_a_short_soak_passes_every_check(short_soak):
    report, _ = short_soak
    failed = [f"{c.name}: {c.detail}" for c in report.checks if not c.passed]
    assert not failed, "\n".join(failed)
    names = {c.name for c in report.checks}
    for expected in ("flight ran to the end", "committed plan covers the present", "setpoint continuity and limits",
                     "no lost records", "one outcome per request", "timestamp order", "faults end as failures",
                     "no superseded activation", "memory flat", "mission endless"):
        assert expected in names


def test_the_short_soak_injected_every_fault_and_flew_the_mission(short_soak):
    report, _ = short_soak
    m = report.metrics
    injected = m["faults_injected"]
    for kind in (soak.RAISE, soak.FAILED, soak.TIMEOUT, soak.HANG, soak.OUTAGE):
        assert injected[kind] >= 1, f"no {kind} injected in {SHORT_S} s: {injected}"
    assert injected[soak.SCRIPT_ERROR] == 0
    assert m["telemetry_dropouts"] >= 1 and m["fallbacks_entered"] >= 1
    assert m["handoffs"] >= 700 * SHORT_S / 3600.0
    assert m["outcomes"]["superseded"] >= 1  # stage changes happened under requests in flight
    assert m["stages_completed"] >= 20
    assert m["latency_draws"].get("slow", 0) >= 1 and m["latency_draws"].get("tail", 0) >= 1
    assert m["records_written"] == m["records_read"]
    assert len(report.rss) == int(SHORT_S / 10.0) + 1


def test_the_record_is_kept_where_asked_and_holds_every_request(short_soak):
    report, record_path = short_soak
    record = read_record(record_path)
    assert record.complete
    assert len(record.on(REQUEST)) == report.metrics["requests"]


def test_the_outputs_are_written(short_soak, tmp_path):
    report, _ = short_soak
    paths = soak.write_outputs(report, str(tmp_path))
    assert {os.path.basename(p) for p in paths} == {"rss.csv", "summary.json", "rss.png"}
    rows = (tmp_path / "rss.csv").read_text().splitlines()
    assert rows[0] == "simulated_s,wall_s,rss_mb,requests,conditions" and len(rows) == len(report.rss) + 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["passed"] is True and summary["metrics"]["handoffs"] == report.metrics["handoffs"]


def test_the_command_line_runs_and_exits_zero(tmp_path):
    # The same diffwam_exec this process imported (the source tree or the installed package).
    package_parent = str(Path(diffwam_exec.__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [package_parent, os.environ.get("PYTHONPATH")])))
    done = subprocess.run([sys.executable, "-m", "diffwam_exec.sim.soak", "--duration", "60", "--seed", "3", "--quiet",
                           "--rss-slope-limit", "1000", "--out", str(tmp_path / "out"),
                           "--record", str(tmp_path / "soak.mcap")],
                          capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "PASSED" in done.stdout and (tmp_path / "soak.mcap").exists() and (tmp_path / "out" / "rss.png").exists()


def test_a_source_outage_longer_than_the_hold_is_survived():
    config = soak.SoakConfig(duration_s=150.0, seed=0, rss_period_s=10.0, rss_slope_limit_mb_per_10_min=1000.0,
                             outages=soak.OutageRates(mean_interval_s=20.0, duration_s=(50.0, 55.0)))
    report = soak.run_soak(config)
    checks = {c.name: c for c in report.checks}
    assert checks["flight ran to the end"].passed, checks["flight ran to the end"].detail
    assert checks["committed plan covers the present"].passed


# -- the checkers catch what they are for -------------------------------------------------------


def _sample(t_s: float, p=(0.0, 0.0, -2.0), v=(0.0, 0.0, 0.0), yaw=0.0) -> ReferenceSample:
    zero = np.zeros(3)
    return ReferenceSample(t_s, np.array(p, dtype=float), np.array(v, dtype=float), zero, zero, yaw, 0.0)


def test_the_setpoint_monitor_flags_jumps_and_passes_smooth_motion():
    limits = MotionLimits()
    smooth = soak.SetpointMonitor(limits, _sample(0.0))
    for k in range(1, 100):  # 1 m/s north, accelerating at 1 m/s^2 from rest, within the limits
        t = k * soak.TICK_S
        smooth.append(_sample(t, p=(0.5 * t * t, 0.0, -2.0), v=(t, 0.0, 0.0)))
    assert smooth.violation_count == 0 and len(smooth) == 100
    jumpy = soak.SetpointMonitor(limits, _sample(0.0))
    jumpy.append(_sample(soak.TICK_S, p=(0.5, 0.0, -2.0)))           # 0.5 m in a tick: 25 m/s
    jumpy.append(_sample(2 * soak.TICK_S, p=(0.5, 0.0, -2.0), v=(1.0, 0.0, 0.0)))  # 1 m/s in a tick: 50 m/s^2
    jumpy.append(_sample(3 * soak.TICK_S, p=(0.52, 0.0, -2.0), v=(1.0, 0.0, 0.0), yaw=0.5))  # 0.5 rad yaw jump
    assert jumpy.violation_count == 3
    assert {v.what.split()[1] for v in jumpy.violations} == {"dp", "dv", "dyaw"}


def _accepted(request_id=0, **changes) -> dict:
    record = {"request_id": request_id, "outcome": "accepted", "reason": None, "stage_index": 0,
              "planned_against_plan_id": 0, "t_capture_s": 1.0, "t_launch_s": 1.01, "t_ready_s": 2.1,
              "t_handoff_s": 2.6, "t_activated_s": 2.6, "t_expiry_s": 6.0, "reserve_s": 0.8}
    record.update(changes)
    return record


def _checks(checks) -> dict:
    return {c.name: c.passed for c in checks}


def test_the_request_checks_flag_order_outcome_and_fault_violations():
    ok = [soak.FAULT_KINDS.index(soak.OK_ANSWER)]
    launches = [{"request_id": 0}]
    assert all(_checks(soak.check_requests([_accepted()], launches, bytes(ok), 1, soak.TICK_S)).values())
    late = _accepted(t_handoff_s=5.5, t_activated_s=5.5)  # after e - R = 5.2 s
    assert not _checks(soak.check_requests([late], launches, bytes(ok), 1, soak.TICK_S))["timestamp order"]
    early = _accepted(t_ready_s=2.7)  # ready after its handoff time, yet activated then
    assert not _checks(soak.check_requests([early], launches, bytes(ok), 1, soak.TICK_S))["timestamp order"]
    twice = soak.check_requests([_accepted(), _accepted()], launches, bytes(ok), 1, soak.TICK_S)
    assert not _checks(twice)["one outcome per request"]
    missing = soak.check_requests([], launches, bytes(ok), 1, soak.TICK_S)
    assert not _checks(missing)["one outcome per request"]
    raised = bytes([soak.FAULT_KINDS.index(soak.RAISE)])  # a source that raised cannot have been accepted
    assert not _checks(soak.check_requests([_accepted()], launches, raised, 1, soak.TICK_S))["faults end as failures"]


def test_the_plan_check_flags_an_activation_on_another_plan():
    plans = [(0.0, {"plan_id": 0, "why": "initial", "request_id": None}),
             (1.0, {"plan_id": 1, "why": "fallback", "request_id": None}),
             (2.6, {"plan_id": 2, "why": "handoff", "request_id": 0})]
    planned_on_1 = _accepted(planned_against_plan_id=1)
    assert _checks(soak.check_plans(plans, [planned_on_1], []))["no superseded activation"]
    planned_on_0 = _accepted(planned_against_plan_id=0)  # the fallback was committed since: superseded
    assert not _checks(soak.check_plans(plans, [planned_on_0], []))["no superseded activation"]
    stage_changed = [(2.0, {"event": "completed", "stage_index": 0})]  # stage 1 active at activation
    assert not _checks(soak.check_plans(plans, [planned_on_1], stage_changed))["no superseded activation"]


def test_the_record_comparison_flags_a_lost_event(tmp_path):
    path = tmp_path / "r.mcap"
    mcap = McapRecorder(path)
    recorder = soak.CountingRecorder(mcap)
    for k in range(3):
        recorder.write(PLAN, 0.1 * k, {"plan_id": k, "values": np.arange(3.0) * k})
    mcap.close()
    checks, counts = soak.compare_record(recorder, read_record(path))
    assert all(_checks(checks).values()) and counts[PLAN] == 3
    recorder.inner = NullRecorder()
    recorder.write(PLAN, 0.4, {"plan_id": 3})  # counted as written, never reaches the file
    checks, _ = soak.compare_record(recorder, read_record(path))
    assert not _checks(checks)["no lost records"]


def test_the_rss_slope_is_taken_over_the_second_half():
    samples = [soak.RssSample(60.0 * k, 0.0, 100.0 + (5.0 if k < 5 else 0.0) + 0.01 * k, k, k) for k in range(11)]
    # A warm-up step in the first half does not count; 0.01 MB per minute is 0.1 MB / 10 min.
    assert soak.rss_slope_mb_per_10_min(samples) == pytest.approx(0.1)
