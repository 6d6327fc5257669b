"""First-frame geometry: the 8-channel MoGe2 (or depth-sensor) grid, scene scale s0, and its encoder.

Grid layout, (B, H_g, W_g, 8) channels-last, cell (i, j) in image row/column order, camera frame
RDF (x right, y down, z forward), metres:
  0:3  signed-log XYZ, ``slog(x) = sign(x) log(1 + |x|)``
  3:6  unit surface normal
  6    log depth ``log d`` (d in metres)
  7    validity, 1 or 0; invalid cells must hold finite values (adapters write zeros)

Scene scale (eq:scene_scale): ``s0 = clip(median_{valid j} exp(g_j^depth), 0.1, 100)`` m; for an even
number of valid cells the median is the mean of the two middle depths (numpy's convention); with no
valid cell s0 = 1 (unit scale). s0 is computed without gradient: it is an input-derived constant.

Encoder (sec:architecture): geometry MLP on the 8 channels (invalid cells zeroed except validity),
plus a projected Fourier embedding of ``xbar = clip(XYZ/s0, -20, 20)``: ``[xbar, sin(f xbar),
cos(f xbar)]`` for f in {1, 2, 4} (21 features), plus a learned per-cell position embedding.
"""

from __future__ import annotations

import torch
from torch import nn

from diffwam_exec.posehead.config import GEOMETRY_CHANNELS, PoseHeadConfig

XYZ = slice(0, 3)
NORMAL = slice(3, 6)
LOG_DEPTH = 6
VALIDITY = 7


def signed_log(x: torch.Tensor) -> torch.Tensor:
    return torch.sign(x) * torch.log1p(torch.abs(x))


def signed_exp(y: torch.Tensor) -> torch.Tensor:
    """Inverse of ``signed_log``."""
    return torch.sign(y) * torch.expm1(torch.abs(y))


def masked_median(values: torch.Tensor, valid: torch.Tensor, empty_value: float) -> torch.Tensor:
    """Median over the last axis of the entries where ``valid``; ``empty_value`` where none is."""
    count = valid.sum(dim=-1)
    ordered = torch.where(valid, values, torch.full_like(values, float("inf"))).sort(dim=-1).values
    low = ((count - 1).clamp(min=0) // 2).unsqueeze(-1)
    high = (count // 2).clamp(max=values.shape[-1] - 1).unsqueeze(-1)
    median = 0.5 * (ordered.gather(-1, low) + ordered.gather(-1, high)).squeeze(-1)
    return torch.where(count > 0, median, torch.full_like(median, empty_value))


def scene_scale(geometry: torch.Tensor, bounds_m: tuple[float, float] = (0.1, 100.0)) -> torch.Tensor:
    """(B, H_g, W_g, 8) grid -> s0 (B,) in metres (eq:scene_scale)."""
    with torch.no_grad():
        flat = geometry.detach().flatten(1, 2)
        valid = flat[..., VALIDITY] > 0.5
        depth = torch.exp(flat[..., LOG_DEPTH].clamp(max=80.0))  # clamp: exp stays finite in float32
        return masked_median(depth, valid, empty_value=1.0).clamp(*bounds_m)


def fourier_coordinates(normalised_xyz: torch.Tensor, frequencies: tuple[float, ...]) -> torch.Tensor:
    """(..., 3) -> (..., 3 + 6 len(frequencies)): [x, sin(f x) for f, cos(f x) for f]."""
    scaled = torch.cat([f * normalised_xyz for f in frequencies], dim=-1)
    return torch.cat((normalised_xyz, torch.sin(scaled), torch.cos(scaled)), dim=-1)


class GeometryEncoder(nn.Module):
    """(B, H_g, W_g, 8) grid and s0 (B,) -> geometry tokens (B, H_g W_g, d)."""

    def __init__(self, config: PoseHeadConfig) -> None:
        super().__init__()
        d = config.d_model
        self.frequencies = tuple(config.fourier_frequencies)
        self.coordinate_clip = config.coordinate_clip
        self.mlp = nn.Sequential(nn.Linear(GEOMETRY_CHANNELS, d), nn.GELU(), nn.Linear(d, d))
        self.coordinate_proj = nn.Linear(3 + 6 * len(self.frequencies), d)
        self.cell_embedding = nn.Parameter(torch.randn(config.geometry_cells, d) * 0.02)

    def forward(self, geometry: torch.Tensor, s0: torch.Tensor) -> torch.Tensor:
        flat = geometry.flatten(1, 2)
        valid = (flat[..., VALIDITY : VALIDITY + 1] > 0.5).to(flat.dtype)
        channels = torch.cat((flat[..., :VALIDITY] * valid, valid), dim=-1)
        xyz = signed_exp(channels[..., XYZ])
        xbar = (xyz / s0[:, None, None]).clamp(-self.coordinate_clip, self.coordinate_clip)
        coordinates = self.coordinate_proj(fourier_coordinates(xbar, self.frequencies))
        return self.mlp(channels) + coordinates + self.cell_embedding
