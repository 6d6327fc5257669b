"""Teacher scale, alignment and temporal resampling against hand cases and scipy."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from diffwam_exec.errors import InvalidSizeError, NotRotationError, OutOfRangeError
from diffwam_exec.posehead.teacher import (
    TeacherCalibrationError,
    align_to_first_camera,
    invert_poses,
    resample_trajectory,
    teacher_scale,
    teacher_trajectory,
)


def test_alpha_is_the_median_ratio_over_valid_pairs_only() -> None:
    metric = np.array([2.0, 4.0, 6.0, 0.4, 31.0, np.nan, 3.0, 5.0])
    pi3 = np.array([1.0, 1.0, 2.0, 0.1, 1.0, 1.0, 0.0, np.inf])
    # valid: (2,1) -> 2, (4,1) -> 4, (6,2) -> 3. 0.4 m and 31 m out of range, NaN, D_pi3 = 0, inf excluded.
    alpha, count = teacher_scale(metric, pi3)
    assert (alpha, count) == (3.0, 3)


def test_alpha_even_count_is_the_mean_of_the_middle_pair() -> None:
    alpha, count = teacher_scale(np.array([[2.0, 4.0], [6.0, 8.0]]), np.ones((2, 2)))
    assert (alpha, count) == (5.0, 4)


def test_no_valid_pair_is_rejected() -> None:
    with pytest.raises(TeacherCalibrationError, match="no valid depth pair"):
        teacher_scale(np.array([0.2, 40.0, np.nan]), np.array([1.0, 1.0, 1.0]))
    with pytest.raises(TeacherCalibrationError):
        teacher_scale(np.array([2.0, 3.0]), np.array([-1.0, 0.0]))


def test_non_finite_alpha_is_rejected() -> None:
    # D_pi3 > 0 but so small that the ratio overflows to inf.
    with pytest.raises(TeacherCalibrationError, match="not a finite positive"):
        teacher_scale(np.array([2.0]), np.array([1e-320]))
    with pytest.raises(TeacherCalibrationError):
        align_to_first_camera(np.stack([np.eye(3)] * 2), np.zeros((2, 3)), math.nan)


def test_mismatched_depth_shapes_are_rejected() -> None:
    with pytest.raises(InvalidSizeError, match="registered"):
        teacher_scale(np.ones((2, 3)), np.ones((3, 2)))


def make_world(seed: int = 0, n: int = 39):
    """A true metric trajectory in camera-0 frame and its pi^3 image in an arbitrary world frame."""
    rng = np.random.default_rng(seed)
    true_rotations = Rotation.from_rotvec(rng.normal(scale=0.3, size=(n, 3))).as_matrix()
    true_rotations[0] = np.eye(3)
    true_positions = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    true_positions -= true_positions[0]
    world_rotation = Rotation.from_rotvec([0.4, -1.1, 2.0]).as_matrix()
    world_offset = np.array([3.0, -7.0, 1.5])
    units_per_metre = 0.25  # pi^3 reconstructs up to scale
    recon_rotations = world_rotation @ true_rotations
    recon_positions = units_per_metre * true_positions @ world_rotation.T + world_offset
    return true_rotations, true_positions, recon_rotations, recon_positions, units_per_metre


def test_alignment_recovers_the_first_camera_trajectory() -> None:
    true_r, true_p, recon_r, recon_p, units = make_world()
    rotations, positions = align_to_first_camera(recon_r, recon_p, alpha=1.0 / units)
    np.testing.assert_allclose(rotations, true_r, atol=1e-12)
    np.testing.assert_allclose(positions, true_p, atol=1e-10)
    assert np.array_equal(rotations[0], np.eye(3)) and np.array_equal(positions[0], np.zeros(3))


def test_hand_case_alignment() -> None:
    # Camera 0 at world (1, 0, 0) yawed 90 deg about world z; camera 1 one unit further along world x.
    rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    rotations, positions = align_to_first_camera(np.stack([rz, rz]), np.array([[1.0, 0, 0], [2.0, 0, 0]]), alpha=2.0)
    # In camera 0, world +x is R0^T (1,0,0) = (0,-1,0); scaled by alpha = 2.
    np.testing.assert_allclose(positions[1], [0.0, -2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rotations[1], np.eye(3), atol=1e-12)


def test_teacher_trajectory_end_to_end_with_inverse_convention() -> None:
    true_r, true_p, recon_r, recon_p, units = make_world(1)
    metric = np.full((1, 4, 5), 6.0)
    pi3 = metric * units
    forward = teacher_trajectory(recon_r, recon_p, metric, pi3)
    assert forward.alpha == pytest.approx(1.0 / units) and forward.valid_pairs == 20
    np.testing.assert_allclose(forward.positions_m, true_p, atol=1e-10)
    w2c_r, w2c_p = invert_poses(recon_r, recon_p)
    inverse = teacher_trajectory(w2c_r, w2c_p, metric, pi3, convention="world_to_camera")
    np.testing.assert_allclose(inverse.positions_m, true_p, atol=1e-10)
    np.testing.assert_allclose(inverse.rotations, true_r, atol=1e-12)


def test_teacher_trajectory_rejects_a_failed_calibration() -> None:
    _, _, recon_r, recon_p, _ = make_world()
    with pytest.raises(TeacherCalibrationError):
        teacher_trajectory(recon_r, recon_p, np.full((2, 2), 50.0), np.ones((2, 2)))


def test_non_rotation_is_rejected() -> None:
    bad = np.stack([np.eye(3), np.diag([1.0, 1.0, -1.0])])
    with pytest.raises(NotRotationError):
        align_to_first_camera(bad, np.zeros((2, 3)), 1.0)


def test_resampling_matches_scipy_slerp_and_linear_interpolation() -> None:
    rng = np.random.default_rng(3)
    times = np.sort(rng.uniform(0, 6, 20))
    times[0] = 0.0
    key_rotations = Rotation.from_rotvec(rng.normal(scale=0.8, size=(20, 3)))
    positions = rng.normal(size=(20, 3))
    queries = np.linspace(0.0, times[-1], 39)
    rotations, resampled = resample_trajectory(times, key_rotations.as_matrix(), positions, queries)
    expected_r = Slerp(times, key_rotations)(queries).as_matrix()
    np.testing.assert_allclose(rotations, expected_r, atol=1e-9)
    for axis in range(3):
        np.testing.assert_allclose(resampled[:, axis], np.interp(queries, times, positions[:, axis]), atol=1e-12)


def test_resampling_outside_the_frames_is_rejected() -> None:
    times = np.array([0.0, 1.0, 2.0])
    with pytest.raises(OutOfRangeError):
        resample_trajectory(times, np.stack([np.eye(3)] * 3), np.zeros((3, 3)), np.array([0.0, 2.5]))


def test_teacher_trajectory_resamples_at_the_pose_offsets() -> None:
    # 61 frames at 12 fps of a straight 1 unit/s flight along camera z; delta = uniform over 5 s.
    frame_times = np.arange(61) / 12.0
    recon_p = np.stack([np.zeros(61), np.zeros(61), frame_times], axis=1)
    recon_r = np.stack([np.eye(3)] * 61)
    offsets = np.linspace(0, 5.0, 39)
    out = teacher_trajectory(recon_r, recon_p, np.full(3, 4.0), np.full(3, 2.0), frame_times_s=frame_times, time_offsets_s=offsets)
    np.testing.assert_allclose(out.positions_m[:, 2], 2.0 * offsets, atol=1e-12)
