"""generate -> train -> evaluate through ``posehead.cli.main``, tables checked against numpy."""

import json

import numpy as np
import pytest

from diffwam_exec.posehead.cli import main
from diffwam_exec.posehead.records import RecordStore
from diffwam_exec.posehead.splits import SplitSpec, make_split

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.e2e
def test_generate_train_evaluate_end_to_end(tmp_path, capsys) -> None:
    records, head, mean, figures = tmp_path / "records", tmp_path / "head", tmp_path / "mean", tmp_path / "figures"
    assert main(["generate", "--out", str(records), "--scenes", "8", "--records-per-scene", "3",
                 "--records-per-shard", "10"]) == 0
    assert main(["train", "--records", str(records), "--out", str(head), "--steps", "4", "--batch-size", "4",
                 "--lr", "1e-3", "--warmup", "1", "--eval-every", "2", "--checkpoint-every", "2",
                 "--no-progress", "--threads", "1"]) == 0
    assert main(["train", "--records", str(records), "--out", str(mean), "--model", "mean"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--records", str(records), "--checkpoint", f"head={head / 'final.pt'}",
                 "--checkpoint", f"mean={mean / 'final.pt'}", "--markdown",
                 "--by-family", "--figures", str(figures), "--curves", f"head={head / 'metrics.jsonl'}",
                 "--samples", "2", "--json", str(tmp_path / "metrics.json")]) == 0
    out = capsys.readouterr().out
    assert "| Method | RMSE (m) | ADE (m) | FDE (m) | RoE (deg) | SR (%) |" in out
    for name in ("trajectories.png", "curves.png"):
        data = (figures / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000
    metrics = json.loads((tmp_path / "metrics.json").read_text())

    # The mean baseline's test RMSE and FDE, recomputed here from the records with numpy (the
    # split is generate's default, from the records' split.json).
    store = RecordStore(records)
    assert json.loads((records / "split.json").read_text())["test_fraction"] == 0.2
    split = make_split(store, SplitSpec())
    train = [store.record(i) for i in split.train]
    scale = lambda r: float(np.clip(np.median(np.exp(r.geometry[..., 6][r.geometry[..., 7] > 0.5])), 0.1, 100.0))  # noqa: E731
    mean_path = np.mean([r.teacher_positions_m / scale(r) for r in train], axis=0)
    rmse, fde = [], []
    for i in split.test:
        r = store.record(i)
        error = np.linalg.norm(scale(r) * mean_path[1:] - r.teacher_positions_m[1:], axis=-1)
        rmse.append(np.sqrt(np.mean(error**2)))
        fde.append(error[-1])
    np.testing.assert_allclose(metrics["mean"]["rmse_m"], np.mean(rmse), rtol=1e-5)
    np.testing.assert_allclose(metrics["mean"]["fde_m"], np.mean(fde), rtol=1e-5)
    assert f"| mean | {np.mean(rmse):.4f} |" in out
    assert metrics["head"]["episodes"] == len(split.test)
    log = [json.loads(line) for line in (head / "metrics.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log if e["split"] == "validation"] == [2, 4]


def test_bad_arguments_give_status_2(tmp_path, capsys) -> None:
    assert main(["train", "--records", str(tmp_path / "none"), "--out", str(tmp_path / "o"), "--steps", "1"]) == 2
    assert "error:" in capsys.readouterr().err
    assert main(["evaluate", "--records", str(tmp_path)]) == 2


def test_evaluate_tests_each_checkpoint_on_scenes_it_never_saw(tmp_path, capsys) -> None:
    """The 0.1 / 0.2 mix-up (a model trained with one held-out fraction and evaluated with
    another, so that test scenes were training scenes) cannot happen: evaluate takes the split
    from the checkpoint, and refuses one whose test scenes it trained on."""
    import torch

    from diffwam_exec.posehead.checkpoints import read_checkpoint

    records = tmp_path / "records"
    assert main(["generate", "--out", str(records), "--scenes", "12", "--records-per-scene", "2"]) == 0
    (records / "split.json").unlink()  # records without a manifest: the fractions come from the command line
    common = ["train", "--records", str(records), "--steps", "1", "--batch-size", "2", "--warmup", "1",
              "--checkpoint-every", "0", "--no-progress", "--threads", "1"]
    assert main([*common, "--out", str(tmp_path / "a"), "--validation-fraction", "0.2", "--test-fraction", "0.1"]) == 0
    assert main([*common, "--out", str(tmp_path / "b"), "--validation-fraction", "0.2", "--test-fraction", "0.2"]) == 0
    checkpoint = tmp_path / "a" / "final.pt"
    split = read_checkpoint(checkpoint)["split"]
    assert split["test_fraction"] == 0.1 and split["scenes"] == make_split(RecordStore(records), SplitSpec(0.2, 0.1)).scenes
    capsys.readouterr()
    assert main(["evaluate", "--records", str(records), "--checkpoint", str(checkpoint), "--json", str(tmp_path / "a.json")]) == 0
    tested = json.loads((tmp_path / "a.json").read_text())
    assert next(iter(tested.values()))["episodes"] == 2 * len(split["scenes"]["test"])
    # No option can make evaluate use other fractions than the checkpoint's.
    with pytest.raises(SystemExit) as usage:
        main(["evaluate", "--records", str(records), "--checkpoint", str(checkpoint), "--held-out-fraction", "0.2"])
    assert usage.value.code == 2
    # A checkpoint whose recorded split would put some of its training scenes under test is refused.
    payload = torch.load(checkpoint, weights_only=True)
    payload["split"] = {**payload["split"], "test_fraction": 0.4, "validation_fraction": 0.1}
    torch.save(payload, tmp_path / "tampered.pt")
    capsys.readouterr()
    assert main(["evaluate", "--records", str(records), "--checkpoint", str(tmp_path / "tampered.pt")]) == 2
    assert "of the test scenes here were among its training scenes" in capsys.readouterr().err
    # Two checkpoints trained with different splits do not share a test set: no comparison.
    assert main(["evaluate", "--records", str(records), "--checkpoint", f"a={checkpoint}",
                 "--checkpoint", f"b={tmp_path / 'b' / 'final.pt'}"]) == 2
    assert "their test sets differ" in capsys.readouterr().err
    # A checkpoint from before the split record cannot say what it never saw.
    del payload["split"]
    torch.save(payload, tmp_path / "old.pt")
    assert main(["evaluate", "--records", str(records), "--checkpoint", str(tmp_path / "old.pt")]) == 2
    assert "records no split" in capsys.readouterr().err
    assert main(["evaluate", "--records", str(records), "--checkpoint", str(tmp_path / "old.pt"), "--split", "all"]) == 0
    # Records with a manifest: training fractions that contradict it are refused.
    assert main(["generate", "--out", str(tmp_path / "split"), "--scenes", "12", "--records-per-scene", "1"]) == 0
    capsys.readouterr()
    assert main([*common[:2], str(tmp_path / "split"), *common[3:], "--out", str(tmp_path / "c"), "--test-fraction", "0.1"]) == 2
    assert "split has test_fraction 0.2, not 0.1" in capsys.readouterr().err
