"""Rotations for the pose head: the 6D representation, Gram-Schmidt, and the squared geodesic.

6D convention: **columns**. ``a = (a1, a2)`` with ``a1 = a[..., 0:3]`` and ``a2 = a[..., 3:6]``
are the first two *columns* of ``R = Cn_R_Ck`` (Zhou et al. 2019, the paper's GS). For a
camera-to-initial-camera rotation those columns are the future camera's right (x) and down (y)
axes written in the initial camera frame, so the head reads out two physical directions.
Matrix -> 6D keeps ``R[..., :, 0]`` then ``R[..., :, 1]``; 6D -> matrix is Gram-Schmidt:
``b1 = a1/|a1|``, ``b2 = normalise(a2 - (b1.a2) b1)``, ``b3 = b1 x b2``, ``R = [b1 b2 b3]``.

Squared geodesic: on SO(3) the paper's ``arccos(clip((tr(R1^T R2) - 1)/2, -1, 1))`` equals
``theta = 2 asin(sqrt(x))`` with ``x = |R1 - R2|_F^2 / 8 = sin^2(theta/2)``. We evaluate
``theta^2 = 4 asin(sqrt(x))^2`` from ``x`` because it is accurate for small angles in float32
(``tr`` rounds to 3 there) and smooth at ``x = 0``: below ``x = 1e-4`` a Taylor series is used
(``asin(sqrt x)^2 = x + x^2/3 + 8x^3/45 + ...``), so the gradient at exactly zero error is finite
(zero). Near pi (``x > 1 - margin``) the function continues linearly with the slope it has at
``1 - margin``: gradients stay finite and non-zero up to and past pi, instead of arccos' infinite
slope or a clamp's dead zone. That band is ``theta > pi - ~2 sqrt(margin)`` (2e-3 rad for the
default 1e-6), where the value slightly underestimates theta^2 (by < 0.07 % at pi).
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


def _squared_angle_from_half_sine(x: torch.Tensor, margin: float) -> torch.Tensor:
    """theta^2 = 4 asin(sqrt(x))^2 for x = sin^2(theta/2), smooth at 0, linear beyond 1 - margin."""
    top = 1.0 - margin
    # Each branch sees only inputs where it is finite, so torch.where cannot mix in a NaN gradient.
    x_small = x.clamp(max=_TAYLOR_LIMIT)
    small = 4.0 * (x_small + x_small**2 / 3.0 + 8.0 * x_small**3 / 45.0)
    x_mid = x.clamp(min=_TAYLOR_LIMIT, max=top)
    mid = 4.0 * torch.asin(torch.sqrt(x_mid)) ** 2
    angle_top = 2.0 * math.asin(math.sqrt(top))
    slope_top = 4.0 * math.asin(math.sqrt(top)) / math.sqrt(top * margin)
    beyond = angle_top**2 + slope_top * (x.clamp(min=top) - top)
    return torch.where(x < _TAYLOR_LIMIT, small, torch.where(x <= top, mid, beyond))


def squared_geodesic(rotation_a: torch.Tensor, rotation_b: torch.Tensor, margin: float = 1e-6) -> torch.Tensor:
    """d_SO(3)(R_a, R_b)^2 in rad^2, shape (...), for (..., 3, 3) rotations (eq:diffwam_rotation_geodesic)."""
    check_trailing("rotation_a", rotation_a, (3, 3))
    if rotation_a.shape != rotation_b.shape:
        raise InvalidSizeError(f"rotation_b: expected shape {tuple(rotation_a.shape)}, got {tuple(rotation_b.shape)}")
    x = ((rotation_a - rotation_b) ** 2).sum(dim=(-2, -1)) / 8.0
    return _squared_angle_from_half_sine(x, margin)
