"""Reconstruction-derived, scale-calibrated teacher trajectories (sec:distillation).

Given pi^3 camera poses of the completed rollout (camera-to-reconstruction frame, already
re-orthonormalised by ``adapters.pi3_camera_poses``) and, for the calibration frames, MoGe2 metric
depth and pi^3 depth in reconstruction units at the same registered pixels:

* ``teacher_scale``: ``alpha = median(D_metric / D_pi3)`` over finite pairs with
  ``0.5 < D_metric < 30`` m and ``D_pi3 > 0`` (eq:diffwam_teacher_depth_validity, eq:teacher_scale).
  No valid pair, or a non-finite or non-positive alpha, raises ``TeacherCalibrationError``: the
  sample is dropped, never silently given unit scale.
* ``align_to_first_camera``: ``R*_t = R0^T R_t``, ``p*_t = alpha R0^T (p_t - p0)``
  (eq:diffwam_teacher_alignment), i.e. ``Cn_T_Ck`` with the identity first.
* ``resample_trajectory``: temporal alignment of reconstructed frames (times in seconds from the
  first frame) onto the head's pose offsets delta_t; slerp for rotation, linear for position.

Everything here is float64 numpy: it runs offline on the data side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NotIncreasingError, OutOfRangeError
from diffwam_exec.posehead.config import TeacherConfig
from diffwam_exec.so3_numpy import check_rotations, matrix_to_quaternion, quaternion_to_matrix, slerp
from diffwam_exec.posehead.validation import check_finite, check_shape, check_trailing


class TeacherCalibrationError(InvalidArgumentError):
    """The reconstruction cannot be given a metric scale (no valid depth pair, or bad alpha)."""


@dataclass(frozen=True)
class TeacherTrajectory:
    rotations: np.ndarray
    """(N, 3, 3) ``Cn_R_Ck``, the first the identity."""
    positions_m: np.ndarray
    """(N, 3) ``p_k`` in (estimated) metres, initial camera frame RDF."""
    alpha: float
    """Reconstruction-units -> metres factor."""
    valid_pairs: int


def teacher_scale(metric_depth_m: np.ndarray, pi3_depth: np.ndarray, config: TeacherConfig | None = None) -> tuple[float, int]:
    """(alpha, number of valid pairs) from registered depth maps of the calibration frames."""
    config = config or TeacherConfig()
    metric = np.asarray(metric_depth_m, dtype=np.float64)
    reconstructed = np.asarray(pi3_depth, dtype=np.float64)
    if metric.shape != reconstructed.shape or metric.size == 0:
        raise InvalidSizeError(
            f"pi3_depth: expected the shape of metric_depth_m {metric.shape} (same frames, registered pixels), "
            f"got {reconstructed.shape}"
        )
    low, high = config.metric_depth_bounds_m
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(metric) & np.isfinite(reconstructed) & (metric > low) & (metric < high) & (reconstructed > 0)
    count = int(valid.sum())
    if count == 0:
        raise TeacherCalibrationError(
            f"no valid depth pair ({low} < D_metric < {high} m, D_pi3 > 0, both finite) among {metric.size} pixels"
        )
    with np.errstate(over="ignore", divide="ignore"):
        alpha = float(np.median(metric[valid] / reconstructed[valid]))
    if not (np.isfinite(alpha) and alpha > 0):
        raise TeacherCalibrationError(f"teacher scale alpha = {alpha} is not a finite positive number")
    return alpha, count


def invert_poses(rotations: np.ndarray, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) of ``a_T_b`` -> (R, p) of ``b_T_a``; converts world-to-camera poses to camera-to-world."""
    inverse_rotations = np.swapaxes(rotations, -1, -2)
    return inverse_rotations, -np.einsum("...ij,...j->...i", inverse_rotations, positions)


def _check_trajectory(rotations: np.ndarray, positions: np.ndarray) -> int:
    check_trailing("rotations", rotations, (3, 3))
    check_shape("rotations", rotations, (None, 3, 3), ("N", "3", "3"))
    n = rotations.shape[0]
    check_shape("positions", positions, (n, 3), ("N", "3"))
    if n < 2:
        raise InvalidSizeError(f"a trajectory needs at least 2 poses, got {n}")
    check_finite("rotations", rotations)
    check_finite("positions", positions)
    check_rotations("rotations", rotations)
    return n


def align_to_first_camera(rotations: np.ndarray, positions: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-reconstruction (R_t, p_t), t = 0..N-1 -> (R*_t, p*_t) in the first camera frame, metres."""
    rotations = np.asarray(rotations, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    _check_trajectory(rotations, positions)
    if not (np.isfinite(alpha) and alpha > 0):
        raise TeacherCalibrationError(f"alpha must be a finite positive number, got {alpha}")
    first_inverse = rotations[0].T
    aligned_rotations = first_inverse @ rotations
    aligned_positions = alpha * (positions - positions[0]) @ first_inverse.T
    aligned_rotations[0] = np.eye(3)  # exact, not I up to rounding
    aligned_positions[0] = 0.0
    return aligned_rotations, aligned_positions


def resample_trajectory(
    frame_times_s: np.ndarray, rotations: np.ndarray, positions: np.ndarray, query_times_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate poses at ``query_times_s`` (within [first, last] frame time): slerp + linear."""
    times = np.asarray(frame_times_s, dtype=np.float64)
    queries = np.asarray(query_times_s, dtype=np.float64)
    n = _check_trajectory(np.asarray(rotations, dtype=np.float64), np.asarray(positions, dtype=np.float64))
    check_shape("frame_times_s", times, (n,), ("N",))
    check_shape("query_times_s", queries, (None,), ("M",))
    check_finite("frame_times_s", times)
    check_finite("query_times_s", queries)
    if np.any(np.diff(times) <= 0):
        raise NotIncreasingError("frame_times_s must be strictly increasing")
    tolerance = 1e-9 * max(1.0, float(np.abs(times).max()))
    if queries.min() < times[0] - tolerance or queries.max() > times[-1] + tolerance:
        raise OutOfRangeError(
            f"query_times_s [{queries.min()}, {queries.max()}] s outside the reconstructed frames [{times[0]}, {times[-1]}] s"
        )
    queries = np.clip(queries, times[0], times[-1])
    right = np.clip(np.searchsorted(times, queries, side="right"), 1, n - 1)
    left = right - 1
    fraction = (queries - times[left]) / (times[right] - times[left])
    quaternions = matrix_to_quaternion(np.asarray(rotations, dtype=np.float64))
    out_rotations = quaternion_to_matrix(slerp(quaternions[left], quaternions[right], fraction))
    positions = np.asarray(positions, dtype=np.float64)
    out_positions = (1.0 - fraction)[:, None] * positions[left] + fraction[:, None] * positions[right]
    return out_rotations, out_positions


def teacher_trajectory(
    rotations: np.ndarray,
    positions: np.ndarray,
    metric_depth_m: np.ndarray,
    pi3_depth: np.ndarray,
    *,
    convention: Literal["camera_to_world", "world_to_camera"] = "camera_to_world",
    frame_times_s: np.ndarray | None = None,
    time_offsets_s: np.ndarray | None = None,
    config: TeacherConfig | None = None,
) -> TeacherTrajectory:
    """The operator T of eq:teacher_trajectory: scale calibration, frame and temporal alignment.

    Without ``frame_times_s`` the reconstructed frames are taken to be the poses themselves (one
    frame per delta_t); with it, they are resampled at ``time_offsets_s`` (seconds after frame 0).
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    if convention == "world_to_camera":
        rotations, positions = invert_poses(rotations, positions)
    elif convention != "camera_to_world":
        raise InvalidArgumentError(f"convention must be 'camera_to_world' or 'world_to_camera', got {convention!r}")
    if (frame_times_s is None) != (time_offsets_s is None):
        raise InvalidArgumentError("frame_times_s and time_offsets_s go together: give both or neither")
    alpha, count = teacher_scale(metric_depth_m, pi3_depth, config)
    if frame_times_s is not None:
        times = np.asarray(frame_times_s, dtype=np.float64)
        rotations, positions = resample_trajectory(times, rotations, positions, times[0] + np.asarray(time_offsets_s))
    aligned_rotations, aligned_positions = align_to_first_camera(rotations, positions, alpha)
    return TeacherTrajectory(rotations=aligned_rotations, positions_m=aligned_positions, alpha=alpha, valid_pairs=count)
