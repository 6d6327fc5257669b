"""generate -> train -> evaluate through ``posehead.cli.main``, tables checked against numpy."""

import json

import numpy as np

from diffwam_exec.posehead.cli import main
from diffwam_exec.posehead.records import RecordStore, make_split

PNG = b"\x89PNG\r\n\x1a\n"


def test_generate_train_evaluate_end_to_end(tmp_path, capsys) -> None:
    records, head, mean, figures = tmp_path / "records", tmp_path / "head", tmp_path / "mean", tmp_path / "figures"
    assert main(["generate", "--out", str(records), "--scenes", "8", "--records-per-scene", "3",
                 "--records-per-shard", "10"]) == 0
    assert main(["train", "--records", str(records), "--out", str(head), "--steps", "4", "--batch-size", "4",
                 "--lr", "1e-3", "--warmup", "1", "--eval-every", "2", "--checkpoint-every", "2",
                 "--held-out-fraction", "0.3", "--no-progress", "--threads", "1"]) == 0
    assert main(["train", "--records", str(records), "--out", str(mean), "--model", "mean",
                 "--held-out-fraction", "0.3"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--records", str(records), "--checkpoint", f"head={head / 'final.pt'}",
                 "--checkpoint", f"mean={mean / 'final.pt'}", "--held-out-fraction", "0.3", "--markdown",
                 "--by-family", "--figures", str(figures), "--curves", f"head={head / 'metrics.jsonl'}",
                 "--samples", "2", "--json", str(tmp_path / "metrics.json")]) == 0
    out = capsys.readouterr().out
    assert "| Method | RMSE (m) | ADE (m) | FDE (m) | RoE (deg) | SR (%) |" in out
    for name in ("trajectories.png", "curves.png"):
        data = (figures / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000
    metrics = json.loads((tmp_path / "metrics.json").read_text())

    # The mean baseline's held-out RMSE and FDE, recomputed here from the records with numpy.
    store = RecordStore(records)
    split = make_split(store, 0.3)
    train = [store.record(i) for i in split.train]
    scale = lambda r: float(np.clip(np.median(np.exp(r.geometry[..., 6][r.geometry[..., 7] > 0.5])), 0.1, 100.0))  # noqa: E731
    mean_path = np.mean([r.teacher_positions_m / scale(r) for r in train], axis=0)
    rmse, fde = [], []
    for i in split.held_out:
        r = store.record(i)
        error = np.linalg.norm(scale(r) * mean_path[1:] - r.teacher_positions_m[1:], axis=-1)
        rmse.append(np.sqrt(np.mean(error**2)))
        fde.append(error[-1])
    np.testing.assert_allclose(metrics["mean"]["rmse_m"], np.mean(rmse), rtol=1e-5)
    np.testing.assert_allclose(metrics["mean"]["fde_m"], np.mean(fde), rtol=1e-5)
    assert f"| mean | {np.mean(rmse):.4f} |" in out
    assert metrics["head"]["episodes"] == len(split.held_out)
    log = [json.loads(line) for line in (head / "metrics.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log if e["split"] == "held_out"] == [2, 4]


def test_bad_arguments_give_status_2(tmp_path, capsys) -> None:
    assert main(["train", "--records", str(tmp_path / "none"), "--out", str(tmp_path / "o"), "--steps", "1"]) == 2
    assert "error:" in capsys.readouterr().err
    assert main(["evaluate", "--records", str(tmp_path)]) == 2
