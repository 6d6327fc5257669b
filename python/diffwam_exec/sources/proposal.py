"""A trajectory proposal: camera poses relative to the capture-time camera frame, with times.

``Cn_T_Ck`` for k = 0..N-1 (N = 39 for DiffWAM: the identity then T = 38 predicted poses), in the
camera frame RDF of the image captured at t_n; ``x^{C_n} = R_k x^{C_k} + p_k``. Each pose has a
time offset ``delta_s[k]`` from the capture time: 0 = delta_0 < delta_1 < ... (paper
sec:formulation), by default uniform over a 5 s horizon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffwam_exec import core
from diffwam_exec.checks import require_strictly_increasing
from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NonFiniteError

DIFFWAM_POSE_COUNT = 39
DIFFWAM_HORIZON_S = 5.0


def default_time_offsets(n_poses: int = DIFFWAM_POSE_COUNT, horizon_s: float = DIFFWAM_HORIZON_S) -> np.ndarray:
    """``delta_k = k * horizon_s / (n_poses - 1)``: uniform over the horizon, delta_0 = 0."""
    if n_poses < 2:
        raise InvalidSizeError(f"a proposal needs at least 2 poses, got {n_poses}")
    if not (np.isfinite(horizon_s) and horizon_s > 0):
        raise InvalidArgumentError(f"horizon must be a positive number of seconds, got {horizon_s}")
    return np.linspace(0.0, horizon_s, n_poses)


def check_time_offsets(delta_s: np.ndarray, n_poses: int) -> None:
    if delta_s.shape != (n_poses,):
        raise InvalidSizeError(f"delta_s: expected shape ({n_poses},), got {delta_s.shape}")
    if not np.all(np.isfinite(delta_s)):
        raise NonFiniteError(f"delta_s: NaN or Inf at index {int(np.flatnonzero(~np.isfinite(delta_s))[0])}")
    if delta_s[0] != 0.0:
        raise InvalidArgumentError(f"delta_s[0] must be 0 (the capture time), got {delta_s[0]}")
    require_strictly_increasing(delta_s, "delta_s")


@dataclass(frozen=True, eq=False)
class Proposal:
    """``poses_cn_ck`` (N, 4, 4) read-only, the first the identity; ``delta_s`` (N,) seconds."""

    poses_cn_ck: np.ndarray
    delta_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        poses = np.array(self.poses_cn_ck, dtype=np.float64, copy=True, order="C")
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or poses.shape[0] < 2:
            raise InvalidSizeError(f"poses_cn_ck: expected shape (N, 4, 4) with N >= 2, got {poses.shape}")
        core.se3_check(poses)
        first_error = float(np.max(np.abs(poses[0] - np.eye(4))))
        if first_error > core.ROTATION_TOLERANCE:
            raise InvalidArgumentError(f"poses_cn_ck[0] must be the identity (Cn_T_C0 = I); max error {first_error}")
        n = poses.shape[0]
        delta = (
            default_time_offsets(n)
            if self.delta_s is None
            else np.array(self.delta_s, dtype=np.float64, copy=True)
        )
        check_time_offsets(delta, n)
        poses.setflags(write=False)
        delta.setflags(write=False)
        object.__setattr__(self, "poses_cn_ck", poses)
        object.__setattr__(self, "delta_s", delta)

    def __len__(self) -> int:
        return self.poses_cn_ck.shape[0]

    @property
    def horizon_s(self) -> float:
        return float(self.delta_s[-1])
