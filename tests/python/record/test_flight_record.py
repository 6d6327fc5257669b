"""The flight record (MCAP): a real --sim flight reads back completely and the report
reproduces its summary; a record cut off by SIGKILL reads up to its last complete event;
figures are made without a display."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.record.flight_record import McapRecorder, read_record
from diffwam_exec.record.recorder import (
    CHANNELS,
    CONFIG,
    ESTIMATE,
    PLAN,
    PROPOSAL,
    REQUEST,
    SETPOINT,
    STAGE,
    SUMMARY,
    to_json_compatible,
)
from diffwam_exec.record.report import FIGURES, make_figures, summarize

SPEEDUP = "4"


def png_size(path) -> tuple[int, int]:
    with open(path, "rb") as handle:
        header = handle.read(24)
    assert header[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", header[16:24])


@pytest.fixture(scope="module")
def sim_record(tmp_path_factory):
    directory = tmp_path_factory.mktemp("flight")
    path = directory / "demo.mcap"
    result = subprocess.run([sys.executable, "-m", "diffwam_exec.cli", "--sim", "--speedup", SPEEDUP, "--quiet",
                             "--mission", "pass-and-land", "--record", str(path)],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout + result.stderr
    return path, result.stdout


@pytest.mark.e2e
def test_a_sim_flight_record_reads_back_completely(sim_record):
    path, stdout = sim_record
    record = read_record(path)
    assert record.complete and record.metadata["diffwam_exec"]
    written = int(stdout.split("flight record: ")[1].split("(")[1].split(" events")[0])
    assert len(record.events) == written  # nothing lost
    names = {name for name, _, _ in record.events}
    assert {CONFIG, REQUEST, PROPOSAL, PLAN, SETPOINT, ESTIMATE, STAGE, SUMMARY} <= names
    config = record.first(CONFIG)
    assert [s["maneuver"] for s in config["stages"]] == ["pass_object", "land"]
    proposal = next(m for _, m in record.on(PROPOSAL) if m["status"] == "ok")
    assert np.array(proposal["poses_cn_ck"]).shape == (39, 4, 4) and np.array(proposal["p_w_bk"]).shape == (39, 3)


@pytest.mark.e2e
def test_the_report_reproduces_the_flight_summary_from_the_raw_events(sim_record):
    path, _ = sim_record
    record = read_record(path)
    stored = record.first(SUMMARY)  # what the executor computed in flight
    recomputed = summarize(record)
    assert recomputed["outcomes"] == stored["outcomes"] and recomputed["requests"] == stored["requests"]
    assert recomputed["preparation_p50_s"] == pytest.approx(stored["preparation_p50_s"], abs=1e-12)
    assert recomputed["preparation_p95_s"] == pytest.approx(stored["preparation_p95_s"], abs=1e-12)
    assert recomputed["waiting_fraction"] == pytest.approx(stored["waiting_fraction"], abs=1e-9)
    assert recomputed["stages_completed"] == stored["stages_completed"] == [0, 1]
    assert recomputed["mission_completed"] and stored["mission_completed"]
    # Flight quality from the setpoints: the simulated pass-and-land with mild proposals, in real
    # time (it varies from run to run: 0-1 near-stops in the pass, 0-1 reversals in the landing's
    # last metre over the pad were seen; the targets are the benchmark's, see issue 15). A sanity
    # bound here (MissionFlight's pass-and-land with mild proposals had 2-4 near-stops and 3-5
    # reversals before the progress projection).
    assert recomputed["near_stops"] <= 3 and recomputed["reversals"] <= 3
    assert 0.0 < recomputed["jerk_energy"] < 200.0
    assert recomputed["pv_only_joins"] <= recomputed["handoffs"] and recomputed["handoffs"] >= 5
    # ... and the same figures printed at the flight's end.
    _, stdout = sim_record
    assert (f"flight quality (setpoints): {recomputed['near_stops']} near-stops in cruise stages, "
            f"{recomputed['reversals']} reversals, integral of |jerk|^2 {recomputed['jerk_energy']:.1f}") in stdout


@pytest.mark.e2e
def test_the_demo_made_its_figures_and_the_report_remakes_them(sim_record, tmp_path):
    path, stdout = sim_record
    beside = path.with_suffix("")
    for name in FIGURES:
        assert (beside / name).is_file() and str(beside / name) in stdout
    result = subprocess.run([sys.executable, "-m", "diffwam_exec.cli", "report", str(path), "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=120, env={**os.environ, "DISPLAY": ""})
    assert result.returncode == 0, result.stderr
    assert any(line.split() == ["mission", "completed", "yes"] for line in result.stdout.splitlines())
    assert any(line.split()[:1] == ["reversals"] and line.split()[1].isdigit() for line in result.stdout.splitlines())
    assert any(line.split()[:3] == ["near-stops", "(cruise", "stages)"] for line in result.stdout.splitlines())
    for name in FIGURES:
        figure = tmp_path / name
        assert figure.stat().st_size > 20_000
        width, height = png_size(figure)
        assert width >= 800 and height >= 500


WRITER = textwrap.dedent("""
    import sys, time
    from diffwam_exec.record.flight_record import McapRecorder
    recorder = McapRecorder(sys.argv[1])
    i = 0
    while True:
        recorder.write("setpoint", i * 0.02, {"i": i, "p_ned": [i, 0.5 * i, -2.0]})
        i += 1
        if i % 200 == 0:
            print(i, flush=True)
        time.sleep(0.0002)
""")


def test_a_record_cut_off_by_sigkill_reads_up_to_its_last_complete_event(tmp_path):
    path = tmp_path / "killed.mcap"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        for _ in range(5):  # at least 1000 events written
            writer.stdout.readline()
        time.sleep(0.13)
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait()
    record = read_record(path)
    assert not record.complete
    indices = [m["i"] for _, m in record.on(SETPOINT)]
    assert len(indices) >= 900
    assert indices == list(range(len(indices)))  # in order, none missing before the cut
    assert record.on(SETPOINT)[-1][1]["p_ned"] == [indices[-1], 0.5 * indices[-1], -2.0]


@pytest.mark.e2e
def test_the_executor_killed_mid_flight_leaves_a_readable_record(tmp_path):
    path = tmp_path / "mid-flight.mcap"
    process = subprocess.Popen([sys.executable, "-m", "diffwam_exec.cli", "--sim", "--speedup", SPEEDUP, "--quiet",
                                "--record", str(path)], stdout=subprocess.PIPE, text=True)
    try:
        for line in process.stdout:
            if "follows the executor" in line:
                break
        time.sleep(3.0)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    record = read_record(path)
    assert not record.complete and record.first(CONFIG) is not None
    assert len(record.on(SETPOINT)) > 100 and len(record.on(REQUEST)) >= 2
    summary = summarize(record)  # a cut-off record still gives its summary
    assert summary["requests"] == len(record.on(REQUEST))
    figures = make_figures(record, str(tmp_path / "figures"))
    assert all(os.path.getsize(f) > 10_000 for f in figures)
    for figure in figures:  # a flight of a few requests still gets figures of a readable size
        width, height = png_size(figure)
        assert width >= 800 and height >= 500, (figure, width, height)


def test_recorder_checks_channels_and_converts_numpy(tmp_path):
    with McapRecorder(tmp_path / "r.mcap") as recorder:
        with pytest.raises(InvalidArgumentError, match="unknown record channel"):
            recorder.write("weather", 0.0, {})
        recorder.write(ESTIMATE, 1.5, {"s": np.arange(9.0), "n": np.int64(3), "bad": float("nan")})
    with pytest.raises(InvalidArgumentError, match="closed"):
        recorder.write(ESTIMATE, 2.0, {})
    record = read_record(tmp_path / "r.mcap")
    assert record.on(ESTIMATE) == [(1.5, {"s": list(range(9)), "n": 3, "bad": "nan"})]
    assert set(CHANNELS) >= {name for name, _, _ in record.events}
    assert to_json_compatible((1, np.float32(2.5), {"a": [np.bool_(True)]})) == [1, 2.5, {"a": [True]}]
    with pytest.raises(InvalidArgumentError, match="cannot record"):
        to_json_compatible({"x": object()})


def test_report_of_a_missing_record_is_an_error(tmp_path):
    result = subprocess.run([sys.executable, "-m", "diffwam_exec.cli", "report", str(tmp_path / "none.mcap")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "no such record" in result.stdout
