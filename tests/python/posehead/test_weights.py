"""Weights in and out by block (posehead.weights): bitwise round trips in both namings, refusals
that name the tensor and leave the model as it was, per-block freezing, and the provenance a
training run records."""

from dataclasses import replace

import pytest
import torch

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.checkpoints import config_from_dict, config_to_dict, read_checkpoint
from diffwam_exec.posehead.cli import main
from diffwam_exec.posehead.config import BLOCKS, PoseHeadConfig
from diffwam_exec.posehead.model import PoseHead
from diffwam_exec.posehead.synthetic import SyntheticTask
from diffwam_exec.posehead.train import TrainConfig, train
from diffwam_exec.posehead.weights import WeightsError, file_sha256, load_blocks, read_blocks, save_blocks

FLASH = PoseHeadConfig.flash().reduced()
PREPARED = ("front_end", "factorized")


def head(seed: int, config: PoseHeadConfig = FLASH) -> PoseHead:
    torch.manual_seed(seed)
    model = PoseHead(config).eval()
    with torch.no_grad():  # the zero-initialised heads would hide every other block's weights
        model.heads.position.weight.normal_(std=0.1)
        model.heads.rotation.weight.normal_(std=0.1)
    return model


def state(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def outputs(model, config: PoseHeadConfig = FLASH) -> tuple[torch.Tensor, torch.Tensor]:
    inputs, _, _ = SyntheticTask(config).sample(2, torch.Generator().manual_seed(5))
    with torch.no_grad():
        out = model(inputs)
    return out.positions_m, out.rotations


def test_every_block_saved_and_loaded_into_a_fresh_model_gives_bitwise_equal_outputs(tmp_path) -> None:
    source, fresh = head(1), head(2)
    assert not torch.equal(outputs(source)[0], outputs(fresh)[0])
    path = save_blocks(source, tmp_path / "all.safetensors")
    load = load_blocks(fresh, path)
    assert load.blocks == BLOCKS and load.left_unchanged == () and load.tensors == len(source.state_dict())
    assert load.sha256 == file_sha256(path) and len(load.sha256) == 64
    for a, b in zip(outputs(source), outputs(fresh)):
        assert torch.equal(a, b)


def test_the_providers_names_round_trip_bitwise_and_follow_the_dit_blocks_not_the_tap_order(tmp_path) -> None:
    source = head(1)
    path = save_blocks(source, tmp_path / "provider.safetensors", PREPARED, names="provider")
    tensors, metadata = read_blocks(path)
    assert metadata["names"] == "provider" and metadata["blocks"] == "front_end,factorized"
    assert {"taps.15.norm.weight", "taps.25.proj.bias", "taps.35.fusion_logit", "spatiotemporal.slot_embedding"} <= set(tensors)
    assert not any(name.startswith(("front_end.", "factorized.")) for name in tensors)
    assert torch.equal(tensors["taps.25.proj.weight"], source.front_end.projections[1].weight)
    assert torch.equal(tensors["taps.35.fusion_logit"], source.front_end.fusion_logits[2])
    # The same taps configured in another order: each DiT block's weights land on its own tap.
    reordered = replace(FLASH, dit_blocks=(35, 15, 25))
    target = PoseHead(reordered)
    assert load_blocks(target, path).blocks == PREPARED
    assert torch.equal(target.front_end.projections[0].weight, source.front_end.projections[2].weight)
    assert torch.equal(target.front_end.fusion_logits, source.front_end.fusion_logits[[2, 0, 1]])
    # With the remaining blocks from a module-named file, the fresh model answers bitwise alike.
    fresh = head(2)
    load_blocks(fresh, path)
    rest = save_blocks(source, tmp_path / "rest.safetensors", [b for b in BLOCKS if b not in PREPARED])
    assert load_blocks(fresh, rest).blocks == tuple(b for b in BLOCKS if b not in PREPARED)
    for a, b in zip(outputs(source), outputs(fresh)):
        assert torch.equal(a, b)


def test_a_partial_block_is_refused_naming_the_tensor_unless_asked_for(tmp_path) -> None:
    from safetensors.torch import save_file

    tensors = {k: v.contiguous() for k, v in head(1).state_dict().items() if k.startswith("front_end.")}
    del tensors["front_end.projections.1.bias"]
    path = tmp_path / "partial.safetensors"
    save_file(tensors, str(path))
    model = head(2)
    before = state(model)
    with pytest.raises(WeightsError, match=r"missing tensors.*front_end\.projections\.1\.bias"):
        load_blocks(model, path)
    assert all(torch.equal(v, state(model)[k]) for k, v in before.items())  # nothing changed
    load = load_blocks(model, path, allow_partial=True)
    assert load.left_unchanged == ("front_end.projections.1.bias",) and load.blocks == ("front_end",)
    assert torch.equal(model.front_end.projections[1].bias, before["front_end.projections.1.bias"])
    assert torch.equal(model.front_end.projections[0].weight, tensors["front_end.projections.0.weight"])
    # Asking for a block the file has nothing of is refused too.
    with pytest.raises(WeightsError, match=r"no tensors of the blocks \['decoder'\]"):
        load_blocks(model, path, blocks=["front_end", "decoder"])


def test_unexpected_and_misshaped_tensors_are_named_and_nothing_is_loaded(tmp_path) -> None:
    from safetensors.torch import save_file

    good = {k: v.contiguous() for k, v in head(1).state_dict().items() if k.startswith("heads.")}
    model = head(2)
    before = state(model)
    save_file({**good, "heads.extra.weight": torch.zeros(2)}, str(tmp_path / "extra.safetensors"))
    with pytest.raises(WeightsError, match=r"unexpected tensors.*heads\.extra\.weight"):
        load_blocks(model, tmp_path / "extra.safetensors")
    wider = save_blocks(head(1, replace(FLASH, d_model=48)), tmp_path / "wider.safetensors", ["heads"])
    with pytest.raises(WeightsError, match=r"shapes differ: \['heads\.position\.weight: file \(3, 48\), model \(3, 32\)"):
        load_blocks(model, wider)
    other_taps = save_blocks(head(1, replace(FLASH, dit_blocks=(3, 5, 7))), tmp_path / "taps.safetensors", PREPARED,
                             names="provider")
    with pytest.raises(WeightsError, match=r"unexpected tensors.*DiT blocks read: \[15, 25, 35\].*taps\.3\.norm\.bias"):
        load_blocks(model, other_taps)
    (tmp_path / "garbage.safetensors").write_bytes(b"\x07not a header")
    with pytest.raises(WeightsError, match="not a readable safetensors file"):
        load_blocks(model, tmp_path / "garbage.safetensors")
    with pytest.raises(WeightsError, match="no such weights file"):
        load_blocks(model, tmp_path / "absent.safetensors")
    with pytest.raises(WeightsError, match="has no provider name"):
        save_blocks(model, tmp_path / "x.safetensors", ["decoder"], names="provider")
    with pytest.raises(InvalidArgumentError, match="unknown blocks"):
        save_blocks(model, tmp_path / "x.safetensors", ["backbone"])
    assert all(torch.equal(v, state(model)[k]) for k, v in before.items())


def test_freezing_is_per_block_and_old_checkpoints_keep_their_meaning() -> None:
    model = PoseHead(replace(PoseHeadConfig.diffwam().reduced(), frozen_blocks=("decoder",)))
    assert all(p.requires_grad is (not n.startswith("decoder.")) for n, p in model.named_parameters())
    with pytest.raises(InvalidArgumentError, match="frozen_blocks"):
        replace(FLASH, frozen_blocks=("backbone",))
    old = config_to_dict(FLASH)
    del old["frozen_blocks"]
    assert config_from_dict(PoseHeadConfig, {**old, "freeze_front_end": True}).frozen_blocks == PREPARED
    assert config_from_dict(PoseHeadConfig, {**old, "freeze_front_end": False}).frozen_blocks == ()


FAST = TrainConfig(steps=3, batch_size=4, peak_lr=1e-3, warmup_steps=1, checkpoint_every=0, log_every=1,
                   validation_fraction=0.15, test_fraction=0.1, progress=False, device="cpu", precision="fp32")


def test_training_on_loaded_blocks_keeps_them_and_records_where_they_came_from(flash_records, tmp_path, capsys) -> None:
    records, config = flash_records
    prepared = save_blocks(head(7, config), tmp_path / "prepared.safetensors", PREPARED, names="provider")
    result = train(records, tmp_path / "s1", config, replace(FAST, load_blocks=(str(prepared),)))
    assert "frozen at their seeded initial weights" not in capsys.readouterr().err
    payload = read_checkpoint(result.final_checkpoint)
    blocks = payload["blocks"]
    for block in PREPARED:
        assert blocks[block]["initial"] == {"kind": "weights", "path": str(prepared), "sha256": file_sha256(prepared),
                                            "left_unchanged": []}
        assert blocks[block]["trained"] is False
    assert blocks["decoder"] == {"initial": {"kind": "seed", "seed": 0}, "trained": True}
    # The frozen blocks are exactly the file's after training; a trained one moved.
    trained = result.model.state_dict()
    loaded = head(0, config)
    load_blocks(loaded, prepared)
    for name, value in loaded.state_dict().items():
        if name.startswith(PREPARED):
            assert torch.equal(trained[name], value), name
    assert not torch.equal(trained["decoder.pose_queries"], PoseHead(config).decoder.pose_queries)
    # S2 from it: the checkpoint is the start, the file is remembered as where the blocks came from.
    s2 = train(records, tmp_path / "s2", config, replace(FAST, stage="S2", init_from=str(result.final_checkpoint)))
    record = read_checkpoint(s2.final_checkpoint)["blocks"]["front_end"]
    assert record["initial"]["kind"] == "checkpoint" and record["initial"]["sha256"] == file_sha256(result.final_checkpoint)
    assert record["earlier"]["initial"]["sha256"] == file_sha256(prepared)


def test_the_command_line_warns_of_random_frozen_blocks_and_unfreezes_them(flash_records, tmp_path, capsys) -> None:
    records, _ = flash_records
    common = ["train", "--records", str(records), "--steps", "2", "--batch-size", "4", "--warmup", "1",
              "--checkpoint-every", "0", "--no-progress", "--device", "cpu", "--precision", "fp32"]
    assert main([*common, "--out", str(tmp_path / "seeded")]) == 0
    assert "the blocks ['front_end', 'factorized'] are frozen at their seeded initial weights" in capsys.readouterr().err
    assert main([*common, "--out", str(tmp_path / "open"), "--unfreeze", "front_end,factorized"]) == 0
    assert "frozen at their seeded" not in capsys.readouterr().err
    payload = read_checkpoint(tmp_path / "open" / "final.pt")
    assert tuple(payload["model_config"]["frozen_blocks"]) == ()
    assert all(entry["trained"] for entry in payload["blocks"].values())
    out = tmp_path / "blocks.safetensors"
    assert main(["export-blocks", "--checkpoint", str(tmp_path / "open" / "final.pt"), "--out", str(out),
                 "--blocks", "front_end,factorized", "--names", "provider"]) == 0
    assert file_sha256(out) in capsys.readouterr().out
    assert main([*common, "--out", str(tmp_path / "loaded"), "--load-blocks", str(out)]) == 0
    assert read_checkpoint(tmp_path / "loaded" / "final.pt")["blocks"]["factorized"]["initial"]["sha256"] == file_sha256(out)
    assert main([*common, "--out", str(tmp_path / "bad"), "--load-blocks", str(tmp_path / "none.safetensors")]) == 2
    assert "no such weights file" in capsys.readouterr().err
