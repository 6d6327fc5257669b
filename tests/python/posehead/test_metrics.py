"""Benchmark metrics against hand-computed cases."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError
from diffwam_exec.posehead.metrics import Episode, evaluate, is_valid_prediction, trajectory_errors

N = 39


def straight(n: int = N) -> tuple[np.ndarray, np.ndarray]:
    positions = np.zeros((n, 3))
    positions[:, 2] = np.arange(n) * 0.1
    return positions, np.stack([np.eye(3)] * n)


def test_hand_computed_errors_with_the_initial_pose_excluded() -> None:
    reference_p, reference_r = straight()
    predicted_p = reference_p.copy()
    predicted_p[0] = [50.0, 50.0, 50.0]  # excluded
    predicted_p[1:20, 0] += 3.0  # 19 waypoints 3 m off, 19 exact
    predicted_p[38, 1] += 4.0  # the endpoint: 4 m off
    errors = trajectory_errors(predicted_p, reference_r, reference_p, reference_r)
    assert errors.fde_m == pytest.approx(4.0)
    assert errors.ade_m == pytest.approx((19 * 3.0 + 4.0) / 38)
    assert errors.rmse_m == pytest.approx(math.sqrt((19 * 9.0 + 16.0) / 38))
    assert errors.roe_deg == 0.0


def test_roe_in_degrees() -> None:
    reference_p, reference_r = straight()
    predicted_r = reference_r.copy()
    predicted_r[0] = Rotation.from_euler("y", 170, degrees=True).as_matrix()  # excluded
    predicted_r[1:] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    predicted_r[38] = Rotation.from_euler("x", 14, degrees=True).as_matrix()
    errors = trajectory_errors(reference_p, predicted_r, reference_p, reference_r)
    assert errors.roe_deg == pytest.approx((37 * 90.0 + 14.0) / 38)


def test_no_alignment_is_applied() -> None:
    reference_p, reference_r = straight()
    # A scaled copy would be perfect after scale alignment; here it must be penalised.
    errors = trajectory_errors(2.0 * reference_p, reference_r, reference_p, reference_r)
    assert errors.fde_m == pytest.approx(3.8)


def episode(family: str, environment: str, endpoint_error_m: float | None, invalid: str | None = None) -> Episode:
    reference_p, reference_r = straight()
    if endpoint_error_m is None:
        return Episode(family, environment, reference_p, reference_r, None, None)  # type: ignore[arg-type]
    predicted_p, predicted_r = reference_p.copy(), reference_r.copy()
    predicted_p[-1, 0] += endpoint_error_m
    if invalid == "nan":
        predicted_p[5, 1] = np.nan
    elif invalid == "shear":
        predicted_r[7] = np.diag([1.0, 1.0, 1.2])
    elif invalid == "short":
        predicted_p = predicted_p[:38]
    return Episode(family, environment, reference_p, reference_r, predicted_p, predicted_r)  # type: ignore[arg-type]


def test_success_thresholds_and_failures_per_family_and_overall() -> None:
    episodes = [
        episode("basic_motion", "indoor", 1.0),  # success: <= 1 m
        episode("basic_motion", "indoor", 1.01),  # failure
        episode("basic_motion", "outdoor", 2.0),  # success: <= 3 m outdoors
        episode("object_interaction", "outdoor", 3.5),  # failure
        episode("object_interaction", "outdoor", 0.0, invalid="nan"),  # invalid = failure
        episode("object_interaction", "indoor", None),  # timeout = failure
        episode("spatial_navigation", "indoor", 0.0, invalid="shear"),
        episode("spatial_navigation", "indoor", 0.0, invalid="short"),
    ]
    summary = evaluate(episodes)
    assert set(summary) == {"basic_motion", "object_interaction", "spatial_navigation", "overall"}
    basic = summary["basic_motion"]
    assert (basic.episodes, basic.valid, basic.successes) == (3, 3, 2)
    assert basic.success_rate == pytest.approx(2 / 3)
    assert basic.mean_fde_m == pytest.approx((1.0 + 1.01 + 2.0) / 3)
    obj = summary["object_interaction"]
    assert (obj.episodes, obj.valid, obj.successes, obj.mean_fde_m) == (3, 1, 0, pytest.approx(3.5))
    spatial = summary["spatial_navigation"]
    assert (spatial.valid, spatial.successes) == (0, 0) and math.isnan(spatial.mean_rmse_m)
    overall = summary["overall"]
    assert (overall.episodes, overall.valid, overall.successes) == (8, 4, 2)
    assert overall.success_rate == pytest.approx(0.25)


def test_is_valid_prediction() -> None:
    p, r = straight()
    assert is_valid_prediction(p, r, N)
    assert not is_valid_prediction(None, r, N)
    assert not is_valid_prediction(p[:, :2], r, N)
    bad = r.copy()
    bad[3] = -np.eye(3)  # det -1
    assert not is_valid_prediction(p, bad, N)


def test_bad_references_and_environments_are_errors_not_failures() -> None:
    ep = episode("basic_motion", "indoor", 0.0)
    with pytest.raises(InvalidArgumentError, match="indoor"):
        evaluate([Episode(ep.family, "space", ep.reference_positions_m, ep.reference_rotations, None, None)])  # type: ignore[arg-type]
    with pytest.raises(InvalidSizeError, match=r"\(1 \+ N, 3\)"):
        trajectory_errors(ep.predicted_positions_m, ep.predicted_rotations, ep.reference_positions_m[:, :2], ep.reference_rotations)
    with pytest.raises(InvalidArgumentError, match="no episodes"):
        evaluate([])
