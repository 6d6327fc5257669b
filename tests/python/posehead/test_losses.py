"""The two-term objective against hand-computed values."""

import math

import pytest
import torch

from diffwam_exec.errors import InvalidSizeError, NonFiniteError
from diffwam_exec.posehead.config import LossConfig
from diffwam_exec.posehead.losses import huber, pose_loss
from diffwam_exec.posehead.synthetic import yaw_rotation


def identity_trajectory(batch: int = 1, n: int = 39) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.eye(3).expand(batch, n, 3, 3).clone(), torch.zeros(batch, n, 3)


def test_huber_hand_values() -> None:
    r = torch.tensor([0.05, -0.1, 0.3, -2.0])
    # 0.5 r^2 inside delta = 0.1; delta (|r| - delta/2) outside.
    expected = torch.tensor([0.00125, 0.005, 0.1 * 0.25, 0.1 * 1.95])
    assert torch.allclose(huber(r, 0.1), expected)


def test_position_term_is_normalised_by_s0_and_excludes_the_initial_pose() -> None:
    rotations, positions = identity_trajectory()
    target_rotations, target_positions = identity_trajectory()
    positions[0, 1:, 0] = 1.0  # 1 m error on x at every future pose
    positions[0, 0] = 100.0  # the fixed initial pose must not count
    s0 = torch.tensor([4.0])
    loss = pose_loss(rotations, positions, target_rotations, target_positions, s0, LossConfig(huber_delta=1.0))
    # r = 0.25 on one of three axes: mean over 3T = (0.5 * 0.25^2) / 3.
    assert loss.position.item() == pytest.approx(0.5 * 0.0625 / 3)
    assert loss.rotation.item() == 0.0
    assert loss.total.item() == pytest.approx(loss.position.item())


def test_rotation_term_and_weight() -> None:
    rotations, positions = identity_trajectory()
    target_rotations, target_positions = identity_trajectory()
    angles = torch.zeros(39)
    angles[1:20] = 0.5
    target_rotations[0] = yaw_rotation(angles)
    target_rotations[0, 0] = yaw_rotation(torch.tensor(2.0))  # excluded
    loss = pose_loss(rotations, positions, target_rotations, target_positions, torch.ones(1), LossConfig(rotation_weight=0.03))
    assert loss.rotation.item() == pytest.approx(19 * 0.25 / 38, rel=1e-5)
    assert loss.total.item() == pytest.approx(0.03 * 19 * 0.25 / 38, rel=1e-5)


def test_s0_normaliser_is_stop_gradient() -> None:
    rotations, _ = identity_trajectory(2)
    target_rotations, target_positions = identity_trajectory(2)
    target_positions[:, 1:] = 1.0
    raw = torch.randn(2, 39, 3, generator=torch.Generator().manual_seed(0))
    s0 = torch.tensor([2.0, 5.0], requires_grad=True)
    positions = s0[:, None, None] * raw  # the head's p = s0 (W q + b)
    pose_loss(rotations, positions, target_rotations, target_positions, s0, LossConfig(huber_delta=10.0)).total.backward()
    # Reference with the normaliser as a constant: quadratic Huber, L = mean(0.5 ((s raw - p*)/c)^2), c = s.
    constant = torch.tensor([2.0, 5.0])
    s_ref = torch.tensor([2.0, 5.0], requires_grad=True)
    residual = (s_ref[:, None, None] * raw[:, 1:] - target_positions[:, 1:]) / constant[:, None, None]
    (0.5 * residual**2).mean().backward()
    assert torch.allclose(s0.grad, s_ref.grad, rtol=1e-6)


def test_batch_mean_matches_per_sample_mean() -> None:
    torch.manual_seed(0)
    rotations = yaw_rotation(torch.rand(3, 39))
    positions = torch.randn(3, 39, 3)
    target_rotations, target_positions = identity_trajectory(3)
    s0 = torch.tensor([1.0, 2.0, 3.0])
    whole = pose_loss(rotations, positions, target_rotations, target_positions, s0).total
    each = [pose_loss(rotations[i : i + 1], positions[i : i + 1], target_rotations[i : i + 1], target_positions[i : i + 1], s0[i : i + 1]).total for i in range(3)]
    assert whole.item() == pytest.approx(sum(e.item() for e in each) / 3, rel=1e-6)


def test_bad_inputs_are_rejected() -> None:
    rotations, positions = identity_trajectory()
    with pytest.raises(InvalidSizeError, match=r"\(B, 1 \+ T, 3\)"):
        pose_loss(rotations, positions[:, :, :2], rotations, positions, torch.ones(1))
    with pytest.raises(InvalidSizeError, match="target_positions_m"):
        pose_loss(rotations, positions, rotations, positions[:, :38], torch.ones(1))
    bad = positions.clone()
    bad[0, 3, 1] = math.nan
    with pytest.raises(NonFiniteError):
        pose_loss(rotations, positions, rotations, bad, torch.ones(1))
