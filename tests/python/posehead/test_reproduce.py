"""posehead reproduce: every planned run trained and scored on its test scenes, intervals that
match a hand computation, the table and the docs section written from results.json."""

import json
import math

import numpy as np
import pytest

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.cli import main
from diffwam_exec.posehead.reproduce import ReproduceConfig, Run, interval, planned_runs, table


def test_the_interval_is_the_student_t_one() -> None:
    mean, half = interval([1.0, 2.0, 3.0, 4.0, 5.0])
    # t(0.975, 4) = 2.776445; s = sqrt(2.5)
    assert mean == 3.0 and half == pytest.approx(2.776445 * math.sqrt(2.5) / math.sqrt(5.0), rel=1e-6)
    assert math.isnan(interval([2.0])[1])
    with pytest.raises(InvalidArgumentError):
        interval([])


def test_the_plan_is_both_tasks_both_methods_every_seed_and_the_lr_ablation() -> None:
    runs = planned_runs(ReproduceConfig(seeds=(0, 1)))
    assert len(runs) == 2 * 2 * 2 + 2 * 2 and len({run.name for run in runs}) == len(runs)
    assert Run("distractors", "head", 1e-3, 1) in runs and Run("control", "head", 1e-3, 1) not in runs
    assert Run("distractors", "mlp", 1e-3, 0) in runs and Run("control", "mlp", 1e-3, 0) not in runs
    assert len(planned_runs(ReproduceConfig(seeds=(0, 1), ablation_lr=None))) == 8
    with pytest.raises(InvalidArgumentError):
        ReproduceConfig(seeds=(1, 1))


@pytest.mark.e2e
def test_a_small_reproduce_trains_scores_and_tabulates_every_run(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    assert main(["reproduce", "--out", str(out), "--seeds", "0,1", "--scenes", "12", "--records-per-scene", "2",
                 "--steps", "2", "--batch-size", "4", "--workers", "2"]) == 0
    printed = capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    rows = results["runs"]
    assert len(rows) == 2 + 12 and all(r["episodes"] > 0 for r in rows)
    for task in ("distractors", "control"):
        manifest = json.loads((out / f"records-{task}" / "split.json").read_text())
        tested = [r for r in rows if r["task"] == task]
        assert {r["test_scenes"] for r in tested} == {len(manifest["scenes"]["test"])}
        assert {r["episodes"] for r in tested} == {2 * len(manifest["scenes"]["test"])}  # 2 records per scene
    # The table's cell is the mean and interval of the seeds' scores in results.json.
    heads = [r["rmse_m"] for r in rows if (r["task"], r["method"], r["lr"]) == ("control", "head", 1e-4)]
    mean, half = interval(heads)
    line = next(l for l in table(rows).splitlines() if l.startswith("| control | DiffWAM-Flash head (reduced) | 0.0001 | 2 |"))
    assert f"{mean:.3f} ± {half:.3f}" in line and line in printed
    # A rerun continues: finished runs are kept, not trained again.
    checkpoint = out / "runs" / "control-head-lr0.0001-seed0" / "final.pt"
    stamp = checkpoint.stat().st_mtime_ns
    assert main(["reproduce", "--out", str(out), "--seeds", "0", "--scenes", "12", "--records-per-scene", "2",
                 "--steps", "2", "--batch-size", "4", "--workers", "1", "--ablation-lr", "none"]) == 0
    assert checkpoint.stat().st_mtime_ns == stamp
    assert np.isfinite([r["rmse_m"] for r in rows]).all()
