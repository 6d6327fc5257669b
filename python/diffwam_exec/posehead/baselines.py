"""Reference readouts to judge the head against (paper tab:baselines): a mean trajectory and an MLP.

Both read what the head reads (``PoseHeadInputs``) and answer a ``PoseHeadOutput``, so the same
training, evaluation and plug-in code runs them.

* ``MeanTrajectory``: the training set's mean trajectory, whatever the input. Positions either in
  metres (``scale="metric"``) or in units of the scene scale s0 and multiplied by the input's s0
  (``scale="scene"``, the default: it already uses the geometry); rotations: the chordal mean of
  each pose's teacher rotations (the SVD projection of their average onto SO(3)).
* ``MLPReadout``: the paper's "MLP" row, a feed-forward map of the same frozen predictive features
  and first-frame geometry. Each feature token is normalised and projected per DiT tap (learned,
  C -> ``token_dim``), averaged over the retained states; the projected grid of all slots, the
  anchor and the geometry grid (invalid cells zeroed) are flattened and mapped by a two-hidden-
  layer GELU MLP to 38 x (3 + 6) outputs. It gets the head's metric output, ``p = s0 (W q + b)``
  and Gram-Schmidt 6D rotations, and starts at hovering (zero last layer), so only the
  structured readout in between differs from the head.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError
from diffwam_exec.posehead.config import GEOMETRY_CHANNELS, PoseHeadConfig
from diffwam_exec.posehead.geometry import VALIDITY, scene_scale
from diffwam_exec.posehead.inputs import PoseHeadInputs, PoseHeadOutput
from diffwam_exec.posehead.model import IDENTITY_6D
from diffwam_exec.posehead.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix


def _output(positions_m: torch.Tensor, rotation_6d: torch.Tensor, s0: torch.Tensor, config: PoseHeadConfig) -> PoseHeadOutput:
    batch = positions_m.shape[0]
    rotations = rotation_6d_to_matrix(rotation_6d)
    identity = torch.eye(3, dtype=rotations.dtype, device=rotations.device).expand(batch, 1, 3, 3)
    return PoseHeadOutput(
        rotations=torch.cat((identity, rotations), dim=1),
        positions_m=torch.cat((positions_m.new_zeros(batch, 1, 3), positions_m), dim=1),
        rotation_6d=rotation_6d,
        scene_scale_m=s0,
        time_offsets_s=torch.linspace(0.0, config.horizon_s, config.n_poses, dtype=torch.float64, device=positions_m.device),
    )


class MeanTrajectory(nn.Module):
    """The mean training trajectory (see the module docstring); ``fit`` before use."""

    def __init__(self, config: PoseHeadConfig, scale: Literal["scene", "metric"] = "scene") -> None:
        super().__init__()
        if scale not in ("scene", "metric"):
            raise InvalidArgumentError(f"scale must be 'scene' or 'metric', got {scale!r}")
        self.config = config
        self.scale = scale
        self.register_buffer("mean_positions", torch.zeros(config.future_poses, 3))
        self.register_buffer("mean_rotation_6d", torch.tensor(IDENTITY_6D).repeat(config.future_poses, 1))
        self.fitted = False

    @torch.no_grad()
    def fit(self, rotations: torch.Tensor, positions_m: torch.Tensor, scene_scale_m: torch.Tensor) -> "MeanTrajectory":
        """Teacher trajectories (N, 39, 3, 3), (N, 39, 3) and their s0 (N,)."""
        n = positions_m.shape[0]
        if n == 0 or positions_m.shape[1:] != (self.config.n_poses, 3) or rotations.shape != (n, self.config.n_poses, 3, 3):
            raise InvalidSizeError(f"fit: expected (N, {self.config.n_poses}, 3, 3) and (N, {self.config.n_poses}, 3) "
                                   f"with N >= 1, got {tuple(rotations.shape)} and {tuple(positions_m.shape)}")
        future = positions_m[:, 1:].double()
        if self.scale == "scene":
            future = future / scene_scale_m.double()[:, None, None]
        self.mean_positions.copy_(future.mean(0).float())
        u, _, vh = torch.linalg.svd(rotations[:, 1:].double().mean(0))
        sign = torch.sign(torch.linalg.det(u @ vh))
        u[..., :, 2] *= sign[..., None]
        self.mean_rotation_6d.copy_(matrix_to_rotation_6d(u @ vh).float())
        self.fitted = True
        return self

    def forward(self, inputs: PoseHeadInputs) -> PoseHeadOutput:
        inputs.validate(self.config)
        batch = inputs.geometry.shape[0]
        s0 = scene_scale(inputs.geometry, self.config.scene_scale_bounds_m)
        positions = self.mean_positions.expand(batch, -1, -1)
        if self.scale == "scene":
            positions = s0[:, None, None] * positions
        return _output(positions, self.mean_rotation_6d.expand(batch, -1, -1), s0, self.config)


class MLPReadout(nn.Module):
    """A feed-forward readout of the head's inputs (see the module docstring)."""

    def __init__(self, config: PoseHeadConfig, hidden: int = 256, token_dim: int = 8) -> None:
        super().__init__()
        if hidden < 1 or token_dim < 1:
            raise InvalidArgumentError(f"hidden and token_dim must be >= 1, got {hidden}, {token_dim}")
        self.config = config
        c = config.backbone_channels
        self.norms = nn.ModuleList(nn.LayerNorm(c) for _ in range(config.n_taps))
        self.projections = nn.ModuleList(nn.Linear(c, token_dim) for _ in range(config.n_taps))
        inputs = (config.video_slots + 1) * config.feature_cells * token_dim + config.geometry_cells * GEOMETRY_CHANNELS
        self.mlp = nn.Sequential(nn.Linear(inputs, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, config.future_poses * 9))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)
        with torch.no_grad():
            self.mlp[-1].bias.view(config.future_poses, 9)[:, 3:].copy_(torch.tensor(IDENTITY_6D))

    def _tokens(self, hidden: torch.Tensor) -> torch.Tensor:
        """(B, S, L, T, H, W, C) -> (B, T * H * W * token_dim)."""
        projected = sum(projection(norm(hidden[:, :, tap]))
                        for tap, (norm, projection) in enumerate(zip(self.norms, self.projections)))
        return projected.mean(dim=1).flatten(1)

    def forward(self, inputs: PoseHeadInputs) -> PoseHeadOutput:
        inputs.validate(self.config)
        s0 = scene_scale(inputs.geometry, self.config.scene_scale_bounds_m)
        valid = (inputs.geometry[..., VALIDITY:] > 0.5).to(inputs.geometry.dtype)
        geometry = torch.cat((inputs.geometry[..., :VALIDITY] * valid, valid), dim=-1).flatten(1)
        x = torch.cat((self._tokens(inputs.features), self._tokens(inputs.anchor), geometry), dim=1)
        out = self.mlp(x).view(-1, self.config.future_poses, 9)
        return _output(s0[:, None, None] * out[..., :3], out[..., 3:], s0, self.config)
