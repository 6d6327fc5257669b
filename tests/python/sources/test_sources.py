"""Proposal sources: scripted maneuvers checked by their geometry (not by their formulas), latency
quantiles and rates, critical paths, determinism, recordings and bad inputs.

Conventions under test (camera RDF: x right, y down, z forward; seen from above, x right and z up
the page, so x1 z2 - z1 x2 > 0 is counter-clockwise):
- yaw right = positive rotation about camera y: the optical axis turns towards +x;
- "direction" names where the vehicle goes in the capture image; an orbit "left" starts moving
  left with the target kept in view, which is clockwise seen from above;
- "pass on the left": the vehicle goes by the object's left, the object is on the vehicle's right.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from diffwam_exec import Proposal

from diffwam_exec.scheduling import latency
from diffwam_exec.errors import (
    EmptyError,
    InvalidArgumentError,
    InvalidSizeError,
    NonFiniteError,
    NotRotationError,
)
from diffwam_exec.sources import (
    MANEUVERS,
    ORBIT_RADIUS_SETTLE_S,
    PASS_WIDTH_M,
    SOURCE_STAGES,
    Condition,
    Imperfections,
    LatencyDistribution,
    ProposalResult,
    ProposalSource,
    RecordedSource,
    ScriptedSource,
    maneuver_poses,
    save_recording,
)

HORIZON_S = 5.0

EXAMPLES = {
    "forward": {"speed_m_s": 2.0},
    "lateral": {"direction": "left"},
    "ascend": {"speed_m_s": 0.5},
    "descend": {"speed_m_s": 0.5},
    "rotate_in_place": {"direction": "right"},
    "forward_turn": {"direction": "left", "radius_m": 4.0},
    "orbit": {"direction": "left", "target_c": (1.0, 0.5, 4.0)},
    "half_orbit": {"direction": "right", "radius_m": 3.0},
    "s_shape": {"direction": "right", "amplitude_m": 1.5},
    "pass_object": {"side": "left", "target_c": (0.5, 0.0, 4.0)},
    "approach": {"target_c": (1.0, 0.5, 6.0)},
    "land": {"target_c": (0.5, 1.0, 1.5), "descent_speed_m_s": 1.0},
}


def poses_of(maneuver: str, delta_s=None, **params) -> np.ndarray:
    return maneuver_poses(maneuver, params, delta_s)


def positions(poses: np.ndarray) -> np.ndarray:
    return poses[:, :3, 3]


def optical_axes(poses: np.ndarray) -> np.ndarray:
    """(N, 3) camera z axis of each C_k in C_0."""
    return poses[:, :3, 2]


def ccw_from_above(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x_a z_b - z_a x_b: > 0 when b is counter-clockwise of a seen from above."""
    return a[..., 0] * b[..., 2] - a[..., 2] * b[..., 0]


def horizontal(v: np.ndarray) -> np.ndarray:
    return np.asarray(v)[..., [0, 2]]


# ---------------------------------------------------------------------------------------------
# Every maneuver


def test_every_maneuver_has_an_example():
    assert set(EXAMPLES) == set(MANEUVERS)


@pytest.mark.parametrize("maneuver", sorted(EXAMPLES))
def test_maneuver_is_a_valid_proposal_with_proper_level_rotations(maneuver):
    poses = poses_of(maneuver, **EXAMPLES[maneuver])
    assert poses.shape == (39, 4, 4)
    np.testing.assert_array_equal(poses[0], np.eye(4))
    R = poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # A level camera: its y axis stays the capture camera's down.
    np.testing.assert_allclose(R[:, :, 1], np.broadcast_to([0.0, 1.0, 0.0], (39, 3)), atol=1e-12)
    np.testing.assert_array_equal(poses[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (39, 4)))
    Proposal(poses)  # the core's own checks


@pytest.mark.parametrize("maneuver", ["s_shape", "forward_turn"])
def test_heading_follows_the_path(maneuver):
    delta = np.linspace(0.0, HORIZON_S, 2001)
    poses = poses_of(maneuver, delta, **EXAMPLES[maneuver])
    velocity = np.gradient(positions(poses), delta, axis=0)
    direction = velocity / np.linalg.norm(velocity, axis=1, keepdims=True)
    np.testing.assert_allclose(direction[1:-1], optical_axes(poses)[1:-1], atol=2e-4)


def test_a_pass_sidesteps_with_the_heading_kept():
    poses = poses_of("pass_object", **EXAMPLES["pass_object"])
    assert np.ptp(positions(poses)[:, 0]) > 0.5  # it does move sideways
    np.testing.assert_allclose(poses[:, :3, :3], np.broadcast_to(np.eye(3), (39, 3, 3)), atol=0.0)


# ---------------------------------------------------------------------------------------------
# Straight lines and rotation


def test_forward_ends_at_speed_times_horizon():
    p = positions(poses_of("forward", speed_m_s=2.0))
    np.testing.assert_allclose(p[-1], [0.0, 0.0, 10.0], atol=1e-12)
    np.testing.assert_allclose(np.diff(p[:, 2]), 10.0 / 38)


@pytest.mark.parametrize("direction, sign", [("left", -1.0), ("right", 1.0)])
def test_lateral_moves_along_camera_x(direction, sign):
    p = positions(poses_of("lateral", direction=direction, speed_m_s=0.8))
    np.testing.assert_allclose(p[-1], [sign * 4.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("maneuver, sign", [("ascend", -1.0), ("descend", 1.0)])
def test_ascend_moves_along_minus_camera_y(maneuver, sign):
    p = positions(poses_of(maneuver, speed_m_s=0.5))
    np.testing.assert_allclose(p[:, [0, 2]], 0.0, atol=1e-12)
    np.testing.assert_allclose(p[-1, 1], sign * 2.5, atol=1e-12)
    assert np.all(sign * np.diff(p[:, 1]) > 0.0)


def test_distance_limited_ascend_stops_at_the_height():
    p = positions(poses_of("ascend", speed_m_s=1.0, distance_m=2.0))
    np.testing.assert_allclose(p[-1], [0.0, -2.0, 0.0], atol=1e-12)
    assert np.all(np.diff(p[:, 1]) <= 1e-15) and p[:, 1].min() >= -2.0 - 1e-12


@pytest.mark.parametrize("direction, sign", [("left", -1.0), ("right", 1.0)])
def test_rotate_in_place_turns_without_moving(direction, sign):
    poses = poses_of("rotate_in_place", direction=direction, yaw_rate_rad_s=0.4, angle_rad=1.5)
    np.testing.assert_allclose(positions(poses), 0.0, atol=1e-15)
    axes = optical_axes(poses)
    assert np.all(sign * axes[1:, 0] > 0.0)  # right turns the view towards +x
    turned = np.arccos(np.clip(axes[:, 2], -1.0, 1.0))
    np.testing.assert_allclose(turned[-1], 1.5, atol=1e-12)  # stops at angle_rad before 0.4 * 5 = 2
    np.testing.assert_allclose(turned[1], 0.4 * HORIZON_S / 38, atol=1e-12)


@pytest.mark.parametrize("direction, sign", [("left", -1.0), ("right", 1.0)])
def test_forward_turn_is_an_arc_about_a_side_centre(direction, sign):
    poses = poses_of("forward_turn", direction=direction, radius_m=4.0, speed_m_s=1.5)
    p = positions(poses)
    centre = np.array([sign * 4.0, 0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(p - centre, axis=1), 4.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ni,ni->n", optical_axes(poses), p - centre), 0.0, atol=1e-12)
    assert np.all(sign * p[1:, 0] > 0.0)
    swept = math.atan2(np.linalg.norm(np.cross(-centre, p[-1] - centre)), np.dot(-centre, p[-1] - centre))
    np.testing.assert_allclose(swept * 4.0, 1.5 * HORIZON_S, atol=1e-9)  # arc length = speed x time


# ---------------------------------------------------------------------------------------------
# Orbits


@pytest.mark.parametrize("direction", ["left", "right"])
def test_orbit_keeps_the_radius_and_faces_a_centred_target(direction):
    target = np.array([0.0, 0.0, 5.0])
    poses = poses_of("orbit", direction=direction, target_c=tuple(target), speed_m_s=1.2)
    p = positions(poses)
    np.testing.assert_allclose(np.linalg.norm(p - target, axis=1), 5.0, atol=1e-9)
    to_target = (target - p) / np.linalg.norm(target - p, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ni,ni->n", optical_axes(poses), to_target), 1.0, atol=1e-9)
    # Arc length between poses = tangential speed x time step.
    chord = np.linalg.norm(np.diff(p, axis=0), axis=1)
    np.testing.assert_allclose(2.0 * 5.0 * np.arcsin(chord / (2.0 * 5.0)), 1.2 * HORIZON_S / 38, atol=1e-9)


def test_orbit_left_and_right_turn_opposite_ways():
    target = np.array([0.0, 0.0, 5.0])
    left = poses_of("orbit", direction="left", target_c=tuple(target))
    right = poses_of("orbit", direction="right", target_c=tuple(target))
    rel_left, rel_right = positions(left) - target, positions(right) - target
    turn_left = ccw_from_above(rel_left[:-1], rel_left[1:])
    turn_right = ccw_from_above(rel_right[:-1], rel_right[1:])
    assert np.all(turn_left < 0.0) and np.all(turn_right > 0.0)  # left: clockwise from above
    assert positions(left)[1, 0] < 0.0 < positions(right)[1, 0]  # left starts moving left in the image
    assert optical_axes(left)[1, 0] > 0.0 > optical_axes(right)[1, 0]  # ...so the heading turns right
    mirror = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(positions(right), positions(left) @ mirror, atol=1e-12)


def test_orbit_keeps_an_off_centre_elevated_target_fixed_in_the_image():
    target = np.array([1.5, -2.0, 4.0])  # right of centre and 2 m above the camera
    poses = poses_of("orbit", direction="right", target_c=tuple(target), angular_speed_rad_s=0.3)
    p = positions(poses)
    in_camera = np.einsum("nji,nj->ni", poses[:, :3, :3], target - p)  # R_k^T (target - p_k)
    np.testing.assert_allclose(in_camera, np.broadcast_to(target, in_camera.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(horizontal(p - target), axis=1), math.hypot(1.5, 4.0), atol=1e-9)
    np.testing.assert_allclose(p[:, 1], 0.0, atol=1e-15)  # at the capture height
    rel = horizontal(p - target)
    swept = math.atan2(rel[0, 0] * rel[-1, 1] - rel[0, 1] * rel[-1, 0], rel[0] @ rel[-1])
    np.testing.assert_allclose(swept, 0.3 * HORIZON_S, atol=1e-9)


@pytest.mark.parametrize("current_m, wanted_m", [(5.0, 3.0), (2.0, 3.0)], ids=["outside", "inside"])
def test_orbit_given_a_radius_reaches_it_from_where_the_camera_is_and_keeps_it(current_m, wanted_m):
    # The camera is off the stage's circle: the orbit starts at the capture pose, reaches the
    # radius smoothly over ORBIT_RADIUS_SETTLE_S, then circles at it with the speed along the
    # circle; the camera faces the target throughout.
    target = np.array([0.0, 0.0, current_m])
    delta = np.linspace(0.0, HORIZON_S, 2001)
    poses = poses_of("orbit", delta, direction="left", target_c=tuple(target), radius_m=wanted_m, speed_m_s=1.0)
    p = positions(poses)
    radius = np.linalg.norm(horizontal(p - target), axis=1)
    np.testing.assert_allclose(p[0], 0.0, atol=1e-12)
    settled = delta >= ORBIT_RADIUS_SETTLE_S
    np.testing.assert_allclose(radius[settled], wanted_m, atol=1e-9)
    assert np.all(np.diff(radius) * np.sign(wanted_m - current_m) >= -1e-12)  # monotone, no overshoot
    step = np.diff(radius) / np.diff(delta)
    assert abs(step[0]) < 1e-3 and abs(step[-1]) < 1e-9  # leaves and joins the circle tangentially
    to_target = (target - p) / np.linalg.norm(target - p, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ni,ni->n", optical_axes(poses), to_target), 1.0, atol=1e-9)
    # Speed along the circle (radius x bearing rate) is 1 m/s, numerically differentiated.
    rel = horizontal(p - target)
    bearing = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    tangential = radius[1:-1] * np.abs(np.gradient(bearing, delta)[1:-1])
    np.testing.assert_allclose(tangential, 1.0, atol=2e-3)


@pytest.mark.parametrize("direction", ["left", "right"])
def test_half_orbit_ends_diametrically_opposite(direction):
    poses = poses_of("half_orbit", direction=direction, radius_m=3.0)
    p = positions(poses)
    centre = np.array([0.0, 0.0, 3.0])
    np.testing.assert_allclose(np.linalg.norm(p - centre, axis=1), 3.0, atol=1e-9)
    np.testing.assert_allclose(p[-1], [0.0, 0.0, 6.0], atol=1e-9)
    np.testing.assert_allclose(optical_axes(poses)[-1], [0.0, 0.0, -1.0], atol=1e-9)  # looking back at it
    assert (p[19, 0] < 0.0) == (direction == "left")


# ---------------------------------------------------------------------------------------------
# S-shape, passing, approach, landing


@pytest.mark.parametrize("direction, sign", [("left", -1.0), ("right", 1.0)])
def test_s_shape_swings_one_way_then_the_other_and_returns(direction, sign):
    delta = np.linspace(0.0, HORIZON_S, 4001)
    p = positions(poses_of("s_shape", delta, direction=direction, amplitude_m=1.5, speed_m_s=1.0))
    np.testing.assert_allclose(p[-1], [0.0, 0.0, 5.0], atol=1e-9)
    first, second = p[1:2000, 0], p[2001:-1, 0]
    assert np.all(sign * first > 0.0) and np.all(sign * second < 0.0)
    np.testing.assert_allclose((sign * first).max(), 1.5, rtol=1e-5)  # amplitude_m is the peak offset
    np.testing.assert_allclose((-sign * second).max(), 1.5, rtol=1e-5)


@pytest.mark.parametrize("side, object_side_sign", [("left", 1.0), ("right", -1.0)])
def test_pass_keeps_clearance_with_the_object_on_the_other_side(side, object_side_sign):
    target = np.array([0.5, 0.3, 3.0])
    delta = np.linspace(0.0, HORIZON_S, 2001)
    poses = poses_of("pass_object", delta, side=side, target_c=tuple(target), clearance_m=1.0, speed_m_s=2.0)
    p = positions(poses)
    distance = np.linalg.norm(horizontal(p - target), axis=1)
    assert distance.min() >= 1.0 - 1e-9
    np.testing.assert_allclose(distance.min(), 1.0, atol=1e-9)  # no wider than asked
    alongside = int(np.argmin(np.abs(p[:, 2] - target[2])))
    in_camera = poses[alongside, :3, :3].T @ (target - p[alongside])
    assert object_side_sign * in_camera[0] > 0.9  # "pass on the left": object on the right (+x)
    assert (p[alongside, 0] < target[0]) == (side == "left")
    # ...and continues past it, back on the original line.
    np.testing.assert_allclose(p[-1], [0.0, 0.0, 10.0], atol=1e-12)


def test_pass_moves_sideways_only_when_needed():
    # 1.3 m right of the object, passing it on the right with 1 m clearance: within the width.
    p = positions(poses_of("pass_object", side="right", target_c=(-1.3, 0.0, 3.0), clearance_m=1.0))
    np.testing.assert_allclose(p[:, 0], 0.0, atol=1e-15)


def test_a_pass_from_a_line_further_off_moves_in_to_the_clearance_and_its_width():
    # The object is 3 m to the left of a pass on its right with 1 m clearance: the pass comes in
    # to 1 + PASS_WIDTH_M (the mission manager counts clearance_m +- 1 m; a line 3 m off never
    # completed the stage), and never closer than the clearance.
    target = np.array([-3.0, 0.0, 3.0])
    delta = np.linspace(0.0, HORIZON_S, 2001)
    p = positions(poses_of("pass_object", delta, side="right", target_c=tuple(target), clearance_m=1.0))
    alongside = int(np.argmin(np.abs(p[:, 2] - target[2])))
    assert p[alongside, 0] == pytest.approx(-3.0 + 1.0 + PASS_WIDTH_M, abs=1e-9)
    assert np.linalg.norm(horizontal(p - target), axis=1).min() >= 1.0 - 1e-9
    assert np.all(np.diff(p[: alongside + 1, 0]) <= 1e-12)  # straight in, no swing out first


def test_a_pass_continued_from_alongside_goes_straight_on_when_clear():
    # The vehicle is already 1.5 m left of the object (object on its right), half a metre short.
    p = positions(poses_of("pass_object", side="left", target_c=(1.5, 0.0, 0.5), clearance_m=1.5))
    np.testing.assert_allclose(p[:, 0], 0.0, atol=1e-15)
    assert p[-1, 2] == pytest.approx(5.0)


def test_a_pass_with_the_object_behind_goes_straight_on():
    p = positions(poses_of("pass_object", side="right", target_c=(0.0, 0.0, -2.0), clearance_m=1.5))
    np.testing.assert_allclose(p[:, 0], 0.0, atol=1e-15)


@pytest.mark.parametrize("object_z", [1.0, 2.0, 2.9])
def test_a_pass_begun_too_close_moves_out_over_a_ramp_of_clearance_and_keeps_it_after(object_z):
    clearance = 1.5
    target = np.array([0.5, 0.0, object_z])
    delta = np.linspace(0.0, HORIZON_S, 4001)
    poses = poses_of("pass_object", delta, side="left", target_c=tuple(target), clearance_m=clearance, speed_m_s=1.0)
    p = positions(poses)
    slope = np.abs(np.diff(p[:, 0]) / np.diff(p[:, 2]))
    # smootherstep's steepest slope is 15/8 of the mean over the ramp (offset 1 m over 1.5 m)
    assert slope.max() <= 15.0 / 8.0 * 1.0 / clearance + 1e-6
    ramp_end = max(object_z - clearance, clearance)
    after = p[:, 2] >= ramp_end
    distance = np.linalg.norm(horizontal(p[after] - target), axis=1)
    assert distance.min() >= clearance - 1e-9


def test_consecutive_requests_along_a_pass_agree_on_the_line():
    """Re-requesting from points of the first pass (in the frame of the camera there) asks for
    the same line alongside the object: continuing proposals keep the line the first one chose."""
    target = np.array([0.0, 0.0, 8.0])
    clearance = 1.5
    first = poses_of("pass_object", np.linspace(0.0, 12.0, 1201), side="left", target_c=tuple(target),
                     clearance_m=clearance)
    line_x = positions(first)[np.argmin(np.abs(positions(first)[:, 2] - target[2])), 0]
    assert line_x == pytest.approx(-clearance)
    for k in range(0, 851, 50):  # up to half a metre beyond the object
        T_0_k = first[k]
        target_k = T_0_k[:3, :3].T @ (target - T_0_k[:3, 3])
        ahead = positions(poses_of("pass_object", np.linspace(0.0, 12.0, 1201), side="left",
                                   target_c=tuple(target_k), clearance_m=clearance))
        alongside = ahead[np.argmin(np.abs(ahead[:, 2] - target_k[2]))]
        # the same world line x = -clearance, seen from pose k
        assert alongside[0] + T_0_k[0, 3] == pytest.approx(line_x, abs=1e-9), k


def test_approach_stops_at_the_standoff_facing_the_target():
    target = np.array([1.0, 0.5, 6.0])
    poses = poses_of("approach", target_c=tuple(target), standoff_m=2.0, speed_m_s=1.5)
    p = positions(poses)
    np.testing.assert_allclose(np.linalg.norm(target - p[-1]), 2.0, atol=1e-9)
    np.testing.assert_allclose(p[-1], p[-2], atol=1e-12)  # stopped
    np.testing.assert_allclose(np.cross(p[1:], target), 0.0, atol=1e-9)  # on the line to the target
    assert np.all(np.diff(np.linalg.norm(target - p, axis=1)) <= 1e-12)
    bearing = horizontal(target - p[-1]) / np.linalg.norm(horizontal(target - p[-1]))
    np.testing.assert_allclose(horizontal(optical_axes(poses)[-1]), bearing, atol=1e-9)


def test_land_with_descend_within_zero_goes_above_the_pad_then_down_onto_it():
    pad = np.array([0.5, 1.0, 1.5])
    p = positions(poses_of("land", target_c=tuple(pad), descent_speed_m_s=1.0, descend_within_m=0.0))
    np.testing.assert_allclose(p[-1], pad, atol=1e-9)
    assert np.all(np.diff(p[:, 1]) >= 0.0)  # never climbs
    descending = p[:, 1] > 0.0
    assert descending.any() and not descending[0]
    np.testing.assert_allclose(horizontal(p[descending]), np.broadcast_to(horizontal(pad), (descending.sum(), 2)), atol=1e-12)


@pytest.mark.parametrize("pad_y", [0.0, -0.4])
def test_land_level_with_or_below_the_pad_moves_over_it_without_climbing(pad_y):
    p = positions(poses_of("land", target_c=(1.0, pad_y, 2.0)))
    np.testing.assert_allclose(p[-1], [1.0, 0.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(p[:, 1], 0.0, atol=1e-15)


@pytest.mark.parametrize("within_m", [0.5, 1.0, 2.0, 10.0])
def test_land_descends_from_where_the_pad_is_within_descend_within_m(within_m):
    pad = np.array([2.0, 1.5, 3.0])
    delta = np.linspace(0.0, 12.0, 6001)
    p = positions(poses_of("land", delta, target_c=tuple(pad), descend_within_m=within_m))
    np.testing.assert_allclose(p[-1], pad, atol=1e-9)
    remaining = np.linalg.norm(horizontal(pad - p), axis=1)
    level = p[:, 1] <= 0.0
    # level exactly while the pad is further than within_m (to the grid's step), down after
    first_descending = int(np.argmin(level))
    assert np.all(level[:first_descending]) and not np.any(level[first_descending:])
    assert remaining[first_descending] <= within_m + 1e-3
    assert first_descending == 1 or remaining[first_descending - 1] >= within_m - 1e-3
    assert np.all(np.diff(p[:, 1]) >= 0.0) and np.all(np.diff(remaining) <= 1e-12)


# ---------------------------------------------------------------------------------------------
# Latency


def branch_critical_path(t) -> float:
    return max(t["rewrite"] + t["conditioning"] + t["backbone"], t["geometry"]) + t["head"]


def test_latency_quantiles_match_p50_p95():
    dist = LatencyDistribution()
    rng = np.random.default_rng(7)
    samples = [dist.sample_stage_timings(rng) for _ in range(20000)]
    total = np.array([branch_critical_path(t) for t in samples])
    assert abs(np.quantile(total, 0.5) - 1.080) < 0.005
    assert abs(np.quantile(total, 0.95) - 1.101) < 0.005
    # The prediction branch is the critical one by default; every stage takes time except rewriting,
    # which the paper's figure excludes.
    for t in samples[:100]:
        assert t["conditioning"] + t["backbone"] > t["geometry"] > 0.0
        assert t["head"] > 0.0 and t["conditioning"] > 0.0 and t["rewrite"] == 0.0


def test_rewriting_adds_to_the_prediction_branch():
    dist = LatencyDistribution(p50_s=2.0, p95_s=2.2, rewrite_s=0.3)
    rng = np.random.default_rng(3)
    total = np.array([branch_critical_path(dist.sample_stage_timings(rng)) for _ in range(20000)])
    assert abs(np.quantile(total, 0.5) - 2.3) < 0.005
    assert abs(np.quantile(total, 0.95) - 2.5) < 0.005


def test_slow_geometry_becomes_the_critical_branch():
    t = LatencyDistribution(geometry_ratio=1.5, rewrite_s=0.0).stage_timings_from_normal(0.0)
    assert t["geometry"] > t["conditioning"] + t["backbone"]
    np.testing.assert_allclose(t["geometry"] + t["head"], 1.080, atol=1e-12)


def test_result_latency_is_the_critical_path_of_its_stages():
    source = ScriptedSource(seed=11, latency=LatencyDistribution(rewrite_s=0.05, failure_probability=0.2))
    for i in range(300):
        result = source.request(None, 10.0 + i, Condition("forward"))
        assert result.t_capture_s == 10.0 + i
        assert set(result.stage_timings_s) == set(SOURCE_STAGES)
        assert result.latency_s == pytest.approx(branch_critical_path(result.stage_timings_s), abs=1e-12)


def test_stage_names_are_the_latency_models_and_complete_its_critical_path():
    assert SOURCE_STAGES == ("rewrite", "conditioning", "backbone", "geometry", "head")
    assert set(SOURCE_STAGES) <= set(latency.STAGES)
    result = ScriptedSource(seed=3, latency=LatencyDistribution(rewrite_s=0.1)).request(None, 0.0, Condition("forward"))
    executor_stages_idle = dict.fromkeys(latency.STAGES, 0.0)
    full = {**executor_stages_idle, **result.stage_timings_s}
    assert latency.critical_path_s(full) == pytest.approx(result.latency_s, abs=1e-12)


def test_failure_and_timeout_rates_within_three_sigma():
    n, p_fail, p_timeout = 4000, 0.1, 0.05
    dist = LatencyDistribution(failure_probability=p_fail, timeout_probability=p_timeout, timeout_s=2.0)
    source = ScriptedSource(seed=5, latency=dist)
    results = [source.request(None, 0.0, Condition("forward")) for _ in range(n)]
    for status, p in (("failed", p_fail), ("timeout", p_timeout), ("ok", 1.0 - p_fail - p_timeout)):
        count = sum(r.status == status for r in results)
        assert abs(count - n * p) <= 3.0 * math.sqrt(n * p * (1.0 - p)), (status, count)
    for r in results:
        if r.status == "timeout":
            assert r.proposal is None and r.latency_s == 2.0 and not r.stage_timings_s and r.error
        elif r.status == "failed":
            assert r.proposal is None and r.error and r.latency_s == pytest.approx(branch_critical_path(r.stage_timings_s))
        else:
            assert isinstance(r.proposal, Proposal) and r.error == ""


def test_an_answer_later_than_the_timeout_is_a_timeout():
    source = ScriptedSource(seed=1, latency=LatencyDistribution(timeout_s=1.0))  # below P50 = 1.08 s
    results = [source.request(None, 0.0, Condition("forward")) for _ in range(50)]
    assert sum(r.status == "timeout" for r in results) >= 45
    assert all(r.latency_s == 1.0 for r in results if r.status == "timeout")


# ---------------------------------------------------------------------------------------------
# Determinism and imperfections


def run(seed: int, n: int = 30) -> list[ProposalResult]:
    source = ScriptedSource(
        seed=seed,
        latency=LatencyDistribution(failure_probability=0.2, timeout_probability=0.1),
        imperfections=Imperfections.model_like(),
    )
    conditions = [Condition(m, EXAMPLES[m]) for m in sorted(EXAMPLES)]
    return [source.request(None, float(i), conditions[i % len(conditions)]) for i in range(n)]


def same(a: ProposalResult, b: ProposalResult) -> bool:
    poses_equal = (a.proposal is None and b.proposal is None) or (
        a.proposal is not None and b.proposal is not None
        and np.array_equal(a.proposal.poses_cn_ck, b.proposal.poses_cn_ck)
        and np.array_equal(a.proposal.delta_s, b.proposal.delta_s)
    )
    return (poses_equal and a.status == b.status and a.latency_s == b.latency_s and a.error == b.error
            and dict(a.stage_timings_s) == dict(b.stage_timings_s) and a.t_capture_s == b.t_capture_s)


def test_same_seed_same_results():
    first, second = run(42), run(42)
    assert all(same(a, b) for a, b in zip(first, second))
    assert {r.status for r in first} == {"ok", "failed", "timeout"}
    assert not all(same(a, b) for a, b in zip(first, run(43)))


def test_scale_bias_multiplies_translations():
    source = ScriptedSource(imperfections=Imperfections(scale_bias=1.2))
    p = positions(source.request(None, 0.0, Condition("forward", {"speed_m_s": 1.0})).proposal.poses_cn_ck)
    np.testing.assert_allclose(p[-1], [0.0, 0.0, 6.0], atol=1e-12)


def test_noise_is_smooth_and_has_the_stated_endpoint_spread():
    source = ScriptedSource(seed=9, imperfections=Imperfections(noise_std_m=0.3))
    ends, roughness = [], []
    for _ in range(1500):
        poses = source.request(None, 0.0, Condition("forward")).proposal.poses_cn_ck
        np.testing.assert_array_equal(poses[0], np.eye(4))
        p = positions(poses)
        ends.append(p[-1] - [0.0, 0.0, 5.0])
        roughness.append(np.abs(np.diff(p, n=2, axis=0)).max())
    np.testing.assert_allclose(np.std(ends, axis=0), 0.3, rtol=0.1)
    assert max(roughness) < 0.05  # a smooth bend, not per-pose jitter


def test_disagreement_moves_the_target_by_the_stated_distance():
    target = np.array([0.0, 0.0, 3.0])
    source = ScriptedSource(seed=2, imperfections=Imperfections(disagreement_m=0.5))
    condition = Condition("approach", {"target_c": tuple(target), "standoff_m": 0.0, "speed_m_s": 1.0})
    ends = [positions(source.request(None, 0.0, condition).proposal.poses_cn_ck)[-1] for _ in range(20)]
    for end in ends:
        np.testing.assert_allclose(np.linalg.norm(end - target), 0.5, atol=1e-9)  # reached the moved target
        assert end[1] == pytest.approx(0.0, abs=1e-12)  # moved horizontally
    steps = np.linalg.norm(np.diff(ends, axis=0), axis=1)
    assert np.all(steps > 1e-3) and steps.mean() > 0.3  # consecutive proposals disagree


def test_disagreement_bends_a_path_without_target():
    source = ScriptedSource(seed=4, imperfections=Imperfections(disagreement_m=0.7))
    end = positions(source.request(None, 0.0, Condition("forward")).proposal.poses_cn_ck)[-1]
    np.testing.assert_allclose(np.linalg.norm(end - [0.0, 0.0, 5.0]), 0.7, atol=1e-12)


def test_model_like_orbits_disagree_but_stay_valid():
    source = ScriptedSource(seed=8, imperfections=Imperfections.model_like())
    condition = Condition("orbit", {"direction": "left", "radius_m": 4.0})
    a, b = (source.request(None, 0.0, condition).proposal.poses_cn_ck for _ in range(2))
    assert np.linalg.norm(positions(a)[-1] - positions(b)[-1]) > 0.05
    perfect = poses_of("orbit", direction="left", radius_m=4.0)
    assert np.abs(positions(a) - positions(perfect)).max() > 0.05


def test_scripted_source_honours_custom_time_offsets():
    delta = np.concatenate([[0.0], np.cumsum(np.linspace(0.05, 0.2, 38))])
    result = ScriptedSource(delta_s=delta).request(None, 0.0, Condition("forward", {"speed_m_s": 1.0}))
    np.testing.assert_array_equal(result.proposal.delta_s, delta)
    np.testing.assert_allclose(positions(result.proposal.poses_cn_ck)[:, 2], delta, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Recorded source


def test_recording_round_trip(tmp_path):
    original = run(21, n=24)
    path = tmp_path / "flight.npz"
    save_recording(path, original)
    replay = RecordedSource(path)
    assert len(replay) == 24
    replayed = [replay.request(None, float(i), Condition("forward")) for i in range(24)]
    assert all(same(a, b) for a, b in zip(original, replayed))
    assert replay.remaining == 0
    with pytest.raises(EmptyError, match="exhausted"):
        replay.request(None, 0.0, Condition("forward"))


def test_recording_stamps_the_requests_capture_time(tmp_path):
    save_recording(tmp_path / "r.npz", run(1, n=2))
    assert RecordedSource(tmp_path / "r.npz").request(None, 123.5, Condition("hover-unknown")).t_capture_s == 123.5


def test_recording_with_only_the_required_arrays(tmp_path):
    poses = np.repeat(np.eye(4)[None, None], 2, axis=0).repeat(39, axis=1)
    poses[:, :, 2, 3] = np.linspace(0.0, 3.0, 39)
    np.savez(tmp_path / "min.npz", poses=poses, delta_s=np.tile(np.linspace(0.0, 5.0, 39), (2, 1)),
             latency_s=np.array([1.0, 1.2]), status=np.array(["ok", "failed"]))
    replay = RecordedSource(tmp_path / "min.npz")
    first, second = replay.request(None, 0.0, Condition("forward")), replay.request(None, 0.0, Condition("forward"))
    assert first.status == "ok" and first.latency_s == 1.0 and not first.stage_timings_s
    assert second.status == "failed" and second.proposal is None and second.error


def write_recording(path, **overrides):
    arrays = {
        "poses": np.repeat(np.eye(4)[None, None], 1, axis=0).repeat(39, axis=1),
        "delta_s": np.linspace(0.0, 5.0, 39)[None],
        "latency_s": np.array([1.0]),
        "status": np.array(["ok"]),
    }
    arrays.update(overrides)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


@pytest.mark.parametrize(
    "overrides, error",
    [
        ({"status": None}, InvalidArgumentError),
        ({"status": np.array(["maybe"])}, InvalidArgumentError),
        ({"latency_s": np.array([1.0, 2.0])}, InvalidSizeError),
        ({"delta_s": np.linspace(0.0, 5.0, 38)[None]}, InvalidSizeError),
        ({"poses": np.repeat(np.diag([1.0, 1.0, -1.0, 1.0])[None, None], 39, axis=1)}, NotRotationError),
        ({"latency_s": np.array([np.nan])}, NonFiniteError),
        ({"poses": np.zeros((0, 39, 4, 4)), "delta_s": np.zeros((0, 39)), "latency_s": np.zeros(0),
          "status": np.array([], dtype="<U2")}, EmptyError),
    ],
)
def test_bad_recordings_are_rejected_when_loaded(tmp_path, overrides, error):
    with pytest.raises(error):
        RecordedSource(write_recording(tmp_path / "bad.npz", **overrides))


def test_saving_nothing_is_an_error(tmp_path):
    with pytest.raises(EmptyError):
        save_recording(tmp_path / "none.npz", [])


def test_both_sources_are_proposal_sources(tmp_path):
    save_recording(tmp_path / "r.npz", run(1, n=1))
    assert isinstance(ScriptedSource(), ProposalSource)
    assert isinstance(RecordedSource(tmp_path / "r.npz"), ProposalSource)


# ---------------------------------------------------------------------------------------------
# Bad inputs


@pytest.mark.parametrize(
    "maneuver, params, error",
    [
        ("hover", {}, InvalidArgumentError),
        ("forward", {"sped_m_s": 1.0}, InvalidArgumentError),
        ("forward", {"speed_m_s": -1.0}, InvalidArgumentError),
        ("forward", {"speed_m_s": float("nan")}, NonFiniteError),
        ("forward", {"speed_m_s": "fast"}, InvalidArgumentError),
        ("lateral", {}, InvalidArgumentError),
        ("lateral", {"direction": "up"}, InvalidArgumentError),
        ("orbit", {"direction": "left"}, InvalidArgumentError),
        ("orbit", {"direction": "left", "radius_m": -3.0, "target_c": (0.0, 0.0, 3.0)}, InvalidArgumentError),
        ("orbit", {"direction": "left", "target_c": (0.0, 2.0, 0.0)}, InvalidArgumentError),
        ("orbit", {"direction": "left", "target_c": (0.0, 0.0)}, InvalidArgumentError),
        ("orbit", {"direction": "left", "target_c": (0.0, np.inf, 3.0)}, NonFiniteError),
        ("orbit", {"direction": "left", "radius_m": 3.0, "speed_m_s": 1.0, "angular_speed_rad_s": 0.2},
         InvalidArgumentError),
        ("pass_object", {"side": "left"}, InvalidArgumentError),
        ("pass_object", {"side": "middle", "target_c": (0.0, 0.0, 4.0)}, InvalidArgumentError),
        ("approach", {"target_c": (0.0, 0.0, 3.0), "standoff_m": -1.0}, InvalidArgumentError),
        ("land", {"target_c": (0.0, 1.0, 2.0), "descend_within_m": -1.0}, InvalidArgumentError),
    ],
)
def test_bad_conditions_raise_typed_errors(maneuver, params, error):
    with pytest.raises(error):
        ScriptedSource().request(None, 0.0, Condition(maneuver, params))


def test_bad_request_arguments():
    source = ScriptedSource()
    with pytest.raises(NonFiniteError):
        source.request(None, float("nan"), Condition("forward"))
    with pytest.raises(InvalidArgumentError):
        source.request(None, 0.0, {"maneuver": "forward"})
    with pytest.raises(InvalidArgumentError):
        Condition("")
    with pytest.raises(InvalidArgumentError):
        Condition("forward", stage_index=-1)
    with pytest.raises(TypeError):
        Condition("forward", {"speed_m_s": 1.0}).params["speed_m_s"] = 2.0  # read-only


@pytest.mark.parametrize(
    "kwargs, error",
    [
        ({"p50_s": 0.0}, InvalidArgumentError),
        ({"p50_s": 1.2, "p95_s": 1.1}, InvalidArgumentError),
        ({"p95_s": float("inf")}, NonFiniteError),
        ({"failure_probability": 0.7, "timeout_probability": 0.4}, InvalidArgumentError),
        ({"failure_probability": -0.1}, InvalidArgumentError),
        ({"head_fraction": 1.0}, InvalidArgumentError),
        ({"timeout_s": 0.0}, InvalidArgumentError),
        ({"rewrite_s": -0.1}, InvalidArgumentError),
    ],
)
def test_bad_latency_distributions(kwargs, error):
    with pytest.raises(error):
        LatencyDistribution(**kwargs)


def test_bad_imperfections_and_results():
    with pytest.raises(InvalidArgumentError):
        Imperfections(scale_bias=0.0)
    with pytest.raises(InvalidArgumentError):
        Imperfections(noise_std_m=-0.1)
    with pytest.raises(InvalidArgumentError):
        ProposalResult("ok", None, 0.0, 1.0)
    with pytest.raises(InvalidArgumentError):
        ProposalResult("failed", None, 0.0, 1.0)  # no error message
    with pytest.raises(InvalidArgumentError):
        ProposalResult("pending", None, 0.0, 1.0, error="?")
    timings = dict.fromkeys(SOURCE_STAGES, 0.1)  # critical path 0.4 s
    with pytest.raises(InvalidArgumentError, match="critical path"):
        ProposalResult("failed", None, 0.0, 1.0, timings, error="x")
    assert ProposalResult("failed", None, 0.0, 0.4, timings, error="x").latency_s == 0.4
