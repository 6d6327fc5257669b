"""float64 numpy rotation helpers outside the core (the pose head's data side, the simulated
vehicle's attitude): checks, geodesic angle exactly as the paper writes it, matrix <-> quaternion
and quaternion slerp for temporal resampling. Quaternions are (w, x, y, z), unit norm, ``w >= 0``
where it matters.
"""

from __future__ import annotations

import numpy as np

from diffwam_exec.checks import ROTATION_TOLERANCE
from diffwam_exec.errors import NotRotationError


def rotation_error(rotations: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (...) max |R^T R - I| entry, +inf where det(R) <= 0."""
    gram = np.einsum("...ji,...jk->...ik", rotations, rotations)
    error = np.max(np.abs(gram - np.eye(3)), axis=(-2, -1))
    return np.where(np.linalg.det(rotations) > 0, error, np.inf)


def check_rotations(name: str, rotations: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> None:
    error = rotation_error(rotations)
    if not np.all(error <= tolerance):
        index = int(np.flatnonzero(~(error <= tolerance))[0])
        raise NotRotationError(f"{name}[{index}] is not a rotation (|R^T R - I| = {error.flat[index]:.3g} or det <= 0)")


def geodesic_angle(rotation_a: np.ndarray, rotation_b: np.ndarray) -> np.ndarray:
    """eq:orientation_error's ``arccos(clip((tr(R_a^T R_b) - 1)/2, -1, 1))`` in radians."""
    trace = np.einsum("...ji,...ji->...", rotation_a, rotation_b)
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def matrix_to_quaternion(rotations: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) by the largest-pivot (Shepperd) method, sign fixed to w >= 0."""
    m = rotations
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    candidates = np.stack(
        (
            np.stack((1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1),
            np.stack((m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]), -1),
            np.stack((m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]), -1),
            np.stack((m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]), -1),
        ),
        axis=-2,
    )
    pivots = np.stack((trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]), axis=-1)
    best = np.take_along_axis(candidates, np.argmax(pivots, axis=-1)[..., None, None], axis=-2)[..., 0, :]
    quaternion = best / np.linalg.norm(best, axis=-1, keepdims=True)
    return np.where(quaternion[..., :1] < 0, -quaternion, quaternion)


def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(quaternion / np.linalg.norm(quaternion, axis=-1, keepdims=True), -1, 0)
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1),
        ),
        axis=-2,
    )


def slerp(quaternion_a: np.ndarray, quaternion_b: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """Shortest-arc spherical interpolation, (..., 4) x (..., 4) x (...) -> (..., 4)."""
    dot = np.sum(quaternion_a * quaternion_b, axis=-1)
    quaternion_b = np.where(dot[..., None] < 0, -quaternion_b, quaternion_b)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    angle = np.arccos(dot)
    sin_angle = np.sin(angle)
    near = sin_angle < 1e-9  # identical orientations: linear interpolation is exact to rounding
    safe = np.where(near, 1.0, sin_angle)
    weight_a = np.where(near, 1.0 - fraction, np.sin((1.0 - fraction) * angle) / safe)
    weight_b = np.where(near, fraction, np.sin(fraction * angle) / safe)
    result = weight_a[..., None] * quaternion_a + weight_b[..., None] * quaternion_b
    return result / np.linalg.norm(result, axis=-1, keepdims=True)
