"""Benchmark metrics exactly as sec:exp_setup defines them (eq:fde, eq:trajectory_error,
eq:orientation_error), float64 numpy.

Trajectories are 39-pose proposals (positions (N+1, 3) metres, rotations (N+1, 3, 3)) in the
initial camera frame; index 0 is the shared initial pose and is excluded, so the N = 38 temporally
aligned waypoints are indices 1..38. No rigid or scale alignment is applied.

* ``FDE = |P_hat_N - P*_N|``; ``RMSE = sqrt(mean_n |P_hat_n - P*_n|^2)``; ``ADE = mean_n |...|``.
* ``RoE = (180 / (pi N)) sum_n arccos(clip((tr(R*_n^T R_hat_n) - 1)/2, -1, 1))`` degrees.
* Endpoint success: FDE <= 1 m indoors, <= 3 m outdoors. A missing (timeout) or invalid prediction
  (wrong shape, non-finite, or a rotation off SO(3) by more than 1e-3) is a failure.
* Aggregation per task family and overall: success rate over all episodes; the error means over
  the episodes with a valid prediction (the paper does not say how invalid ones enter the means;
  their count is reported beside them instead).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.so3_numpy import check_rotations, geodesic_angle, rotation_error
from diffwam_exec.posehead.validation import check_finite, check_shape

SUCCESS_RADIUS_M = {"indoor": 1.0, "outdoor": 3.0}
PREDICTION_ROTATION_TOLERANCE = 1e-3
OVERALL = "overall"

Environment = Literal["indoor", "outdoor"]


@dataclass(frozen=True)
class TrajectoryErrors:
    fde_m: float
    rmse_m: float
    ade_m: float
    roe_deg: float


def trajectory_errors(
    predicted_positions_m: np.ndarray,
    predicted_rotations: np.ndarray,
    reference_positions_m: np.ndarray,
    reference_rotations: np.ndarray,
) -> TrajectoryErrors:
    """Errors of one episode; both trajectories (N+1, ...) with the shared initial pose first."""
    reference_positions_m = np.asarray(reference_positions_m, dtype=np.float64)
    check_shape("reference_positions_m", reference_positions_m, (None, 3), ("1 + N", "3"))
    n = reference_positions_m.shape[0]
    if n < 2:
        raise InvalidArgumentError("a trajectory needs the initial pose and at least one waypoint")
    for name, value, shape, names in (
        ("predicted_positions_m", predicted_positions_m, (n, 3), ("1 + N", "3")),
        ("predicted_rotations", predicted_rotations, (n, 3, 3), ("1 + N", "3", "3")),
        ("reference_rotations", reference_rotations, (n, 3, 3), ("1 + N", "3", "3")),
    ):
        check_shape(name, np.asarray(value), shape, names)
    displacement = np.linalg.norm(np.asarray(predicted_positions_m, np.float64)[1:] - reference_positions_m[1:], axis=-1)
    angles = geodesic_angle(np.asarray(reference_rotations, np.float64)[1:], np.asarray(predicted_rotations, np.float64)[1:])
    return TrajectoryErrors(
        fde_m=float(displacement[-1]),
        rmse_m=float(np.sqrt(np.mean(displacement**2))),
        ade_m=float(np.mean(displacement)),
        roe_deg=float(np.degrees(np.mean(angles))),
    )


def is_valid_prediction(positions_m: np.ndarray | None, rotations: np.ndarray | None, n_poses: int) -> bool:
    """False for a missing prediction, a wrong shape, a non-finite value, or a non-rotation."""
    if positions_m is None or rotations is None:
        return False
    positions_m, rotations = np.asarray(positions_m), np.asarray(rotations)
    if positions_m.shape != (n_poses, 3) or rotations.shape != (n_poses, 3, 3):
        return False
    if not (np.all(np.isfinite(positions_m)) and np.all(np.isfinite(rotations))):
        return False
    return bool(np.all(rotation_error(rotations.astype(np.float64)) <= PREDICTION_ROTATION_TOLERANCE))


@dataclass(frozen=True)
class Episode:
    family: str
    environment: Environment
    reference_positions_m: np.ndarray
    reference_rotations: np.ndarray
    predicted_positions_m: np.ndarray | None
    """None: no prediction (timeout or failure upstream)."""
    predicted_rotations: np.ndarray | None


@dataclass(frozen=True)
class EpisodeResult:
    family: str
    valid: bool
    success: bool
    errors: TrajectoryErrors | None


@dataclass(frozen=True)
class Summary:
    episodes: int
    valid: int
    successes: int
    success_rate: float
    """Fraction in [0, 1] of all episodes (invalid ones count as failures)."""
    mean_fde_m: float
    mean_rmse_m: float
    mean_ade_m: float
    mean_roe_deg: float
    """Error means over valid episodes; NaN when there is none."""


def score_episode(episode: Episode) -> EpisodeResult:
    if episode.environment not in SUCCESS_RADIUS_M:
        raise InvalidArgumentError(f"environment must be 'indoor' or 'outdoor', got {episode.environment!r}")
    reference_positions = np.asarray(episode.reference_positions_m, dtype=np.float64)
    reference_rotations = np.asarray(episode.reference_rotations, dtype=np.float64)
    check_shape("reference_positions_m", reference_positions, (None, 3), ("1 + N", "3"))
    check_shape("reference_rotations", reference_rotations, (reference_positions.shape[0], 3, 3), ("1 + N", "3", "3"))
    check_finite("reference_positions_m", reference_positions)
    check_rotations("reference_rotations", reference_rotations, PREDICTION_ROTATION_TOLERANCE)
    if not is_valid_prediction(episode.predicted_positions_m, episode.predicted_rotations, reference_positions.shape[0]):
        return EpisodeResult(family=episode.family, valid=False, success=False, errors=None)
    errors = trajectory_errors(
        episode.predicted_positions_m, episode.predicted_rotations, reference_positions, reference_rotations  # type: ignore[arg-type]
    )
    success = errors.fde_m <= SUCCESS_RADIUS_M[episode.environment]
    return EpisodeResult(family=episode.family, valid=True, success=success, errors=errors)


def _summarise(results: list[EpisodeResult]) -> Summary:
    scored = [r.errors for r in results if r.errors is not None]

    def mean(field: str) -> float:
        return float(np.mean([getattr(e, field) for e in scored])) if scored else math.nan

    successes = sum(r.success for r in results)
    return Summary(
        episodes=len(results),
        valid=len(scored),
        successes=successes,
        success_rate=successes / len(results),
        mean_fde_m=mean("fde_m"),
        mean_rmse_m=mean("rmse_m"),
        mean_ade_m=mean("ade_m"),
        mean_roe_deg=mean("roe_deg"),
    )


def evaluate(episodes: Iterable[Episode]) -> dict[str, Summary]:
    """{family: Summary, ..., "overall": Summary}."""
    results = [score_episode(e) for e in episodes]
    if not results:
        raise InvalidArgumentError("evaluate: no episodes")
    families = sorted({r.family for r in results})
    if OVERALL in families:
        raise InvalidArgumentError(f"{OVERALL!r} is reserved for the aggregate, not a task family")
    summary = {family: _summarise([r for r in results if r.family == family]) for family in families}
    summary[OVERALL] = _summarise(results)
    return summary
