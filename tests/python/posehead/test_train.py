"""The training loop: schedule, resume, checkpoints with their config, S1 -> S2, BF16 autocast."""

import json
import math
from dataclasses import replace

import pytest
import torch

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.checkpoints import CheckpointError, initialise_from, load_model, read_checkpoint
from diffwam_exec.posehead.config import LossConfig, PoseHeadConfig
from diffwam_exec.posehead.dataset import evaluation_batches
from diffwam_exec.posehead.records import RecordStore
from diffwam_exec.posehead.splits import SplitSpec, make_split
from diffwam_exec.posehead.precision import autocast_context
from diffwam_exec.posehead.train import TrainConfig, learning_rate_factor, train

FAST = TrainConfig(steps=6, batch_size=4, peak_lr=1e-3, warmup_steps=2, checkpoint_every=3, log_every=1,
                   validation_fraction=0.15, test_fraction=0.1, progress=False, device="cpu", precision="fp32")


def test_learning_rate_is_a_linear_warm_up_then_a_half_cosine() -> None:
    config = replace(FAST, steps=110, warmup_steps=10, min_lr_ratio=0.1)
    assert learning_rate_factor(0, config) == pytest.approx(0.1)
    assert learning_rate_factor(9, config) == pytest.approx(1.0)
    assert learning_rate_factor(10, config) == pytest.approx(1.0)
    assert learning_rate_factor(60, config) == pytest.approx(0.1 + 0.9 * 0.5)  # half-way down the cosine
    assert learning_rate_factor(110, config) == pytest.approx(0.1)
    values = [learning_rate_factor(s, config) for s in range(10, 111)]
    assert all(a >= b for a, b in zip(values, values[1:]))


def parameters(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def test_resume_reproduces_the_uninterrupted_run(flash_records, tmp_path) -> None:
    records, config = flash_records
    whole = train(records, tmp_path / "whole", config, FAST)
    assert sorted(p.name for p in (tmp_path / "whole").glob("checkpoint-*.pt")) == ["checkpoint-0000003.pt", "checkpoint-0000006.pt"]
    halfway = tmp_path / "whole" / "checkpoint-0000003.pt"
    resumed = train(records, tmp_path / "resumed", config, FAST, resume=halfway)
    assert resumed.steps == 6 and len(resumed.losses) == 3
    assert resumed.losses == pytest.approx(whole.losses[3:], rel=0, abs=0)
    a, _, _ = load_model(whole.final_checkpoint)
    b, _, _ = load_model(resumed.final_checkpoint)
    for name, value in parameters(a).items():
        assert torch.equal(value, parameters(b)[name]), name
    # Optimizer and scheduler continued too: the last checkpoints agree on both.
    last_a, last_b = read_checkpoint(whole.final_checkpoint), read_checkpoint(resumed.final_checkpoint)
    assert last_a["scheduler"] == last_b["scheduler"]
    for group_a, group_b in zip(last_a["optimizer"]["state"].values(), last_b["optimizer"]["state"].values()):
        assert torch.equal(group_a["exp_avg_sq"], group_b["exp_avg_sq"])


def test_checkpoint_holds_the_configs_and_rebuilds_the_model(flash_records, tmp_path) -> None:
    records, config = flash_records
    loss = LossConfig(rotation_weight=0.1, rho="l1", depth_normalised=False)
    result = train(records, tmp_path, config, replace(FAST, steps=3, loss=loss))
    payload = read_checkpoint(result.final_checkpoint)
    assert tuple(payload["model_config"]["dit_blocks"]) == (15, 25, 35) and tuple(payload["model_config"]["schedule_indices"]) == (0,)
    assert payload["train_config"]["loss"] == {"rotation_weight": 0.1, "huber_delta": 0.1,
                                               "rho": "l1", "depth_normalised": False}
    assert payload["step"] == 3
    model, kind, rebuilt = load_model(result.final_checkpoint)
    assert kind == "posehead" and rebuilt == config
    store = RecordStore(records)
    batch = next(evaluation_batches(store, [0, 1], config))
    with torch.no_grad():
        out = model(batch.inputs)
    assert out.positions_m[:, 1:].abs().max() > 0  # it moved off the hovering initialisation
    log = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    train_entries = [e for e in log if e["split"] == "train"]
    assert [e["step"] for e in train_entries] == [1, 2, 3]
    # The logged learning rate is the one the update used: peak * warm-up/cosine factor.
    expected = [1e-3 * learning_rate_factor(s, replace(FAST, steps=3)) for s in range(3)]
    assert [e["lr"] for e in train_entries] == pytest.approx(expected)
    held = [e for e in log if e["split"] == "validation"]
    split = make_split(store, SplitSpec(FAST.validation_fraction, FAST.test_fraction))
    assert len(held) == 1 and held[0]["episodes"] == len(split.validation)
    assert payload["split"] == split.record() and set(payload["split"]["scenes"]["test"]).isdisjoint(payload["split"]["scenes"]["train"])


def test_s2_starts_from_the_s1_weights_matching_states_by_schedule_index(flash_records, tmp_path) -> None:
    records, flash = flash_records
    s1 = train(records, tmp_path / "s1", flash, replace(FAST, steps=2))
    source, _, _ = load_model(s1.final_checkpoint)
    from diffwam_exec.posehead.model import PoseHead

    full = PoseHead(PoseHeadConfig.diffwam().reduced())
    initial_rows = full.state_fusion.state_embedding.detach().clone()
    kept = initialise_from(full, full.config, s1.final_checkpoint)
    assert kept == [f"state_fusion.state_embedding[{r}] (schedule index {r})" for r in (1, 2, 3)]
    assert torch.equal(full.state_fusion.state_embedding[0], source.state_fusion.state_embedding[0])
    assert torch.equal(full.state_fusion.state_embedding[1:], initial_rows[1:])
    assert torch.equal(full.decoder.pose_queries, source.decoder.pose_queries)
    # A Flash S2 run from the S1 checkpoint starts exactly at its weights.
    s2 = train(records, tmp_path / "s2", flash, replace(FAST, stage="S2", steps=1, init_from=str(s1.final_checkpoint)))
    assert read_checkpoint(s2.final_checkpoint)["train_config"]["stage"] == "S2"
    with pytest.raises(InvalidArgumentError, match="init_from"):
        TrainConfig(stage="S2")
    with pytest.raises(CheckpointError, match="does not fit"):
        initialise_from(PoseHead(flash.reduced(d_model=16)), flash.reduced(d_model=16), s1.final_checkpoint)


def test_bf16_autocast_where_asked(flash_records, tmp_path) -> None:
    cpu = torch.device("cpu")
    with autocast_context(cpu, "auto"):
        assert not torch.is_autocast_enabled("cpu")  # auto: only on CUDA
    with autocast_context(cpu, "bf16"):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
    records, config = flash_records
    result = train(records, tmp_path, config, replace(FAST, steps=2, precision="bf16"))
    assert all(math.isfinite(x) for x in result.losses)
    assert result.validation is not None and result.validation["valid"] == result.validation["episodes"]


def test_bad_training_configs_are_rejected(flash_records, tmp_path) -> None:
    for bad in (dict(precision="fp8"), dict(steps=0), dict(peak_lr=0.0), dict(min_lr_ratio=2.0), dict(model_kind="cnn")):
        with pytest.raises(InvalidArgumentError):
            replace(FAST, **bad)
    records, config = flash_records
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        train(records, tmp_path, config, FAST, resume=tmp_path / "missing.pt")
