"""Distillation objective (eq:training_objective .. eq:rotation_objective).

``L = L_pos + lambda_R L_rot`` over the T = 38 future poses (index 0, the fixed identity, is
excluded; every future pose has equal weight), averaged over the batch:

* ``L_pos = 1/(3T) sum_t sum_j rho((p_hat_tj - p*_tj) / sg(s0))`` with rho the Huber penalty
  ``rho(r) = r^2/2 if |r| <= delta else delta (|r| - delta/2)``, delta = ``LossConfig.huber_delta``
  (0.1, i.e. 10 % of the scene scale) - the paper leaves rho open. ``LossConfig.rho`` selects
  "l2" (r^2/2) or "l1" (|r|) instead, and ``depth_normalised=False`` drops the division by sg(s0)
  (residuals in metres): the loss axes of tab:simple_loss_pilot.
* ``L_rot = 1/T sum_t d_SO(3)(R_hat_t, R*_t)^2`` in rad^2 (``rotations.squared_geodesic``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from diffwam_exec.errors import InvalidSizeError
from diffwam_exec.posehead.config import LossConfig
from diffwam_exec.posehead.rotations import squared_geodesic
from diffwam_exec.posehead.validation import check_finite, check_shape


@dataclass(frozen=True)
class PoseLoss:
    total: torch.Tensor
    position: torch.Tensor
    rotation: torch.Tensor


def huber(residual: torch.Tensor, delta: float) -> torch.Tensor:
    magnitude = residual.abs()
    return torch.where(magnitude <= delta, 0.5 * residual**2, delta * (magnitude - 0.5 * delta))


def robust_penalty(residual: torch.Tensor, config: LossConfig) -> torch.Tensor:
    """rho of ``LossConfig.rho`` applied elementwise."""
    if config.rho == "huber":
        return huber(residual, config.huber_delta)
    if config.rho == "l2":
        return 0.5 * residual**2
    return residual.abs()


def pose_loss(
    rotations: torch.Tensor,
    positions_m: torch.Tensor,
    target_rotations: torch.Tensor,
    target_positions_m: torch.Tensor,
    scene_scale_m: torch.Tensor,
    config: LossConfig | None = None,
) -> PoseLoss:
    """Predicted and teacher 39-pose trajectories (B, 39, 3, 3) / (B, 39, 3), s0 (B,) -> loss."""
    config = config or LossConfig()
    check_shape("positions_m", positions_m, (None, None, 3), ("B", "1 + T", "3"))
    batch, n_poses = positions_m.shape[:2]
    if n_poses < 2:
        raise InvalidSizeError(f"positions_m: expected (B, 1 + T, 3) with T >= 1 future poses, got {tuple(positions_m.shape)}")
    check_shape("rotations", rotations, (batch, n_poses, 3, 3), ("B", "1 + T", "3", "3"))
    check_shape("target_positions_m", target_positions_m, (batch, n_poses, 3), ("B", "1 + T", "3"))
    check_shape("target_rotations", target_rotations, (batch, n_poses, 3, 3), ("B", "1 + T", "3", "3"))
    check_shape("scene_scale_m", scene_scale_m, (batch,), ("B",))
    check_finite("target_positions_m", target_positions_m)
    check_finite("target_rotations", target_rotations)
    residual = positions_m[:, 1:] - target_positions_m[:, 1:]
    if config.depth_normalised:
        residual = residual / scene_scale_m.detach()[:, None, None]
    position = robust_penalty(residual, config).mean()
    rotation = squared_geodesic(rotations[:, 1:], target_rotations[:, 1:]).mean()
    return PoseLoss(total=position + config.rotation_weight * rotation, position=position, rotation=rotation)
