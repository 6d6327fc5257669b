"""What the pose head consumes and returns, and the interface of the frozen feature providers.

The video backbone (MiniMax H3) and MoGe2 are external and frozen; they reach the head only as the
tensors of ``PoseHeadInputs``. Shapes, with S = |K| retained schedule states, L = DiT taps:

* ``features``     (B, S, L, T_v, H_z, W_z, C)  predictive hidden states Z (eq:feature_shape)
* ``anchor``       (B, S, L, 1,   H_z, W_z, C)  observation-anchor hidden states A_0
* ``noise_levels`` (B, S, T_v) in [0, 1]        each slot's native (token-wise) timestep of that
                                                evaluation, normalised by the schedule's maximum
* ``geometry``     (B, H_g, W_g, 8)             first-frame grid G_0 (layout: ``geometry.py``)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from diffwam_exec.errors import OutOfRangeError
from diffwam_exec.posehead.config import GEOMETRY_CHANNELS, PoseHeadConfig
from diffwam_exec.posehead.validation import check_finite, check_floating, check_shape


@dataclass(frozen=True)
class PoseHeadInputs:
    features: torch.Tensor
    anchor: torch.Tensor
    noise_levels: torch.Tensor
    geometry: torch.Tensor

    def validate(self, config: PoseHeadConfig) -> None:
        """Raise InvalidSizeError / NonFiniteError / OutOfRangeError on input the head cannot use."""
        h, w = config.feature_grid_hw
        s, l, t, c = config.n_states, config.n_taps, config.video_slots, config.backbone_channels
        for name in ("features", "anchor", "noise_levels", "geometry"):
            check_floating(name, getattr(self, name))
        check_shape("features", self.features, (None, s, l, t, h, w, c), ("B", "S", "L", "T_v", "H_z", "W_z", "C"))
        batch = self.features.shape[0]
        check_shape("anchor", self.anchor, (batch, s, l, 1, h, w, c), ("B", "S", "L", "1", "H_z", "W_z", "C"))
        check_shape("noise_levels", self.noise_levels, (batch, s, t), ("B", "S", "T_v"))
        gh, gw = config.geometry_grid_hw
        check_shape("geometry", self.geometry, (batch, gh, gw, GEOMETRY_CHANNELS), ("B", "H_g", "W_g", "8"))
        for name in ("features", "anchor", "noise_levels", "geometry"):
            check_finite(name, getattr(self, name))
        if bool(((self.noise_levels < 0) | (self.noise_levels > 1)).any()):
            raise OutOfRangeError("noise_levels: expected values in [0, 1] (timestep / schedule maximum)")


@dataclass(frozen=True)
class PoseHeadOutput:
    """A batch of 39-pose proposals ``Cn_T_Ck`` (index 0 is the fixed identity)."""

    rotations: torch.Tensor
    """(B, 39, 3, 3) ``Cn_R_Ck``."""
    positions_m: torch.Tensor
    """(B, 39, 3) ``p_k`` in metres, camera frame RDF of the capture image."""
    rotation_6d: torch.Tensor
    """(B, 38, 6) raw head output before Gram-Schmidt (columns convention, ``rotations.py``)."""
    scene_scale_m: torch.Tensor
    """(B,) s0."""
    time_offsets_s: torch.Tensor
    """(39,) delta_k, shared by prediction and supervision."""

    def poses(self) -> torch.Tensor:
        """(B, 39, 4, 4) homogeneous ``Cn_T_Ck``."""
        batch, n = self.positions_m.shape[:2]
        poses = torch.zeros(batch, n, 4, 4, dtype=self.rotations.dtype, device=self.rotations.device)
        poses[..., :3, :3] = self.rotations
        poses[..., :3, 3] = self.positions_m
        poses[..., 3, 3] = 1.0
        return poses


class FeatureProvider(Protocol):
    """A frozen video backbone read out at the configured schedule indices and DiT taps."""

    def predictive_state(self, image_rgb: np.ndarray, instruction: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(H, W, 3) uint8 image, instruction -> (features, anchor, noise_levels) without batch axis."""
        ...


class GeometryProvider(Protocol):
    """A frozen first-frame geometry source (MoGe2, or a depth sensor), see ``adapters.py``."""

    def geometry_grid(self, image_rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 image -> (H_g, W_g, 8) float grid."""
        ...
