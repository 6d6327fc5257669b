"""Data-parallel training: torchrun starts 2 CPU processes on gloo; they must end with identical
parameters, equal to one process training on the same global batches, and the loss must fall."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.dataset import evaluation_batches
from diffwam_exec.posehead.losses import pose_loss
from diffwam_exec.posehead.model import PoseHead
from diffwam_exec.posehead.records import RecordStore
from diffwam_exec.posehead.splits import SplitSpec, make_split
from diffwam_exec.posehead.train import TrainConfig, train

WORKER = Path(__file__).with_name("ddp_worker.py")


def training_loss(model: PoseHead, store: RecordStore, config: PoseHeadConfig) -> float:
    split = make_split(store, SplitSpec(0.15, 0.1))
    total = 0.0
    with torch.no_grad():
        for batch in evaluation_batches(store, split.train, config, batch_size=16):
            out = model(batch.inputs)
            loss = pose_loss(out.rotations, out.positions_m, batch.teacher_rotations, batch.teacher_positions_m,
                             out.scene_scale_m)
            total += float(loss.total) * len(batch)
    return total / len(split.train)


@pytest.mark.e2e
def test_two_gloo_ranks_match_each_other_and_a_single_process(flash_records, tmp_path) -> None:
    records, _ = flash_records
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
               str(WORKER), str(records), str(tmp_path)]
    completed = subprocess.run(command, env=environment, capture_output=True, text=True, timeout=240)
    assert completed.returncode == 0, completed.stderr[-3000:]
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    assert [r["world_size"] for r in ranks] == [2, 2]
    for name, value in ranks[0]["state"].items():
        assert torch.equal(value, ranks[1]["state"][name]), name  # DDP kept the replicas identical
    losses = ranks[0]["losses"]
    assert losses == ranks[1]["losses"]  # both log the mean over the ranks
    # The loss fell: over all training records, the trained replica against its initial state.
    config_head = PoseHeadConfig.flash().reduced()
    store = RecordStore(records)
    torch.manual_seed(0)
    initial, trained = PoseHead(config_head), PoseHead(config_head)
    trained.load_state_dict(ranks[0]["state"])
    assert training_loss(trained, store, config_head) < 0.9 * training_loss(initial, store, config_head)
    # One process, global batch 8, same seed and data order: the same updates up to rounding.
    config = TrainConfig(steps=24, batch_size=8, peak_lr=5e-3, warmup_steps=1, checkpoint_every=0, log_every=1,
                         validation_fraction=0.15, test_fraction=0.1, progress=False, device="cpu", precision="fp32")
    single = train(records, tmp_path / "single", PoseHeadConfig.flash().reduced(), config)
    assert abs(single.losses[0] - losses[0]) < 1e-6
    # Adam divides by the root of tiny second moments (the zero-initialised heads), which turns
    # float rounding of the gradient average into update differences: compare against the size
    # of the updates themselves.
    for name, value in single.model.state_dict().items():
        update = (value - initial.state_dict()[name]).abs().max()
        difference = (value - ranks[0]["state"][name]).abs().max()
        assert difference <= 0.02 * update + 1e-6, (name, float(difference), float(update))
