"""Rotations for the pose head: the 6D representation, Gram-Schmidt, and the squared geodesic.

6D convention: **columns**. ``a = (a1, a2)`` with ``a1 = a[..., 0:3]`` and ``a2 = a[..., 3:6]``
are the first two *columns* of ``R = Cn_R_Ck`` (Zhou et al. 2019, the paper's GS). For a
camera-to-initial-camera rotation those columns are the future camera's right (x) and down (y)
axes written in the initial camera frame, so the head reads out two physical directions.
Matrix -> 6D keeps ``R[..., :, 0]`` then ``R[..., :, 1]``; 6D -> matrix is Gram-Schmidt:
``b1 = a1/|a1|``, ``b2 = normalise(a2 - (b1.a2) b1)``, ``b3 = b1 x b2``, ``R = [b1 b2 b3]``.

Squared geodesic: on SO(3) the paper's ``arccos(clip((tr(R1^T R2) - 1)/2, -1, 1))`` has an
infinite slope at 0 and pi and rounds badly for small angles in float32 (``tr`` rounds to 3). We
evaluate ``theta`` exactly, by two formulas that agree at pi/2:

* up to ``theta = pi/2``: ``theta = 2 asin(sqrt(x))`` with ``x = |R1 - R2|_F^2 / 8 = sin^2(theta/2)``,
  accurate for small angles; below ``x = 1e-4`` a Taylor series (``asin(sqrt x)^2 = x + x^2/3 +
  8x^3/45 + ...``), so the gradient at exactly zero error is finite (zero);
* beyond: ``theta = atan2(|w| / 2, (tr R - 1) / 2)`` with ``R = R1^T R2`` and ``w = vee(R - R^T)
  = 2 sin(theta) axis``. Any function of ``x`` alone has a gradient that vanishes at pi (``x`` is
  at its maximum there, ``dx/dtheta = sin(theta) / 2``); ``|w|`` falls linearly to 0 at pi, so
  ``d(theta^2)/dtheta = 2 theta`` holds up to pi.

At exactly pi the distance has a kink (every direction brings the rotations closer), and the
gradient there is 0: the norm's subgradient at w = 0. The band where ``dL/dtheta`` departs from
2 theta by more than 1 % is under 1e-6 rad wide in float64 (``test_rotations``).
"""

from __future__ import annotations

import math

import torch

from diffwam_exec.errors import InvalidSizeError
from diffwam_exec.posehead.validation import check_trailing

GS_EPS = 1e-8
"""Floor on the norms Gram-Schmidt divides by (a degenerate 6D input gives a finite rotation)."""

_TAYLOR_LIMIT = 1e-4


def matrix_to_rotation_6d(rotation: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first column then the second column."""
    check_trailing("rotation", rotation, (3, 3))
    return torch.cat((rotation[..., :, 0], rotation[..., :, 1]), dim=-1)


def rotation_6d_to_matrix(rotation_6d: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) rotation by Gram-Schmidt on the two 3-vectors taken as columns."""
    check_trailing("rotation_6d", rotation_6d, (6,))
    a1, a2 = rotation_6d[..., 0:3], rotation_6d[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(GS_EPS)
    b2 = a2 - (b1 * a2).sum(dim=-1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=-1, keepdim=True).clamp_min(GS_EPS)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def _squared_angle_from_half_sine(x: torch.Tensor) -> torch.Tensor:
    """theta^2 = 4 asin(sqrt(x))^2 for x = sin^2(theta/2) <= 1/2, smooth at 0."""
    # Each branch sees only inputs where it is finite, so torch.where cannot mix in a NaN gradient.
    x_small = x.clamp(max=_TAYLOR_LIMIT)
    small = 4.0 * (x_small + x_small**2 / 3.0 + 8.0 * x_small**3 / 45.0)
    x_mid = x.clamp(min=_TAYLOR_LIMIT, max=0.5)
    mid = 4.0 * torch.asin(torch.sqrt(x_mid)) ** 2
    return torch.where(x < _TAYLOR_LIMIT, small, mid)


def _squared_angle_from_sine_and_cosine(rotation_a: torch.Tensor, rotation_b: torch.Tensor) -> torch.Tensor:
    """theta^2 = atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)^2 with R = R_a^T R_b: exact slope up to pi."""
    relative = rotation_a.transpose(-2, -1) @ rotation_b
    w = torch.stack((relative[..., 2, 1] - relative[..., 1, 2], relative[..., 0, 2] - relative[..., 2, 0],
                     relative[..., 1, 0] - relative[..., 0, 1]), dim=-1)
    sine = torch.linalg.vector_norm(w, dim=-1) / 2.0
    cosine = (relative.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    return torch.atan2(sine, cosine) ** 2


def squared_geodesic(rotation_a: torch.Tensor, rotation_b: torch.Tensor) -> torch.Tensor:
    """d_SO(3)(R_a, R_b)^2 in rad^2, shape (...), for (..., 3, 3) rotations (eq:diffwam_rotation_geodesic)."""
    check_trailing("rotation_a", rotation_a, (3, 3))
    if rotation_a.shape != rotation_b.shape:
        raise InvalidSizeError(f"rotation_b: expected shape {tuple(rotation_a.shape)}, got {tuple(rotation_b.shape)}")
    x = ((rotation_a - rotation_b) ** 2).sum(dim=(-2, -1)) / 8.0
    # The two formulas agree (value and slope 2 theta) at x = 1/2, theta = pi/2.
    return torch.where(x <= 0.5, _squared_angle_from_half_sine(x), _squared_angle_from_sine_and_cosine(rotation_a, rotation_b))
