"""Adapters on arrays of the external models' documented output shapes."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from diffwam_exec.errors import InvalidSizeError, NotRotationError
from diffwam_exec.posehead.adapters import (
    depth_geometry_grid,
    moge_geometry_grid,
    pi3_camera_poses,
    pi3_depth_from_local_points,
    pi3_depth_from_points,
    signed_log_np,
)
from diffwam_exec.posehead.teacher import teacher_trajectory

H, W = 64, 112  # 8 x 8-pixel cells on an 8 x 14 grid
K = np.array([[80.0, 0.0, 55.5], [0.0, 80.0, 31.5], [0.0, 0.0, 1.0]])


def plane_points(depth: np.ndarray) -> np.ndarray:
    rows, cols = np.indices(depth.shape, dtype=np.float64)
    return np.stack(((cols - K[0, 2]) * depth / K[0, 0], (rows - K[1, 2]) * depth / K[1, 1], depth), axis=-1)


def moge_output(depth_value: float = 4.0):
    depth = np.full((H, W), depth_value)
    points = plane_points(depth)
    normal = np.broadcast_to([0.0, 0.0, -1.0], (H, W, 3)).copy()
    mask = np.ones((H, W), dtype=bool)
    mask[:, :8] = False  # first cell column: sky
    mask[8:16, 8:12] = False  # half of cell (1, 1)
    mask[16:24, 16:22] = False  # 6/8 of cell (2, 2) masked -> invalid at 50 %
    for array in (points, depth, normal):
        array[~mask] = np.inf
    return points, depth, normal, mask


def test_moge_grid_channels_on_a_fronto_parallel_plane() -> None:
    points, depth, normal, mask = moge_output(4.0)
    grid = moge_geometry_grid(points, depth, normal, mask)
    assert grid.shape == (8, 14, 8) and np.isfinite(grid).all()
    # Cell (3, 5): rows 24..31, cols 40..47; the median of an even count is the middle-pair mean.
    cell = points[24:32, 40:48].reshape(-1, 3)
    np.testing.assert_allclose(grid[3, 5, 0:3], signed_log_np(np.median(cell, axis=0)), rtol=1e-6)
    np.testing.assert_allclose(grid[3, 5, 0:3], signed_log_np(np.array([(43.5 - 55.5) / 20, (27.5 - 31.5) / 20, 4.0])), rtol=1e-6)
    np.testing.assert_allclose(grid[3, 5, 3:6], [0.0, 0.0, -1.0])
    assert grid[3, 5, 6] == pytest.approx(math.log(4.0))
    assert grid[3, 5, 7] == 1.0


def test_moge_masked_cells_are_invalid_and_zero() -> None:
    grid = moge_geometry_grid(*moge_output())
    assert np.all(grid[:, 0] == 0.0)  # fully masked column of cells, +inf not leaked
    assert grid[1, 1, 7] == 1.0  # exactly half valid: valid at min_valid_fraction 0.5
    assert np.all(grid[2, 2] == 0.0)  # a quarter valid: invalid
    assert int(grid[..., 7].sum()) == 8 * 14 - 8 - 1


def test_moge_bad_shapes_name_the_expected_shape() -> None:
    points, depth, normal, mask = moge_output()
    with pytest.raises(InvalidSizeError, match=r"\(64, 112, 3\) = \(H, W, 3\)"):
        moge_geometry_grid(points[..., :2], depth, normal, mask)
    with pytest.raises(InvalidSizeError, match="mask"):
        moge_geometry_grid(points, depth, normal, mask[:, :5])


def test_depth_grid_back_projects_and_finds_the_tilted_plane_normal() -> None:
    # Plane n . X = d with n = (0, -sin a, -cos a) facing the camera: depth z = -d / (n . ray).
    a = 0.4
    plane_normal = np.array([0.0, -math.sin(a), -math.cos(a)])
    rows, cols = np.indices((H, W), dtype=np.float64)
    rays = np.stack(((cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones((H, W))), axis=-1)
    depth = -5.0 / (rays @ plane_normal)
    grid = depth_geometry_grid(depth, K)
    assert grid[..., 7].all()
    np.testing.assert_allclose(grid[..., 3:6].reshape(-1, 3), np.broadcast_to(plane_normal, (112, 3)), atol=1e-9)
    cell_points = plane_points(depth)[40:48, 0:8].reshape(-1, 3)
    np.testing.assert_allclose(grid[5, 0, 0:3], signed_log_np(np.median(cell_points, axis=0)), rtol=1e-6)


def test_sparse_lidar_depth_cells_need_enough_returns() -> None:
    depth = np.zeros((H, W))
    depth[::4, ::3] = 7.0  # sparse returns on a fronto-parallel wall
    depth[0:8, 0:8] = 0.0
    depth[0, 0] = depth[0, 3] = 7.0  # two returns only: no plane
    depth[9, 9] = np.nan  # no-return markers
    grid = depth_geometry_grid(depth, K)
    assert grid[0, 0, 7] == 0.0 and np.all(grid[0, 0] == 0)
    assert grid[4, 4, 7] == 1.0
    assert grid[4, 4, 6] == pytest.approx(math.log(7.0))
    np.testing.assert_allclose(grid[4, 4, 3:6], [0.0, 0.0, -1.0], atol=1e-9)


def similarity_camera_poses(n: int = 5, seed: int = 0):
    rng = np.random.default_rng(seed)
    rotations = Rotation.random(n, random_state=seed).as_matrix()
    positions = rng.normal(size=(n, 3))
    scales = rng.uniform(0.5, 2.0, n)
    poses = np.zeros((n, 4, 4))
    poses[:, :3, :3] = scales[:, None, None] * rotations
    poses[:, :3, 3] = positions
    poses[:, 3, 3] = 1.0
    return poses, rotations, positions, scales


def test_pi3_poses_keep_the_scale_out_of_the_rotation() -> None:
    poses, rotations, positions, scales = similarity_camera_poses()
    out = pi3_camera_poses(poses)
    np.testing.assert_allclose(out.rotations, rotations, atol=1e-12)
    np.testing.assert_allclose(out.positions, positions)
    np.testing.assert_allclose(out.scales, scales, rtol=1e-12)


def test_pi3_poses_reject_reflections_shears_and_bad_shapes() -> None:
    poses, *_ = similarity_camera_poses()
    reflected = poses.copy()
    reflected[2, :3, 0] *= -1
    with pytest.raises(NotRotationError, match="reflection"):
        pi3_camera_poses(reflected)
    sheared = poses.copy()
    sheared[1, :3, :3] = sheared[1, :3, :3] @ np.diag([1.0, 1.0, 1.5])
    with pytest.raises(NotRotationError, match=r"camera_poses\[1\]"):
        pi3_camera_poses(sheared)
    with pytest.raises(InvalidSizeError, match=r"\(N, 4, 4\)"):
        pi3_camera_poses(poses[:, :3])


def test_pi3_depths_agree_in_world_units_and_calibrate_the_teacher() -> None:
    poses, rotations, positions, scales = similarity_camera_poses(4, seed=1)
    rng = np.random.default_rng(2)
    local = np.concatenate((rng.normal(size=(4, 6, 8, 2)), rng.uniform(1.0, 3.0, (4, 6, 8, 1))), axis=-1)
    world = np.einsum("nij,nhwj->nhwi", poses[:, :3, :3], local) + positions[:, None, None, :]
    pi3 = pi3_camera_poses(poses)
    from_world = pi3_depth_from_points(world, pi3)
    np.testing.assert_allclose(from_world, scales[:, None, None] * local[..., 2], rtol=1e-10)
    np.testing.assert_allclose(pi3_depth_from_local_points(local, pi3), from_world, rtol=1e-10)
    # MoGe metric depth of frame 0 = 3 m per reconstruction unit: alpha = 3, positions scale by 3.
    teacher = teacher_trajectory(pi3.rotations, pi3.positions, 3.0 * from_world[:1], from_world[:1])
    assert teacher.alpha == pytest.approx(3.0)
    expected = 3.0 * (positions[3] - positions[0]) @ rotations[0]
    np.testing.assert_allclose(teacher.positions_m[3], expected, atol=1e-10)
