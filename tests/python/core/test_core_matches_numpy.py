"""The core's results equal the independent numpy reference within 1e-12 on random inputs."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import reference as ref
from diffwam_exec import PoseHistory, core
from strategies import poses, proposals, rotations

TOL = dict(rtol=1e-12, atol=1e-12)
MANY = settings(max_examples=2000, deadline=None)


@MANY
@given(poses(), poses())
def test_compose(T_a_b, T_b_c):
    np.testing.assert_allclose(core.se3_compose(T_a_b, T_b_c), T_a_b @ T_b_c, **TOL)


@MANY
@given(poses())
def test_inverse(T):
    inv = core.se3_inverse(T)
    np.testing.assert_allclose(inv, ref.inverse(T), **TOL)
    np.testing.assert_allclose(inv @ T, np.eye(4), **TOL)


@MANY
@given(poses(), rotations(max_angle=np.pi - 1e-2), st.floats(-10, 10), st.floats(0.0, 1.0))
def test_interpolate(T0, R_rel, shift, alpha):
    T1 = T0 @ ref.make_pose(R_rel, np.array([shift, -2 * shift, 0.5]))
    np.testing.assert_allclose(core.se3_interpolate(T0, T1, alpha), ref.interpolate(T0, T1, alpha), **TOL)


@settings(max_examples=500, deadline=None)
@given(poses(), rotations(max_angle=np.pi - 1e-2), st.floats(0.0, 1.0))
def test_interpolate_matches_scipy_slerp(T0, R_rel, alpha):
    from scipy.spatial.transform import Slerp

    T1 = T0 @ ref.make_pose(R_rel, np.zeros(3))
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))
    np.testing.assert_allclose(core.se3_interpolate(T0, T1, alpha)[:3, :3], slerp([alpha]).as_matrix()[0], atol=1e-12)


@MANY
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 1e-3),
       st.floats(1e-3, 1e3))
def test_quaternion_to_rotation(q, scale):
    q = np.array(q) * scale
    np.testing.assert_allclose(core.so3_from_quaternion(q), ref.quaternion_to_rotation(q), **TOL)


@MANY
@given(rotations())
def test_rotation_to_quaternion(R):
    q = core.so3_to_quaternion(R)
    assert q[0] >= 0.0
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, **TOL)
    np.testing.assert_allclose(ref.quaternion_to_rotation(q), R, **TOL)
    expected = Rotation.from_matrix(R).as_quat(scalar_first=True)
    expected = expected if expected[0] >= 0 else -expected
    np.testing.assert_allclose(q, expected, atol=1e-12)


@MANY
@given(poses())
def test_yaw_ned(T):
    np.testing.assert_allclose(core.se3_yaw_ned(T), ref.yaw_ned(T[:3, :3]), **TOL)


@MANY
@given(poses(), poses(), proposals())
def test_lifting(T_w_b, T_b_c, T_cn_ck):
    T_w_ck, T_w_bk, yaw = core.lift_proposal_arrays(T_w_b, T_b_c, T_cn_ck)
    ref_w_ck, ref_w_bk, ref_yaw = ref.lift(T_w_b, T_b_c, T_cn_ck)
    np.testing.assert_allclose(T_w_ck, ref_w_ck, **TOL)
    np.testing.assert_allclose(T_w_bk, ref_w_bk, **TOL)
    # yaw is an angle: compare on the circle (atan2's branch cut at +-pi).
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - ref_yaw))), 0.0, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_pose_history_interpolation(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    times = np.cumsum(rng.uniform(0.001, 0.1, size=n)) + rng.uniform(-100, 100)
    samples = [ref.make_pose(ref.rodrigues(rng.normal(size=3)), rng.uniform(-50, 50, 3)) for _ in range(n)]
    # Keep consecutive samples less than pi apart so the short-arc slerp is unambiguous.
    for i in range(1, n):
        step = ref.rodrigues(rng.normal(size=3) * 0.3)
        samples[i] = ref.make_pose(samples[i - 1][:3, :3] @ step, samples[i][:3, 3])
    history = PoseHistory(capacity=64, tolerance_s=0.0)
    history.push_many(times, np.stack(samples))
    for t in rng.uniform(times[0], times[-1], size=20):
        i = int(np.searchsorted(times, t, side="right")) - 1
        i = min(i, n - 2)
        alpha = (t - times[i]) / (times[i + 1] - times[i])
        np.testing.assert_allclose(history.at(t), ref.interpolate(samples[i], samples[i + 1], alpha), **TOL)
    for i in range(n):  # the samples themselves come back exactly
        np.testing.assert_array_equal(history.at(times[i]), samples[i])


@settings(max_examples=500, deadline=None)
@given(poses(), poses(), proposals())
def test_lifter_matches_the_per_call_lifting_and_numpy(T_w_b, T_b_c, T_cn_ck):
    lifter = core.ProposalLifter(T_b_c)
    T_w_ck, T_w_bk, yaw = lifter.lift(T_w_b, T_cn_ck)
    per_call = core.lift_proposal_arrays(T_w_b, T_b_c, T_cn_ck)
    for ours, theirs in zip((T_w_ck, T_w_bk, yaw), per_call):
        np.testing.assert_array_equal(ours, theirs)
    ref_w_ck, ref_w_bk, _ = ref.lift(T_w_b, T_b_c, T_cn_ck)
    np.testing.assert_allclose(T_w_bk, ref_w_bk, **TOL)
    block = lifter.lift_block(T_w_b, T_cn_ck)  # the documented layout
    np.testing.assert_array_equal(block[: 16 * 39].reshape(39, 4, 4), T_w_ck)
    np.testing.assert_array_equal(block[32 * 39 :], yaw)


def test_the_lifters_views_share_one_fresh_block_per_call():
    """As documented: one block per call, the three views in it, nothing shared between calls."""
    lifter = core.ProposalLifter(np.eye(4))
    T_cn_ck = np.tile(np.eye(4), (39, 1, 1))
    T_cn_ck[:, 0, 3] = np.linspace(0.0, 5.0, 39)
    first = lifter.lift(np.eye(4), T_cn_ck)
    kept = [array.copy() for array in first]
    assert first[0].base is first[1].base is first[2].base
    second = lifter.lift(np.eye(4), T_cn_ck + 0.0)
    assert not any(np.shares_memory(a, b) for a in first for b in second)
    for array in second:
        array[...] = 0.0  # writing this call's result leaves the earlier one alone
    for array, copy in zip(first, kept):
        np.testing.assert_array_equal(array, copy)
