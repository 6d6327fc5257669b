"""Pose, CameraExtrinsic, Proposal and lifting through the public types, on known cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

import reference as ref
from diffwam_exec import CameraExtrinsic, Pose, PoseHistory, Proposal, lift_proposal, lift_proposal_at_capture
from diffwam_exec.core.geometry import R_B_C_FORWARD
from diffwam_exec.sim.lifting_demo import CircleFlight, synthetic_arc_proposal


def rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_pose_is_validated_immutable_and_composes():
    T = Pose.from_rotation_translation(rot_z(0.5), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        T.matrix[0, 3] = 5.0
    np.testing.assert_allclose((T @ T.inverse()).matrix, np.eye(4), atol=1e-15)
    assert T.yaw_ned == pytest.approx(0.5)
    q = T.quaternion_wxyz
    np.testing.assert_allclose(q, [math.cos(0.25), 0, 0, math.sin(0.25)], atol=1e-15)
    np.testing.assert_allclose(Pose.from_quaternion(2 * q, T.p).matrix, T.matrix, atol=1e-15)
    mid = Pose.identity().interpolate(T, 0.5)
    np.testing.assert_allclose(mid.matrix, ref.make_pose(rot_z(0.25), [0.5, 1.0, 1.5]), atol=1e-15)
    assert T == Pose(T.matrix) and hash(T) == hash(Pose(T.matrix))


def test_default_extrinsic_is_a_forward_camera():
    B_T_C = CameraExtrinsic().T_b_c
    # The optical axis (camera z) is body forward (x); camera down (y) is body down (z).
    np.testing.assert_array_equal(B_T_C.R @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_array_equal(B_T_C.R @ [0, 1, 0], [0, 0, 1])
    np.testing.assert_array_equal(B_T_C.p, [0, 0, 0])


def test_pitched_down_camera_looks_forward_and_down():
    B_T_C = CameraExtrinsic.forward(pitch_down_rad=math.radians(30), lever_arm_b_m=(0.1, 0.0, 0.05)).T_b_c
    np.testing.assert_allclose(B_T_C.R @ [0, 0, 1], [math.cos(math.radians(30)), 0, 0.5], atol=1e-15)
    np.testing.assert_array_equal(B_T_C.p, [0.1, 0.0, 0.05])


def test_lifting_uses_the_capture_time_pose():
    flight = CircleFlight()
    history = PoseHistory(capacity=1024, tolerance_s=0.01)
    times = np.arange(0.0, 12.0, 0.02)
    history.push_many(times, np.stack([flight.T_w_b(t) for t in times]))
    proposal = synthetic_arc_proposal()
    extrinsic = CameraExtrinsic.forward(lever_arm_b_m=(0.1, 0.0, 0.0))
    t_n = 10.011  # between two telemetry samples
    lifted = lift_proposal_at_capture(proposal, extrinsic, history, t_n)
    # The first body reference is the body pose at capture (interpolated), not any later one.
    np.testing.assert_allclose(lifted.T_w_bk[0], flight.T_w_b(t_n), atol=2e-4)  # chord vs arc of 0.02 s
    np.testing.assert_allclose(lifted.times_s, t_n + proposal.delta_s, rtol=0, atol=1e-12)
    ref_w_ck, ref_w_bk, ref_yaw = ref.lift(history.at(t_n), extrinsic.T_b_c.matrix, proposal.poses_cn_ck)
    np.testing.assert_allclose(lifted.T_w_bk, ref_w_bk, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lifted.p_w_bk, ref_w_bk[:, :3, 3], rtol=1e-12, atol=1e-12)
    assert len(lifted) == 39
    with pytest.raises(ValueError):
        lifted.T_w_bk[0, 0, 0] = 0.0
    # A capture time the history does not cover is an error, not an extrapolation.
    from diffwam_exec import OutOfRangeError

    with pytest.raises(OutOfRangeError):
        lift_proposal_at_capture(proposal, extrinsic, history, 13.0)


def test_forward_camera_proposal_moves_along_heading():
    poses = np.repeat(np.eye(4)[None], 39, axis=0)
    poses[:, 2, 3] = np.linspace(0, 5, 39)  # 1 m/s along the optical axis
    heading = math.radians(135)
    W_T_B = Pose.from_rotation_translation(rot_z(heading), [3.0, 4.0, -20.0])
    lifted = lift_proposal(Proposal(poses), CameraExtrinsic(), W_T_B, t_capture_s=100.0)
    np.testing.assert_allclose(
        lifted.p_w_bk[-1], [3 + 5 * math.cos(heading), 4 + 5 * math.sin(heading), -20.0], atol=1e-12
    )
    np.testing.assert_allclose(lifted.yaw_ned_rad, heading, atol=1e-15)
    assert lifted.times_s[-1] == pytest.approx(105.0)
