"""Training on the synthetic task provably learns: held-out errors fall well below hovering."""

import numpy as np
import pytest
import torch

from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.losses import pose_loss
from diffwam_exec.posehead.metrics import Episode, evaluate
from diffwam_exec.posehead.model import PoseHead
from diffwam_exec.posehead.synthetic import SyntheticTask


def held_out_summary(model: PoseHead, task: SyntheticTask, seed: int):
    inputs, rotations, positions = task.sample(32, torch.Generator().manual_seed(seed))
    with torch.no_grad():
        out = model(inputs)
    episodes = [
        Episode("synthetic", "outdoor", positions[i].numpy(), rotations[i].numpy(), out.positions_m[i].numpy(), out.rotations[i].numpy())
        for i in range(32)
    ]
    return evaluate(episodes)["overall"]


@pytest.mark.e2e
def test_flash_head_learns_the_synthetic_task() -> None:
    torch.manual_seed(0)
    config = PoseHeadConfig.flash().reduced()
    model, task = PoseHead(config), SyntheticTask(config, seed=0)
    hover = held_out_summary(model, task, seed=99)  # untrained: identity poses (the zero-init heads)
    optimiser = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    generator = torch.Generator().manual_seed(1)
    losses = []
    for _ in range(120):
        inputs, rotations, positions = task.sample(16, generator)
        out = model(inputs)
        loss = pose_loss(out.rotations, out.positions_m, rotations, positions, out.scene_scale_m).total
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    trained = held_out_summary(model, task, seed=99)
    assert np.mean(losses[-10:]) < 0.2 * np.mean(losses[:10])
    assert trained.valid == 32
    assert trained.mean_rmse_m < 0.5 * hover.mean_rmse_m
    assert trained.mean_fde_m < 0.5 * hover.mean_fde_m
    assert trained.mean_roe_deg < 0.3 * hover.mean_roe_deg


def test_diffwam_head_takes_a_finite_training_step() -> None:
    torch.manual_seed(0)
    config = PoseHeadConfig.diffwam().reduced()
    model, task = PoseHead(config), SyntheticTask(config, seed=0)
    optimiser = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    inputs, rotations, positions = task.sample(4, torch.Generator().manual_seed(0))
    before = [p.detach().clone() for p in model.parameters() if p.requires_grad]
    out = model(inputs)
    loss = pose_loss(out.rotations, out.positions_m, rotations, positions, out.scene_scale_m).total
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)
    optimiser.step()
    after = [p.detach() for p in model.parameters() if p.requires_grad]
    assert any(not torch.equal(a, b) for a, b in zip(before, after))
