"""Proposals stay level in the world from a tilted camera (issue: body tilt bent the mission on
ArduCopter). The rewriter tells the source where gravity is in the capture image (``down_c``, as a
model reads it from the horizon); the scripted source composes its maneuver in the camera's level
frame and expresses it in the true capture camera frame. Checked by lifting the proposals with
the tilted capture pose: altitude constant, the path along the body's heading, the orbit round
its target. A stabilised (gimbal) camera's B_T_C follows the body's tilt."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diffwam_exec.core.geometry import CameraExtrinsic, Pose, StabilisedCamera
from diffwam_exec.planning.lifting import lift_proposal
from diffwam_exec.mission.manager import MissionManager
from diffwam_exec.mission.rewriter import RuleBasedRewriter, ScriptedStageSource
from diffwam_exec.mission.stages import Stage
from diffwam_exec.sources import DOWN_C, STATUS_OK, Condition, ScriptedSource, level_frame


def _body(roll_rad: float, pitch_rad: float, yaw_rad: float, p=(3.0, -2.0, -2.0)) -> Pose:
    """W_T_B from ZYX Euler angles (NED, FRD)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad),
                              math.cos(yaw_rad), math.sin(yaw_rad))
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Pose.from_rotation_translation(Rz @ Ry @ Rx, p)


def _lifted(stage: Stage, body: Pose, extrinsic: CameraExtrinsic, level: bool = True):
    mission = MissionManager([stage], "level")
    T_w_c = body.matrix @ extrinsic.at(body, 10.0).T_b_c.matrix
    condition = RuleBasedRewriter().rewrite(None, mission, (), T_w_c)
    if not level:  # what the source did before it was told where gravity is
        condition = Condition(condition.maneuver, {k: v for k, v in condition.params.items() if k != DOWN_C})
    result = ScriptedStageSource(ScriptedSource(0)).request(None, 10.0, condition)
    assert result.status == STATUS_OK
    return lift_proposal(result.proposal, extrinsic.at(body, 10.0), body, 10.0)


TILTS = [(0.0, math.radians(25.0)), (0.0, math.radians(-25.0)), (math.radians(25.0), 0.0),
         (math.radians(-20.0), math.radians(15.0))]
MOUNTS = [CameraExtrinsic(), CameraExtrinsic.forward(math.radians(30.0), (0.1, 0.0, 0.05))]


@pytest.mark.parametrize("roll, pitch", TILTS)
@pytest.mark.parametrize("mount", MOUNTS, ids=["forward", "pitched-30"])
def test_forward_from_a_tilted_capture_is_level_and_along_the_heading(roll, pitch, mount):
    yaw = 0.7
    body = _body(roll, pitch, yaw)
    lifted = _lifted(Stage("forward", {"distance_m": 4.0}), body, mount)
    p = lifted.p_w_bk
    assert np.max(np.abs(p[:, 2] - p[0, 2])) < 1e-9  # level: no climb, no descent
    travel = p[-1, :2] - p[0, :2]
    assert np.linalg.norm(travel) == pytest.approx(4.0, abs=1e-6)
    # Along where the camera looks, projected on the ground: the body's heading unless a camera
    # pitched down is also rolled sideways (then the image centre is off to that side).
    optical_axis_w = body.R @ mount.T_b_c.R[:, 2]
    assert math.atan2(travel[1], travel[0]) == pytest.approx(math.atan2(optical_axis_w[1], optical_axis_w[0]),
                                                             abs=1e-9)
    if roll == 0.0 or mount == CameraExtrinsic():
        assert math.atan2(travel[1], travel[0]) == pytest.approx(yaw, abs=1e-9)
        assert np.allclose(lifted.yaw_ned_rad, yaw, atol=1e-9)


@pytest.mark.parametrize("roll, pitch", TILTS)
def test_an_orbit_and_a_pass_from_a_tilted_capture_stay_at_the_capture_height(roll, pitch):
    body = _body(roll, pitch, 0.0, p=(0.0, 0.0, -2.0))
    tree = (5.0, 1.0, -2.0)
    orbit = _lifted(Stage("orbit", {"target_w": tree, "direction": "left"}), body, CameraExtrinsic())
    radius = np.hypot(orbit.p_w_bk[:, 0] - tree[0], orbit.p_w_bk[:, 1] - tree[1])
    assert np.ptp(radius) < 1e-9 and radius[0] == pytest.approx(math.hypot(5.0, 1.0))
    assert np.max(np.abs(orbit.p_w_bk[:, 2] + 2.0)) < 1e-9
    passing = _lifted(Stage("pass_object", {"target_w": tree, "side": "left"}), body, CameraExtrinsic())
    assert np.max(np.abs(passing.p_w_bk[:, 2] + 2.0)) < 1e-9
    clearance = np.hypot(passing.p_w_bk[:, 0] - tree[0], passing.p_w_bk[:, 1] - tree[1])
    assert clearance.min() >= 1.5 - 1e-6  # the default clearance, measured level in the world


def test_without_the_gravity_direction_a_25_degree_pitch_bends_forward_off_the_level():
    """The check above can fail: the old source, blind to the tilt, climbs along the optical axis."""
    lifted = _lifted(Stage("forward", {"distance_m": 4.0}), _body(0.0, math.radians(25.0), 0.0), CameraExtrinsic(),
                     level=False)
    assert -(lifted.p_w_bk[-1, 2] - lifted.p_w_bk[0, 2]) == pytest.approx(4.0 * math.sin(math.radians(25.0)), abs=1e-6)


def test_descend_and_land_go_along_gravity_from_a_tilted_capture():
    body = _body(math.radians(10.0), math.radians(25.0), 1.0, p=(0.0, 0.0, -3.0))
    down = _lifted(Stage("descend", {"distance_m": 1.0}), body, CameraExtrinsic())
    assert np.allclose(down.p_w_bk[:, :2], down.p_w_bk[0, :2], atol=1e-9)
    assert down.p_w_bk[-1, 2] - down.p_w_bk[0, 2] == pytest.approx(1.0, abs=1e-6)
    pad = (0.5, 0.3, 0.0)
    land = _lifted(Stage("land", {"target_w": pad}), body, CameraExtrinsic())
    assert np.allclose(land.p_w_bk[-1, :2], pad[:2], atol=1e-6)  # over the pad (the descent takes longer than 5 s)
    assert np.all(np.diff(land.p_w_bk[:, 2]) >= -1e-12) and land.p_w_bk[-1, 2] > land.p_w_bk[0, 2] + 1.0


def test_the_rewriter_gives_world_down_in_the_capture_camera_frame_and_the_level_frame_is_a_rotation():
    body = _body(0.3, -0.4, 2.0)
    extrinsic = CameraExtrinsic.forward(0.5)
    T_w_c = body.matrix @ extrinsic.T_b_c.matrix
    condition = RuleBasedRewriter().rewrite(None, MissionManager([Stage("forward", {"distance_m": 2.0})], "m"), (), T_w_c)
    down_c = np.array(condition.params[DOWN_C])
    assert np.allclose(T_w_c[:3, :3] @ down_c, [0.0, 0.0, 1.0], atol=1e-12)
    R_c_g = level_frame(down_c)
    assert np.allclose(R_c_g.T @ R_c_g, np.eye(3), atol=1e-12) and np.linalg.det(R_c_g) == pytest.approx(1.0)
    assert np.allclose(R_c_g[:, 1], down_c) and abs(R_c_g[:, 2] @ down_c) < 1e-12
    assert np.allclose(level_frame([0.0, 1.0, 0.0]), np.eye(3))
    straight_down = level_frame([0.0, 0.0, 1.0])  # a camera looking at the ground: image up is forward
    assert np.allclose(straight_down[:, 2], [0.0, -1.0, 0.0])
    with pytest.raises(ValueError, match="down_c"):
        level_frame([0.0, 0.0, 0.0])


@pytest.mark.parametrize("roll, pitch", TILTS)
def test_a_stabilised_camera_stays_level_with_the_body_heading(roll, pitch):
    yaw = -1.2
    body = _body(roll, pitch, yaw)
    camera = StabilisedCamera(math.radians(20.0), (0.1, 0.0, 0.0))
    T_w_c = body.matrix @ camera.at(body).T_b_c.matrix
    level = _body(0.0, 0.0, yaw).matrix @ CameraExtrinsic.forward(math.radians(20.0)).T_b_c.matrix
    assert np.allclose(T_w_c[:3, :3], level[:3, :3], atol=1e-12)  # the gimbal cancels the tilt
    assert np.allclose(T_w_c[:3, 3], body.p + body.R @ np.array([0.1, 0.0, 0.0]))  # lever arm on the body
    assert CameraExtrinsic().at(body) is not None and CameraExtrinsic().at(body) == CameraExtrinsic()


def _quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _rot_z(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def _rot_y(a: float) -> np.ndarray:
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


@pytest.mark.parametrize("roll, pitch", TILTS)
def test_a_gimbal_camera_takes_b_t_c_from_the_reported_attitude_in_either_yaw_frame(roll, pitch):
    from diffwam_exec.core.geometry import GIMBAL_YAW_IN_EARTH_FRAME, GIMBAL_YAW_IN_VEHICLE_FRAME, GimbalCamera

    body = _body(roll, pitch, 1.1)
    gimbal_ned = _rot_z(0.8) @ _rot_y(-math.radians(20.0))  # looking at bearing 0.8 rad, 20 degrees down
    earth = GimbalCamera((0.1, 0.0, 0.0))
    earth.add(9.95, _quaternion_wxyz(gimbal_ned), GIMBAL_YAW_IN_EARTH_FRAME)
    T_w_c = body.matrix @ earth.at(body, 10.0).T_b_c.matrix
    R_B_C_FORWARD = CameraExtrinsic().T_b_c.R
    np.testing.assert_allclose(T_w_c[:3, :3], gimbal_ned @ R_B_C_FORWARD, atol=1e-12)  # the body's tilt cancelled
    np.testing.assert_allclose(T_w_c[:3, 3], body.p + body.R @ [0.1, 0.0, 0.0], atol=1e-12)
    vehicle = GimbalCamera()
    vehicle.add(10.0, _quaternion_wxyz(_rot_y(-math.radians(20.0))), GIMBAL_YAW_IN_VEHICLE_FRAME)  # straight ahead
    T_w_c = body.matrix @ vehicle.at(body, 10.0).T_b_c.matrix
    np.testing.assert_allclose(T_w_c[:3, :3], _rot_z(1.1) @ _rot_y(-math.radians(20.0)) @ R_B_C_FORWARD, atol=1e-12)
    # The proposals from that capture stay level too.
    lifted = _lifted(Stage("forward", {"distance_m": 4.0}), body, vehicle)
    assert np.max(np.abs(lifted.p_w_bk[:, 2] - lifted.p_w_bk[0, 2])) < 1e-9


def test_a_gimbal_camera_without_a_recent_report_is_an_error_and_the_flags_choose_the_frame():
    from diffwam_exec.errors import OutOfRangeError
    from diffwam_exec.core.geometry import GimbalCamera, gimbal_yaw_in_earth_frame

    gimbal = GimbalCamera(max_age_s=0.2)
    with pytest.raises(OutOfRangeError, match="no gimbal attitude"):
        gimbal.at(_body(0.0, 0.0, 0.0), 1.0)
    gimbal.add(1.0, [1.0, 0.0, 0.0, 0.0], 0)
    gimbal.at(_body(0.0, 0.0, 0.0), 1.15)
    with pytest.raises(OutOfRangeError, match="within 0.2 s"):
        gimbal.at(_body(0.0, 0.0, 0.0), 1.5)
    with pytest.raises(ValueError):
        gimbal.add(1.1, [0.0, 0.0, 0.0, 0.0], 0)
    assert gimbal_yaw_in_earth_frame(64) and not gimbal_yaw_in_earth_frame(32)
    assert gimbal_yaw_in_earth_frame(16) and not gimbal_yaw_in_earth_frame(0)  # YAW_LOCK, the old rule
