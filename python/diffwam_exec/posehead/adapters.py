"""Adapters from the external models' outputs to what the pose head and the teacher consume.

All camera frames here are OpenCV's (x right, y down, z forward), which is the project's camera
frame RDF, so no axis change is needed; lengths are metres unless said otherwise.

* ``moge_geometry_grid``: MoGe-2 ``points`` (H, W, 3), ``depth`` (H, W), ``normal`` (H, W, 3),
  ``mask`` (H, W) (masked pixels hold +inf) -> the (H_g, W_g, 8) grid of ``geometry.py``.
* ``depth_geometry_grid``: a depth image from a depth camera or projected LiDAR (H, W) in metres
  (0, negative or non-finite = no return) and pinhole intrinsics (3, 3) -> the same grid.
* ``pi3_camera_poses``: pi^3 ``camera_poses`` (N, 4, 4), camera-to-world, OpenCV -> orthonormal
  rotations, positions and the similarity scale that was inside the rotation block.
* ``pi3_depth_from_points`` / ``pi3_depth_from_local_points``: pi^3 depth in reconstruction
  (world) units, the units of the positions, as the teacher's alpha requires.

Cells split the image into H_g x W_g blocks with integer edges ``floor(linspace(0, H, H_g + 1))``.
A cell is valid when it has at least ``max(min_valid_pixels, min_valid_fraction * pixels)`` valid
pixels. Cell values: per-coordinate median of the valid points (XYZ), median depth, the mean of
the valid MoGe normals (renormalised) or, for a depth sensor, the plane normal of the cell's points
by PCA (the direction of least variance), oriented towards the camera. Invalid cells are all zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NotRotationError
from diffwam_exec.posehead.config import GEOMETRY_CHANNELS
from diffwam_exec.posehead.geometry import LOG_DEPTH, NORMAL, VALIDITY, XYZ
from diffwam_exec.posehead.validation import check_finite, check_shape

DEFAULT_GRID_HW = (8, 14)


def signed_log_np(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log1p(np.abs(x))


def _cell_edges(size: int, cells: int) -> np.ndarray:
    if size < cells:
        raise InvalidSizeError(f"an image axis of {size} pixels cannot be split into {cells} cells")
    return np.floor(np.linspace(0, size, cells + 1)).astype(int)


def _orient_to_camera(normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Flip ``normal`` so that it points from the surface towards the camera centre."""
    return -normal if float(normal @ point) > 0 else normal


def _pca_normal(points: np.ndarray) -> np.ndarray | None:
    """Unit plane normal of (n, 3) points, or None if they do not span a plane."""
    if points.shape[0] < 3:
        return None
    centred = points - points.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    if singular.shape[0] < 2 or singular[1] <= 1e-9 * max(singular[0], 1e-300):
        return None
    return _orient_to_camera(vt[-1], points.mean(axis=0))


def _grid_from_pixels(
    points: np.ndarray,
    depth: np.ndarray,
    valid: np.ndarray,
    normals: np.ndarray | None,
    grid_hw: tuple[int, int],
    min_valid_fraction: float,
    min_valid_pixels: int,
) -> np.ndarray:
    if not 0.0 <= min_valid_fraction <= 1.0 or min_valid_pixels < 1:
        raise InvalidArgumentError("min_valid_fraction must be in [0, 1] and min_valid_pixels >= 1")
    height, width = depth.shape
    row_edges, col_edges = _cell_edges(height, grid_hw[0]), _cell_edges(width, grid_hw[1])
    grid = np.zeros((*grid_hw, GEOMETRY_CHANNELS), dtype=np.float32)
    for i in range(grid_hw[0]):
        for j in range(grid_hw[1]):
            rows = slice(row_edges[i], row_edges[i + 1])
            cols = slice(col_edges[j], col_edges[j + 1])
            cell_valid = valid[rows, cols]
            needed = max(min_valid_pixels, min_valid_fraction * cell_valid.size)
            if cell_valid.sum() < needed:
                continue
            cell_points = points[rows, cols][cell_valid]
            if normals is None:
                normal = _pca_normal(cell_points)
                if normal is None:  # too few or collinear returns: no usable surface
                    continue
            else:
                mean_normal = normals[rows, cols][cell_valid].mean(axis=0)
                length = np.linalg.norm(mean_normal)
                if not length > 1e-9:
                    continue
                normal = mean_normal / length
            grid[i, j, XYZ] = signed_log_np(np.median(cell_points, axis=0))
            grid[i, j, NORMAL] = normal
            grid[i, j, LOG_DEPTH] = np.log(np.median(depth[rows, cols][cell_valid]))
            grid[i, j, VALIDITY] = 1.0
    return grid


def moge_geometry_grid(
    points: np.ndarray,
    depth: np.ndarray,
    normal: np.ndarray,
    mask: np.ndarray,
    grid_hw: tuple[int, int] = DEFAULT_GRID_HW,
    min_valid_fraction: float = 0.5,
) -> np.ndarray:
    """MoGe-2 output (camera frame, metres) -> (H_g, W_g, 8) float32 geometry grid."""
    depth = np.asarray(depth, dtype=np.float64)
    check_shape("depth", depth, (None, None), ("H", "W"))
    height, width = depth.shape
    points = np.asarray(points, dtype=np.float64)
    normal = np.asarray(normal, dtype=np.float64)
    mask = np.asarray(mask)
    check_shape("points", points, (height, width, 3), ("H", "W", "3"))
    check_shape("normal", normal, (height, width, 3), ("H", "W", "3"))
    check_shape("mask", mask, (height, width), ("H", "W"))
    with np.errstate(invalid="ignore"):
        valid = (
            mask.astype(bool)
            & np.isfinite(depth)
            & (depth > 0)
            & np.all(np.isfinite(points), axis=-1)
            & np.all(np.isfinite(normal), axis=-1)
        )
    return _grid_from_pixels(points, depth, valid, normal, grid_hw, min_valid_fraction, min_valid_pixels=1)


def depth_geometry_grid(
    depth_m: np.ndarray,
    intrinsics: np.ndarray,
    grid_hw: tuple[int, int] = DEFAULT_GRID_HW,
    min_valid_fraction: float = 0.0,
    min_valid_pixels: int = 3,
) -> np.ndarray:
    """Depth image (z along the optical axis, metres; <= 0 or non-finite = missing) -> grid.

    Pixel (u, v) = (column, row) has its centre at (u, v) (OpenCV), ``X = (u - cx) z / fx``,
    ``Y = (v - cy) z / fy``, ``Z = z``.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    check_shape("depth_m", depth, (None, None), ("H", "W"))
    intrinsics = np.asarray(intrinsics, dtype=np.float64)
    check_shape("intrinsics", intrinsics, (3, 3), ("3", "3"))
    check_finite("intrinsics", intrinsics)
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    if not (fx > 0 and fy > 0):
        raise InvalidArgumentError(f"intrinsics: focal lengths must be positive, got fx={fx}, fy={fy}")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
    z = np.where(valid, depth, 0.0)
    rows, cols = np.indices(depth.shape, dtype=np.float64)
    points = np.stack(((cols - cx) * z / fx, (rows - cy) * z / fy, z), axis=-1)
    return _grid_from_pixels(points, z, valid, None, grid_hw, min_valid_fraction, min_valid_pixels)


@dataclass(frozen=True)
class Pi3Poses:
    """pi^3 cameras as camera-to-reconstruction-frame poses, reconstruction units."""

    rotations: np.ndarray
    """(N, 3, 3) orthonormal, det +1."""
    positions: np.ndarray
    """(N, 3) camera centres in the reconstruction frame."""
    scales: np.ndarray
    """(N,) similarity scale found in each rotation block (1 for a rigid pose)."""


def pi3_camera_poses(camera_poses: np.ndarray, isotropy_tolerance: float = 1e-3) -> Pi3Poses:
    """(N, 4, 4) camera-to-world OpenCV poses, possibly ``[s R | t]`` -> ``Pi3Poses``.

    The rotation is the nearest rotation to the 3x3 block (SVD polar factor); the scale, the mean
    singular value, is kept out of R. A reflection, a non-isotropic block (singular values differing
    by more than ``isotropy_tolerance`` relative), or a bad last row is an error.
    """
    poses = np.asarray(camera_poses, dtype=np.float64)
    check_shape("camera_poses", poses, (None, 4, 4), ("N", "4", "4"))
    check_finite("camera_poses", poses)
    if not np.allclose(poses[:, 3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InvalidArgumentError("camera_poses: the last row of every pose must be (0, 0, 0, 1)")
    blocks = poses[:, :3, :3]
    u, singular, vt = np.linalg.svd(blocks)
    if np.any(np.linalg.det(u @ vt) < 0):
        raise NotRotationError("camera_poses: a rotation block is a reflection (det < 0)")
    scales = singular.mean(axis=-1)
    if not np.all(scales > 0):
        raise NotRotationError("camera_poses: a rotation block is singular")
    spread = (singular.max(axis=-1) - singular.min(axis=-1)) / scales
    if np.any(spread > isotropy_tolerance):
        index = int(np.argmax(spread))
        raise NotRotationError(
            f"camera_poses[{index}]: the rotation block is not a scaled rotation (singular values {singular[index]})"
        )
    return Pi3Poses(rotations=u @ vt, positions=poses[:, :3, 3].copy(), scales=scales)


def pi3_depth_from_points(points: np.ndarray, poses: Pi3Poses) -> np.ndarray:
    """pi^3 world ``points`` (N, H, W, 3) -> depth (N, H, W) along each camera's z, world units."""
    points = np.asarray(points, dtype=np.float64)
    n = poses.rotations.shape[0]
    check_shape("points", points, (n, None, None, 3), ("N", "H", "W", "3"))
    relative = points - poses.positions[:, None, None, :]
    # z-row of R^T is R's third column: depth = R[:, :, 2] . (X - p)
    return np.einsum("nk,nhwk->nhw", poses.rotations[:, :, 2], relative)


def pi3_depth_from_local_points(local_points: np.ndarray, poses: Pi3Poses) -> np.ndarray:
    """pi^3 ``local_points`` (N, H, W, 3) in each camera frame -> depth (N, H, W) in world units.

    Local points are in camera units; ``X_world = s R x_local + p``, so world-unit depth = s z_local.
    """
    local_points = np.asarray(local_points, dtype=np.float64)
    n = poses.scales.shape[0]
    check_shape("local_points", local_points, (n, None, None, 3), ("N", "H", "W", "3"))
    return poses.scales[:, None, None] * local_points[..., 2]
