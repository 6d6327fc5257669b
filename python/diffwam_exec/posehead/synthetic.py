"""A synthetic distillation task whose trajectories are recoverable from the features.

It stands in for the frozen video backbone and MoGe2 in tests and CPU smoke training: the
"backbone" writes a linear code of each slot's normalised pose into that slot's features, so a
readout that learns the inverse map and scales it by s0 recovers the trajectory exactly.

Per sample: scene scale s ~ log-uniform [2, 20] m; constant velocity in the camera frame (in units
of s per horizon) and a yaw (rotation about the camera's down axis y) growing linearly to
psi_T in [-pi/2, pi/2]. Pose t (tau = t / 38): ``R_t = R_y(psi_T tau)``,
``p_t = s sum_{i<t} R_y(psi_T (i + 1/2)/38) v / 38``.

Features of slot u, state k, tap l: ``E_l c_u + a + n_k`` with ``c_u = (p_u / s, sin psi_u,
cos psi_u - 1)``, fixed random ``E_l`` (C x 5), a per-sample appearance pattern a over the cells,
and noise whose level falls with the schedule index (later states are cleaner). The anchor holds
the appearance only. Geometry: a fronto-parallel plane at depth s, so s0 = s.
"""

from __future__ import annotations

import math

import torch

from diffwam_exec.posehead.config import GEOMETRY_CHANNELS, PoseHeadConfig
from diffwam_exec.posehead.geometry import LOG_DEPTH, NORMAL, VALIDITY, XYZ, signed_log
from diffwam_exec.posehead.inputs import PoseHeadInputs

CODE_DIM = 5


def yaw_rotation(angle_rad: torch.Tensor) -> torch.Tensor:
    """(...) -> (..., 3, 3) rotation about the camera y (down) axis."""
    c, s = torch.cos(angle_rad), torch.sin(angle_rad)
    zero, one = torch.zeros_like(angle_rad), torch.ones_like(angle_rad)
    return torch.stack(
        (torch.stack((c, zero, s), -1), torch.stack((zero, one, zero), -1), torch.stack((-s, zero, c), -1)), dim=-2
    )


class SyntheticTask:
    def __init__(self, config: PoseHeadConfig, seed: int = 0, appearance_std: float = 0.5, noise_std: float = 0.1) -> None:
        self.config = config
        self.appearance_std = appearance_std
        self.noise_std = noise_std
        generator = torch.Generator().manual_seed(seed)
        self.encoders = torch.randn(config.n_taps, config.backbone_channels, CODE_DIM, generator=generator)

    def trajectories(self, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(rotations (B,39,3,3), positions_m (B,39,3), yaw (B,39), scene scale (B,))."""
        steps = self.config.future_poses

        def uniform(low: float, high: float, *shape: int) -> torch.Tensor:
            return low + (high - low) * torch.rand(*shape, generator=generator)

        scale = torch.exp(uniform(math.log(2.0), math.log(20.0), batch))
        velocity = torch.stack((uniform(-0.3, 0.3, batch), uniform(-0.15, 0.15, batch), uniform(-0.3, 0.6, batch)), -1)
        final_yaw = uniform(-math.pi / 2, math.pi / 2, batch)
        tau = torch.arange(steps + 1, dtype=torch.float32) / steps
        yaw = final_yaw[:, None] * tau
        midpoint_yaw = final_yaw[:, None] * (torch.arange(steps, dtype=torch.float32) + 0.5) / steps
        step = torch.einsum("btij,bj->bti", yaw_rotation(midpoint_yaw), velocity) / steps
        positions = scale[:, None, None] * torch.cat((torch.zeros(batch, 1, 3), step.cumsum(dim=1)), dim=1)
        return yaw_rotation(yaw), positions, yaw, scale

    def sample(self, batch: int, generator: torch.Generator) -> tuple[PoseHeadInputs, torch.Tensor, torch.Tensor]:
        """(inputs, target rotations (B,39,3,3), target positions_m (B,39,3))."""
        cfg = self.config
        rotations, positions, yaw, scale = self.trajectories(batch, generator)
        h, w = cfg.feature_grid_hw
        code = torch.cat((positions / scale[:, None, None], torch.sin(yaw)[..., None], (torch.cos(yaw) - 1)[..., None]), -1)
        signal = torch.einsum("lcm,btm->bltc", self.encoders, code)  # (B, L, T_v, C)
        appearance = self.appearance_std * torch.randn(batch, 1, 1, 1, h, w, cfg.backbone_channels, generator=generator)
        state_noise = self.noise_std * (1.0 - torch.arange(cfg.n_states, dtype=torch.float32) / cfg.n_states)
        shape = (batch, cfg.n_states, cfg.n_taps, cfg.video_slots, h, w, cfg.backbone_channels)
        noise = torch.randn(*shape, generator=generator) * state_noise[None, :, None, None, None, None, None]
        features = signal[:, None, :, :, None, None, :] + appearance + noise
        anchor = appearance.expand(batch, cfg.n_states, cfg.n_taps, 1, h, w, cfg.backbone_channels).clone()
        noise_levels = (state_noise / self.noise_std)[None, :, None].expand(batch, -1, cfg.video_slots).clone()
        return PoseHeadInputs(features, anchor, noise_levels, self.plane_geometry(scale)), rotations, positions

    def plane_geometry(self, depth_m: torch.Tensor) -> torch.Tensor:
        """(B,) plane depths -> (B, H_g, W_g, 8) grids of a fronto-parallel plane, all cells valid."""
        gh, gw = self.config.geometry_grid_hw
        batch = depth_m.shape[0]
        rays_x = torch.linspace(-0.5, 0.5, gw).expand(gh, gw)
        rays_y = torch.linspace(-0.3, 0.3, gh)[:, None].expand(gh, gw)
        rays = torch.stack((rays_x, rays_y, torch.ones(gh, gw)), -1)
        grid = torch.zeros(batch, gh, gw, GEOMETRY_CHANNELS)
        grid[..., XYZ] = signed_log(depth_m[:, None, None, None] * rays)
        grid[..., NORMAL] = torch.tensor([0.0, 0.0, -1.0])
        grid[..., LOG_DEPTH] = torch.log(depth_m)[:, None, None]
        grid[..., VALIDITY] = 1.0
        return grid
