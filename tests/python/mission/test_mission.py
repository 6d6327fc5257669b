"""Mission manager and rule-based prompt rewriting, checked on synthesised executed paths.

World NED: x north, y east, z down. Expectations are written from the geometry, not from the
module: seen from above with north up, "clockwise" runs north -> east -> south, i.e. the bearing
atan2(east, north) of the vehicle about the target increases; heading north, west is on the left.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from diffwam_exec.errors import (
    EmptyError,
    InvalidArgumentError,
    InvalidSizeError,
    NonFiniteError,
    NotIncreasingError,
    NotRotationError,
)
from diffwam_exec.mission.manager import MissionManager
from diffwam_exec.mission.rewriter import PromptRewriter, RuleBasedRewriter, scripted_condition
from diffwam_exec.mission.stages import REPETITIONS_REMAINING, Stage
from diffwam_exec.mission.builtin import describe_crossing
from diffwam_exec.sources import Condition, ScriptedSource, maneuver_poses

TREE_W = (10.0, 0.0, -2.0)
MAT_W = (20.0, 0.0, 0.0)
# Camera RDF looking north, level: camera x (right) = east, y (down) = down, z (forward) = north.
R_W_C_NORTH = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def feed(mission: MissionManager, points, t0_s: float = 0.0, dt_s: float = 0.1, yaw_rad=0.0) -> float:
    """Feed positions (N, 3) at dt_s spacing from t0_s; returns the next free time."""
    yaws = np.broadcast_to(yaw_rad, (len(points),))
    for i, (p, yaw) in enumerate(zip(points, yaws)):
        mission.update(t0_s + i * dt_s, p, yaw)
    return t0_s + len(points) * dt_s


def circle(centre, radius_m: float, revolutions: float, clockwise: bool, per_rev: int = 100,
           start_bearing_rad: float = math.pi) -> np.ndarray:
    """Points on a level circle about ``centre``; includes both ends."""
    n = round(abs(revolutions) * per_rev)
    sign = 1.0 if clockwise else -1.0
    b = start_bearing_rad + sign * 2.0 * math.pi * np.linspace(0.0, abs(revolutions), n + 1)
    return np.column_stack([centre[0] + radius_m * np.cos(b), centre[1] + radius_m * np.sin(b),
                            np.full(n + 1, centre[2])])


def line(a, b, step_m: float = 0.1) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(1, math.ceil(np.linalg.norm(b - a) / step_m))
    return a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)


def path(*waypoints) -> np.ndarray:
    return np.vstack([line(a, b)[1:] if i else line(a, b) for i, (a, b) in enumerate(zip(waypoints, waypoints[1:]))])


def orbit_stage(repetitions: int = 2, direction: str = "left") -> Stage:
    return Stage("orbit", {"target_w": TREE_W, "target_id": "tree", "direction": direction}, repetitions)


def two_stage_mission() -> MissionManager:
    return MissionManager([
        Stage("pass_object", {"target_w": TREE_W, "target_id": "tree on the right", "side": "left"}),
        Stage("land", {"target_w": MAT_W, "target_id": "yellow mat"}),
    ], mission_id="case-iv")


# --------------------------------------------------------------------------------------------
# Orbit: revolutions counted from the executed path


def test_orbit_of_two_repetitions_needs_two_full_executed_revolutions():
    mission = MissionManager([orbit_stage(2, "left")])
    points = circle(TREE_W, 3.0, 2.0, clockwise=True)  # "left" = clockwise from above
    feed(mission, points[:191])  # 1.9 revolutions
    assert not mission.completed and mission.repetitions_done == 1
    feed(mission, points[191:200], t0_s=19.1)  # 1.99 revolutions: still not two
    assert not mission.completed and mission.active_index == 0
    mission.update(20.0, points[200], 0.0)  # the sample closing the second revolution
    assert mission.completed and mission.active_stage is None
    assert [(c.stage_index, c.t_s) for c in mission.history] == [(0, 20.0)]


def test_orbit_the_wrong_way_round_does_not_count():
    mission = MissionManager([orbit_stage(1, "left")])
    feed(mission, circle(TREE_W, 3.0, 2.0, clockwise=False))
    assert not mission.completed and mission.repetitions_done == 0
    right = MissionManager([orbit_stage(1, "right")])
    feed(right, circle(TREE_W, 3.0, 1.0, clockwise=False))
    assert right.completed


def test_orbit_going_back_does_not_count_and_must_be_made_good():
    mission = MissionManager([orbit_stage(2, "left")])
    forward = circle(TREE_W, 3.0, 1.0, clockwise=True)
    back = circle(TREE_W, 3.0, 1.0, clockwise=False, start_bearing_rad=math.pi)
    t = feed(mission, forward)  # one revolution verified
    t = feed(mission, back[1:], t0_s=t)  # back round once: net zero
    t = feed(mission, forward[1:], t0_s=t)  # forward again over the same ground
    assert mission.repetitions_done == 1 and not mission.completed
    feed(mission, forward[1:], t0_s=t)
    assert mission.completed


def test_orbit_counts_only_about_its_target():
    mission = MissionManager([orbit_stage(1, "left")])
    feed(mission, circle((30.0, 30.0, -2.0), 3.0, 2.0, clockwise=True))  # circling elsewhere
    assert mission.repetitions_done == 0


def test_scripted_half_orbit_left_is_what_the_half_orbit_stage_left_counts():
    """Cross-check with the scripted maneuvers' own convention: its "left" half orbit, flown in the world
    with the camera facing north, completes a "left" half_orbit stage and not a "right" one."""
    delta_s = np.linspace(0.0, 5.0, 201)
    poses_c = maneuver_poses("half_orbit", {"direction": "left", "radius_m": 3.0}, delta_s)
    p0 = np.array([0.0, 0.0, -2.0])
    points = p0 + poses_c[:, :3, 3] @ R_W_C_NORTH.T
    target_w = tuple(p0 + R_W_C_NORTH @ np.array([0.0, 0.0, 3.0]))
    for direction, expected in (("left", True), ("right", False)):
        mission = MissionManager([Stage("half_orbit", {"target_w": target_w, "direction": direction})])
        feed(mission, points)
        assert mission.completed is expected


# --------------------------------------------------------------------------------------------
# Nothing completes from time passing


@pytest.mark.parametrize("stage", [
    orbit_stage(1),
    Stage("rotate_in_place", {"direction": "right", "angle_rad": math.pi / 2}),
    Stage("forward", {"distance_m": 2.0}),
    Stage("pass_object", {"target_w": TREE_W, "side": "left"}),
    Stage("approach", {"target_w": TREE_W, "standoff_m": 1.0}),
], ids=lambda s: s.maneuver)
def test_hovering_near_the_target_for_an_hour_completes_nothing(stage):
    rng = np.random.default_rng(3)
    mission = MissionManager([stage])
    hover = np.array([TREE_W[0], TREE_W[1] - 3.0, TREE_W[2]])  # 3 m west of the tree, beside it
    for i in range(3600):  # 1 Hz for an hour, 5 cm position and 0.03 rad yaw jitter
        mission.update(float(i), hover + 0.05 * rng.standard_normal(3), 0.03 * rng.standard_normal())
    assert not mission.completed and mission.repetitions_done == 0 and mission.history == ()


# --------------------------------------------------------------------------------------------
# Two stages: pass left of the tree, then land on the mat


def test_pass_left_then_land_completes_in_order():
    mission = two_stage_mission()
    # Heading north 1.5 m west of the tree: the tree is on the vehicle's right.
    t = feed(mission, path((0, 0, -2), (5, -1.5, -2), (11.5, -1.5, -2)))
    assert [c.stage_index for c in mission.history] == [0] and mission.active_index == 1
    t_pass = mission.history[0].t_s
    feed(mission, path((11.5, -1.5, -2), (20, 0, -2), (20, 0, -1.0)), t0_s=t)
    assert mission.active_index == 1  # 1 m above the mat is not landed
    feed(mission, path((20, 0, -1.0), (20, 0, -0.1)), t0_s=t + 100.0)
    assert mission.completed
    assert [c.stage_index for c in mission.history] == [0, 1]
    assert [c.maneuver for c in mission.history] == ["pass_object", "land"]
    assert t_pass < mission.history[1].t_s


@pytest.mark.parametrize("waypoints", [
    ((0, 0, -2), (5, 1.5, -2), (11.5, 1.5, -2), (20, 0, -2), (20, 0, -0.1)),  # tree on its left
    ((0, 0, -2), (0, 8, -2), (20, 8, -2), (20, 0, -2), (20, 0, -0.1)),  # far outside the band
    # alongside on the left but back before getting 1 m beyond; then round wide to the east
    ((0, 0, -2), (5, -1.5, -2), (10.5, -1.5, -2), (5, -1.5, -2), (5, 6, -2), (20, 6, -2), (20, 0, -2), (20, 0, -0.1)),
], ids=["wrong_side", "too_far", "turned_back"])
def test_a_pass_not_flown_as_commanded_keeps_stage_zero_active_even_after_landing(waypoints):
    mission = two_stage_mission()
    feed(mission, path(*waypoints))
    assert mission.active_index == 0 and mission.history == () and not mission.completed


@pytest.mark.parametrize("y_m, offset_m, counted", [(-1.5, 1.5, True), (1.5, -1.5, False), (-4.0, 4.0, False)],
                         ids=["left_in_band", "wrong_side", "too_far_left"])
def test_each_crossing_of_the_tree_line_is_reported_with_its_offset_and_verdict(y_m, offset_m, counted):
    mission = two_stage_mission()  # heading north to the tree: its left is west (-y)
    t = feed(mission, path((0, 0, -2), (5, y_m, -2), (10.05, y_m, -2)))
    crossing = mission.pass_crossing
    assert crossing is not None and crossing.counted == counted and crossing.band_m == (0.5, 2.5)
    assert crossing.offset_m == pytest.approx(offset_m, abs=1e-9)
    assert describe_crossing(mission.active_stage, crossing).startswith(
        f"passed the tree on the right {abs(offset_m):.2f} m to its " + ("left" if offset_m > 0 else "right, the wrong side"))
    feed(mission, path((10.05, y_m, -2), (10.5, y_m, -2)), t0_s=t)
    assert mission.pass_crossing is crossing  # no new crossing: the same report


def test_landing_before_passing_completes_nothing():
    mission = two_stage_mission()
    # The mat is beyond the tree; the vehicle goes round it wide to the east and lands.
    feed(mission, path((0, 0, -2), (0, 6, -2), (20, 6, -2), (20, 0, -2), (20, 0, -0.1)))
    assert mission.active_index == 0 and mission.history == () and not mission.completed


def test_the_land_detector_completes_a_land_stage_the_height_above_the_pad_does_not():
    """The autopilot's touchdown completes the active land stage, even 0.4 m "above" the pad (a
    home altitude the barometer drifted from); it completes nothing before the land stage."""
    mission = two_stage_mission()
    assert mission.confirm_touchdown(1.0) == () and mission.active_index == 0  # pass not yet flown
    t = feed(mission, path((0, 0, -2), (5, -1.5, -2), (11.5, -1.5, -2)))
    t = feed(mission, path((11.5, -1.5, -2), (20, 0, -2), (20, 0, -0.4)), t0_s=t)
    assert mission.active_index == 1  # 0.4 m above the mat: not landed by the height criterion
    completions = mission.confirm_touchdown(t + 1.0)
    assert [(c.stage_index, c.maneuver, c.t_s) for c in completions] == [(1, "land", t + 1.0)]
    assert mission.completed and [c.stage_index for c in mission.history] == [0, 1]
    assert mission.confirm_touchdown(t + 2.0) == () and len(mission.history) == 2


def test_pass_after_a_wrong_side_attempt_counts_once_flown_correctly():
    mission = two_stage_mission()
    t = feed(mission, path((0, 0, -2), (11.5, 1.5, -2), (-1, 1.5, -2)))  # wrong side, then back
    assert mission.active_index == 0
    feed(mission, path((-1, 1.5, -2), (5, -1.5, -2), (11.5, -1.5, -2)), t0_s=t)
    assert mission.active_index == 1


# --------------------------------------------------------------------------------------------
# Distances and turns


def test_forward_distance_is_counted_along_the_heading():
    mission = MissionManager([Stage("forward", {"distance_m": 5.0})])
    east = math.pi / 2
    t = feed(mission, line((0, 0, -2), (3, 0, -2)), yaw_rad=east)  # north is sideways here
    assert not mission.completed
    t = feed(mission, line((3, 0, -2), (3, 4.8, -2)), t0_s=t, yaw_rad=east)
    assert not mission.completed
    feed(mission, line((3, 4.8, -2), (3, 5.0, -2)), t0_s=t, yaw_rad=east)
    assert mission.completed


def test_lateral_left_counts_only_movement_to_the_left():
    mission = MissionManager([Stage("lateral", {"direction": "left", "distance_m": 3.0})])
    t = feed(mission, line((0, 0, -2), (0, 5, -2)))  # heading north, east is right
    assert not mission.completed
    feed(mission, line((0, 5, -2), (0, -3, -2)), t0_s=t)
    assert mission.completed


@pytest.mark.parametrize("maneuver, params, flown_ned", [
    ("forward", {"distance_m": 3.0}, (0.0, 3.0, 0.0)),  # east: where the camera looks after the turn
    ("lateral", {"distance_m": 3.0, "direction": "left"}, (3.0, 0.0, 0.0)),  # north: left of east
])
def test_a_stage_begun_mid_turn_is_measured_along_the_heading_it_is_flown_on(maneuver, params, flown_ned):
    """Issue 19 item 3: a stage that becomes active while the vehicle still turns (an orbit's
    committed plan turns it on for a second or two) was measured along the yaw at activation
    (north here) while its proposals fly where the camera looks once the turn is over (east):
    the stage never completed, and ``remaining`` asked every proposal for the whole distance."""
    mission = MissionManager([Stage(maneuver, params)])
    start = np.array([0.0, 0.0, -2.0])
    t = feed(mission, np.repeat(start[None], 51, axis=0), yaw_rad=np.linspace(0.0, math.pi / 2, 51))
    assert mission.remaining(start) == {"distance_m": pytest.approx(3.0)}  # turning in place counts nothing
    half = start + 0.5 * np.array(flown_ned)
    t = feed(mission, line(start, half), t0_s=t, yaw_rad=math.pi / 2)
    assert not mission.completed
    assert mission.remaining(half) == {"distance_m": pytest.approx(1.5)}
    assert mission.remaining(half + (0.2, 0.2, 0.0))["distance_m"] == pytest.approx(1.3)  # from a capture ahead
    feed(mission, line(half, start + np.array(flown_ned)), t0_s=t, yaw_rad=math.pi / 2)
    assert mission.completed


def test_sideways_motion_while_turning_towards_a_target_is_no_forward_progress():
    """The end of an orbit: the vehicle moves along the circle while the camera faces its centre,
    so none of that motion is forward; the yaw of each segment is its ends' mean (wrapped)."""
    mission = MissionManager([Stage("forward", {"distance_m": 1.0})])
    angles = np.linspace(0.0, 1.0, 101)  # an arc of radius 2 m about the origin, facing it
    p = np.column_stack([2.0 * np.cos(angles), 2.0 * np.sin(angles), np.full_like(angles, -2.0)])
    feed(mission, p, yaw_rad=np.array([_wrap_to_pi(a + math.pi) for a in angles]))
    assert not mission.completed
    assert mission.remaining(p[-1])["distance_m"] == pytest.approx(1.0, abs=1e-3)


def _wrap_to_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@pytest.mark.parametrize("maneuver, start_up_m, to_go_m", [("descend", 3.0, 1.0), ("ascend", 1.5, 0.5),
                                                            ("descend", 1.9, 0.01)])
def test_an_altitude_stage_asks_for_the_height_still_to_go(maneuver, start_up_m, to_go_m):
    """Found by the real-time soak: a descend to 2 m began 0.3-1 m above it asked every proposal
    for its whole horizon down (2.5 m), below the ground; the executor's floor refused each plan
    and the vehicle hovered on its fallback for ~37 s, 7 times in 30 min."""
    mission = MissionManager([Stage(maneuver, {"altitude_m": 2.0})])
    start = np.array([0.0, 0.0, -start_up_m])
    mission.update(0.0, start, 0.0)
    assert mission.remaining(start) == {"distance_m": pytest.approx(to_go_m)}
    T_w_c = np.eye(4)
    T_w_c[:3, 3] = start
    condition = RuleBasedRewriter().rewrite(None, mission, [], T_w_c)
    assert condition.params["distance_m"] == pytest.approx(to_go_m)
    assert scripted_condition(condition).params["distance_m"] == pytest.approx(to_go_m)


def test_ascend_to_an_altitude_and_rotate_by_an_angle():
    mission = MissionManager([
        Stage("ascend", {"altitude_m": 10.0}),
        Stage("rotate_in_place", {"direction": "right", "angle_rad": math.pi}, repetitions=2),
    ])
    t = feed(mission, line((0, 0, -2), (0, 0, -9.5)))
    assert mission.active_index == 0
    t = feed(mission, line((0, 0, -9.5), (0, 0, -10.0)), t0_s=t)
    assert mission.active_index == 1
    yaws = np.linspace(0.0, -2.0 * math.pi, 101)  # a full turn left does not count
    t = feed(mission, np.zeros((101, 3)) + (0, 0, -10), t0_s=t, yaw_rad=yaws)
    assert mission.repetitions_done == 0
    feed(mission, np.zeros((201, 3)) + (0, 0, -10), t0_s=t, yaw_rad=np.linspace(-2 * math.pi, 2 * math.pi, 201))
    assert mission.completed


# --------------------------------------------------------------------------------------------
# Rewriter


def random_camera_pose(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q, rng.uniform(-5.0, 5.0, 3)
    return T


def test_rewriter_keeps_target_side_and_remaining_repetitions():
    mission = MissionManager([
        Stage("orbit", {"target_w": TREE_W, "target_id": "tree", "direction": "left", "altitude_m": 2.0}, 3),
        Stage("pass_object", {"target_w": MAT_W, "target_id": "fan", "side": "left", "clearance_m": 2.0}),
    ], mission_id="m7")
    feed(mission, circle(TREE_W, 3.0, 1.2, clockwise=True))
    rewriter = RuleBasedRewriter()
    assert isinstance(rewriter, PromptRewriter)
    T = random_camera_pose(np.random.default_rng(5))
    condition = rewriter.rewrite(None, mission, [], T)
    assert (condition.maneuver, condition.mission_id, condition.stage_index) == ("orbit", "m7", 0)
    assert condition.params["target_id"] == "tree" and condition.params["direction"] == "left"
    assert condition.params["altitude_m"] == 2.0
    assert condition.params[REPETITIONS_REMAINING] == 2.0
    assert "target_w" not in condition.params
    expected = (np.linalg.inv(T) @ np.append(TREE_W, 1.0))[:3]
    np.testing.assert_allclose(condition.params["target_c"], expected, atol=1e-12)
    # Rewriting reads the mission, it does not move it on.
    rewriter.rewrite(None, mission, [condition], T)
    assert mission.active_index == 0 and mission.repetitions_done == 1 and mission.history == ()

    feed(mission, circle(TREE_W, 3.0, 1.8, clockwise=True, start_bearing_rad=math.pi + 1.2 * 2 * math.pi)[1:], t0_s=100.0)
    condition = rewriter.rewrite(None, mission, [condition], T)
    assert (condition.maneuver, condition.stage_index) == ("pass_object", 1)
    assert condition.params["side"] == "left" and condition.params["target_id"] == "fan"
    assert condition.params["clearance_m"] == 2.0 and condition.params[REPETITIONS_REMAINING] == 1.0


def test_an_orbit_keeps_the_circle_the_vehicle_joined_and_the_scripted_orbit_is_asked_for_it():
    # Joining from 2 m out: the distance grows to 3 m over the first 0.8 rad of bearing, then
    # stays. Until 1 rad is swept every proposal is asked for the distance 1.2 s ahead of the
    # stage's first request (at the velocity then); from then on for the mean distance over that
    # first radian.
    mission = MissionManager([orbit_stage(1, "left")])
    bearing = math.pi + np.linspace(0.0, 2.0, 201)  # "left" = clockwise from above: bearing grows
    distance = np.minimum(2.0 + (bearing - math.pi) / 0.8, 3.0)
    points = np.column_stack([TREE_W[0] + distance * np.cos(bearing), TREE_W[1] + distance * np.sin(bearing),
                              np.full(bearing.size, TREE_W[2])])
    rewriter = RuleBasedRewriter()
    T = np.eye(4)
    T[:3, :3] = R_W_C_NORTH
    feed(mission, points[:90])  # 0.89 rad swept
    T[:3, 3] = points[89]
    # The velocity over the last 0.3 s of samples (0.1 s apart), by hand.
    velocity = (points[89] - points[86]) / 0.3
    np.testing.assert_allclose(mission.velocity_ned(), velocity, atol=1e-12)
    offset = points[89, :2] - np.array(TREE_W[:2])
    radial = float(offset @ velocity[:2]) / np.linalg.norm(offset)
    entry = float(np.linalg.norm(offset)) + 1.2 * radial  # moving on at the radial speed for 1.2 s
    assert rewriter.rewrite(None, mission, [], T).params["radius_m"] == pytest.approx(entry, abs=1e-12)
    # On the 3 m circle by then, moving along it: the circle it is on (a straight line along the
    # tangent would have asked for a wider one).
    assert entry == pytest.approx(3.0, abs=0.01)
    T[:3, 3] = points[80]  # a later request elsewhere: the same circle, until joined
    assert rewriter.rewrite(None, mission, [], T).params["radius_m"] == pytest.approx(entry, abs=1e-12)
    feed(mission, points[90:], t0_s=9.0)
    joined = bearing <= math.pi + 1.0 + 1e-9
    steps = np.diff(bearing[joined])
    expected = float(np.sum(steps * distance[joined][1:]) / np.sum(steps))  # mean over the arc, by hand
    condition = rewriter.rewrite(None, mission, [], T)
    assert condition.params["radius_m"] == pytest.approx(expected, abs=0.011)  # one 0.01 rad sample
    assert expected == pytest.approx(2.6, abs=0.01)  # 0.8 rad at 2.5 m on average, 0.2 rad at 3 m
    reduced = scripted_condition(condition)
    assert reduced.params["radius_m"] == condition.params["radius_m"] and "target_c" in reduced.params
    assert ScriptedSource().request(None, 0.0, reduced).status == "ok"
    # A stage's own radius_m is the circle from the start.
    mission = MissionManager([Stage("orbit", {"target_w": TREE_W, "direction": "left", "radius_m": 2.5})])
    feed(mission, points[:10])
    assert rewriter.rewrite(None, mission, [], T).params["radius_m"] == 2.5


def test_rewriter_target_in_a_north_facing_camera_by_hand():
    mission = MissionManager([Stage("approach", {"target_w": (10.0, 2.0, 1.0), "target_id": "rock"})])
    T = np.eye(4)
    T[:3, :3] = R_W_C_NORTH
    condition = RuleBasedRewriter().rewrite(None, mission, [], T)
    # 10 m north = forward (z), 2 m east = right (x), 1 m below = down (y).
    assert condition.params["target_c"] == pytest.approx((2.0, 1.0, 10.0))


def test_scripted_source_takes_the_rewritten_condition_once_reduced_to_its_parameters():
    mission = two_stage_mission()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_W_C_NORTH, (0.0, 0.0, -2.0)
    condition = RuleBasedRewriter().rewrite(None, mission, [], T)
    with pytest.raises(InvalidArgumentError):
        ScriptedSource().request(None, 0.0, condition)  # it knows no target_id
    reduced = scripted_condition(condition)
    assert set(reduced.params) == {"target_c", "side", "down_c"} and reduced.stage_index == 0
    assert ScriptedSource().request(None, 0.0, reduced).status == "ok"


def test_rewriting_a_completed_mission_is_an_error():
    mission = MissionManager([Stage("forward", {"distance_m": 1.0})])
    feed(mission, line((0, 0, 0), (2, 0, 0)))
    assert mission.completed
    with pytest.raises(EmptyError):
        RuleBasedRewriter().rewrite(None, mission, [], np.eye(4))


# --------------------------------------------------------------------------------------------
# Bad inputs


def test_update_rejects_bad_samples():
    mission = MissionManager([orbit_stage()])
    mission.update(1.0, (0.0, 0.0, 0.0), 0.0)
    with pytest.raises(NotIncreasingError):
        mission.update(1.0, (0.0, 0.0, 0.0), 0.0)
    with pytest.raises(NotIncreasingError):
        mission.update(0.5, (0.0, 0.0, 0.0), 0.0)
    with pytest.raises(NonFiniteError):
        mission.update(2.0, (0.0, math.nan, 0.0), 0.0)
    with pytest.raises(NonFiniteError):
        mission.update(2.0, (0.0, 0.0, 0.0), math.inf)
    with pytest.raises(InvalidSizeError):
        mission.update(2.0, (0.0, 0.0), 0.0)


@pytest.mark.parametrize("maneuver, params, repetitions", [
    ("teleport", {}, 1),
    ("orbit", {"direction": "left"}, 1),  # no target
    ("orbit", {"target_c": (0.0, 0.0, 3.0), "direction": "left"}, 1),  # camera frame
    ("orbit", {"target_w": TREE_W, "direction": "up"}, 1),
    ("orbit", {"target_w": (1.0, 2.0), "direction": "left"}, 1),
    ("orbit", {"target_w": TREE_W, "direction": "left"}, 0),
    ("orbit", {"target_w": TREE_W, "direction": "left"}, True),
    ("pass_object", {"target_w": TREE_W, "side": "left"}, 2),
    ("pass_object", {"target_w": TREE_W, "side": "left", "colour": "red"}, 1),
    ("forward", {}, 1),  # no distance: it could never finish
    ("forward", {"distance_m": -1.0}, 1),
    ("ascend", {"distance_m": 1.0, "altitude_m": 5.0}, 1),
    ("land", {"target_w": MAT_W, "pad_radius_m": 0.0}, 1),
    ("approach", {"target_w": TREE_W, "standoff_m": -1.0}, 1),
])
def test_bad_stages_are_rejected(maneuver, params, repetitions):
    with pytest.raises(InvalidArgumentError):
        Stage(maneuver, params, repetitions)


def test_bad_missions_and_camera_poses_are_rejected():
    with pytest.raises(EmptyError):
        MissionManager([])
    with pytest.raises(InvalidArgumentError):
        MissionManager([Condition("forward")])
    with pytest.raises(NonFiniteError):
        Stage("orbit", {"target_w": (math.nan, 0.0, 0.0), "direction": "left"})
    mission = MissionManager([orbit_stage()])
    rewriter = RuleBasedRewriter()
    bad_rotation = np.eye(4)
    bad_rotation[0, 0] = 2.0
    with pytest.raises(NotRotationError):
        rewriter.rewrite(None, mission, [], bad_rotation)
    with pytest.raises(NotRotationError):
        rewriter.rewrite(None, mission, [], np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    with pytest.raises(InvalidSizeError):
        rewriter.rewrite(None, mission, [], np.eye(3))
    with pytest.raises(NonFiniteError):
        rewriter.rewrite(None, mission, [], np.full((4, 4), math.nan))
    with pytest.raises(InvalidArgumentError):
        rewriter.rewrite(None, "mission", [], np.eye(4))


def test_a_turn_in_place_holds_every_pose_where_it_is_told_and_keeps_the_yaws():
    from diffwam_exec import CameraExtrinsic, Pose, Proposal, lift_proposal
    from diffwam_exec.mission.rewriter import held_in_place

    poses = maneuver_poses("rotate_in_place", {"direction": "right", "angle_rad": 1.0})
    poses[:, 0, 3] += np.linspace(0.0, 0.4, 39)  # a model's drift during the turn
    T_w_b = np.eye(4)
    T_w_b[:3, 3] = [2.0, 1.0, -3.0]
    lifted = lift_proposal(Proposal(poses), CameraExtrinsic(), Pose(T_w_b), 0.0)
    turn = Stage("rotate_in_place", {"direction": "right", "angle_rad": 1.0})
    at_capture = held_in_place(turn, lifted)
    np.testing.assert_allclose(at_capture.p_w_bk, np.tile([2.0, 1.0, -3.0], (39, 1)), atol=1e-12)
    at_rest = held_in_place(turn, lifted, [2.6, 1.1, -3.0])  # where the committed plan comes to rest
    np.testing.assert_allclose(at_rest.p_w_bk, np.tile([2.6, 1.1, -3.0], (39, 1)), atol=1e-12)
    np.testing.assert_array_equal(at_rest.yaw_ned_rad, lifted.yaw_ned_rad)
    assert held_in_place(Stage("forward", {"distance_m": 5.0}), lifted, [2.6, 1.1, -3.0]) is lifted
