"""The estimator against a plain numpy Kalman filter, and its handling of bad telemetry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diffwam_exec.estimation.state_estimation import EstimatorConfig, StateEstimator


def truth(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A vehicle circling at 4 m/s (radius 8 m) while climbing at 0.5 m/s."""
    w = 0.5
    p = np.array([8 * math.cos(w * t), 8 * math.sin(w * t), -10.0 - 0.5 * t])
    v = np.array([-8 * w * math.sin(w * t), 8 * w * math.cos(w * t), -0.5])
    a = np.array([-8 * w * w * math.cos(w * t), -8 * w * w * math.sin(w * t), 0.0])
    return p, v, a


def yaw_quaternion(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def numpy_kalman(times, measurements, config: EstimatorConfig):
    """The same constant-acceleration filter written out: F, Q of white jerk, H = [I6 0]."""
    x = np.concatenate([measurements[0], np.zeros(3)])
    P = np.zeros((9, 9))
    P[:3, :3] = np.eye(3) * config.position_std_m**2
    P[3:6, 3:6] = np.eye(3) * config.velocity_std_m_s**2
    P[6:, 6:] = np.eye(3) * config.initial_acceleration_std_m_s2**2
    R = np.diag([config.position_std_m**2] * 3 + [config.velocity_std_m_s**2] * 3)
    H = np.hstack([np.eye(6), np.zeros((6, 3))])
    q = config.jerk_noise_psd
    for k in range(1, len(times)):
        h = times[k] - times[k - 1]
        F1 = np.array([[1, h, h * h / 2], [0, 1, h], [0, 0, 1]])
        Q1 = q * np.array([[h**5 / 20, h**4 / 8, h**3 / 6], [h**4 / 8, h**3 / 3, h**2 / 2], [h**3 / 6, h**2 / 2, h]])
        F = np.kron(F1, np.eye(3))
        Q = np.kron(Q1, np.eye(3))
        x = F @ x
        P = F @ P @ F.T + Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (measurements[k] - H @ x)
        P = (np.eye(9) - K @ H) @ P
    return x, P


def test_estimate_equals_a_numpy_kalman_filter_and_tracks_the_truth():
    rng = np.random.default_rng(3)
    # White noise of the filter's own size on every message (an autopilot's EKF output is far
    # smoother): the jump test, which compares consecutive messages, is widened out of the way.
    config = EstimatorConfig(position_jump_m=2.0, velocity_jump_m_s=2.0)
    estimator = StateEstimator(config)
    times = np.cumsum(rng.uniform(0.01, 0.05, size=400))  # irregular 20-100 Hz telemetry
    measurements = []
    errors = []
    for t in times:
        p, v, _ = truth(t)
        z = np.concatenate([p + rng.normal(scale=config.position_std_m, size=3),
                            v + rng.normal(scale=config.velocity_std_m_s, size=3)])
        measurements.append(z)
        assert estimator.update_position_velocity(t, z[:3], z[3:], t_received_s=t + 0.01)
        p_true, v_true, a_true = truth(t)
        errors.append(estimator.estimate().s - np.concatenate([p_true, v_true, a_true]))
    x, P = numpy_kalman(times, measurements, config)
    estimate = estimator.estimate()
    assert estimate.t_s == times[-1]
    np.testing.assert_allclose(estimate.s, x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(estimate.P, P, rtol=1e-9, atol=1e-12)
    # Consistent: errors of the second half stay mostly within 3 sigma of the reported covariance.
    sigma = np.sqrt(np.diag(estimate.P))
    late = np.abs(np.array(errors[200:]))
    assert np.mean(late <= 3 * sigma) > 0.95
    assert estimator.accepted == 400 and not estimator.rejected


def test_out_of_order_stale_and_non_finite_are_rejected_and_counted():
    estimator = StateEstimator()
    p, v, _ = truth(0.0)
    assert estimator.update_position_velocity(1.0, p, v, t_received_s=1.01)
    before = estimator.estimate()
    assert not estimator.update_position_velocity(0.9, p, v, t_received_s=1.02)   # out of order
    assert not estimator.update_position_velocity(1.0, p, v, t_received_s=1.02)   # same time again
    assert not estimator.update_position_velocity(1.1, p, v, t_received_s=1.6)    # 0.5 s late: stale
    assert not estimator.update_position_velocity(1.2, p, v, t_received_s=1.1)    # from the future
    assert not estimator.update_position_velocity(1.3, [np.nan, 0, 0], v)
    assert not estimator.update_attitude(1.3, [np.inf, 0, 0, 1])
    assert not estimator.update_attitude(1.3, [0, 0, 0, 0])                       # not a rotation
    assert estimator.rejected == {"out_of_order": 2, "stale": 2, "non_finite": 2, "invalid_attitude": 1}
    after = estimator.estimate()
    assert after.t_s == before.t_s
    np.testing.assert_array_equal(after.s, before.s)


def test_a_gap_is_reported_as_estimate_loss_and_the_filter_restarts():
    config = EstimatorConfig(max_gap_s=0.5)
    estimator = StateEstimator(config)
    assert estimator.estimate() is None and estimator.estimate_lost(0.0)
    for t in np.arange(0.0, 1.0, 0.02):
        p, v, _ = truth(t)
        estimator.update_position_velocity(t, p, v)
    assert not estimator.estimate_lost(1.0)
    assert estimator.estimate_lost(1.5)
    p, v, _ = truth(2.0)
    estimator.update_position_velocity(2.0, p + 1.0, v)
    assert estimator.estimate_losses == 1
    restarted = estimator.estimate()
    np.testing.assert_allclose(restarted.s[:3], p + 1.0)  # started afresh, not predicted across the gap
    np.testing.assert_allclose(np.diag(restarted.P)[:3], config.position_std_m**2)


def test_it_feeds_the_pose_history_with_attitude_and_filtered_position():
    estimator = StateEstimator()
    for k, t in enumerate(np.arange(0.0, 2.0, 0.02)):
        p, v, _ = truth(t)
        yaw = 0.5 * t + math.pi / 2
        if k % 2 == 0:  # attitude at half the position rate, slightly earlier
            estimator.update_attitude(t - 0.001, yaw_quaternion(yaw))
        estimator.update_position_velocity(t, p, v)
    assert estimator.pose_samples == 100 and estimator.pose_samples_without_attitude == 0
    T = estimator.pose_history.at(1.5)
    expected_yaw = 0.5 * 1.5 + math.pi / 2
    assert math.atan2(T[1, 0], T[0, 0]) == pytest.approx(expected_yaw, abs=0.02)
    np.testing.assert_allclose(T[:3, 3], truth(1.5)[0], atol=0.05)
    # Without fresh attitude no pose is invented.
    estimator.update_position_velocity(2.5, *truth(2.5)[:2])
    assert estimator.pose_samples_without_attitude == 1


def test_odometry_updates_both():
    estimator = StateEstimator()
    p, v, _ = truth(0.3)
    assert estimator.update_odometry(0.3, p, yaw_quaternion(0.2), v)
    assert len(estimator.pose_history) == 1


def test_config_is_validated():
    with pytest.raises(ValueError, match="max_gap_s"):
        EstimatorConfig(max_gap_s=0.0)
    with pytest.raises(ValueError, match="position_std_m"):
        EstimatorConfig(position_std_m=float("nan"))


def test_a_single_jump_is_rejected_and_a_persistent_one_becomes_a_frame_offset():
    config = EstimatorConfig()
    estimator = StateEstimator(config)
    times = np.arange(0.0, 1.0, 0.02)
    for t in times:
        p, v, _ = truth(t)
        assert estimator.update_position_velocity(t, p, v)
    before = estimator.estimate()
    p, v, _ = truth(1.0)
    assert not estimator.update_position_velocity(1.0, p + [5.0, 0.0, 0.0], v)  # one outlier
    assert estimator.rejected["jump"] == 1
    np.testing.assert_array_equal(estimator.estimate().s, before.s)  # untouched
    assert estimator.update_position_velocity(1.02, *truth(1.02)[:2])  # the next good one is fine
    assert estimator.position_resets == 0
    # An EKF reset upstream: every sample from now on is 3 m east, in the autopilot's frame.
    new_times = np.arange(1.04, 1.2, 0.02)
    accepted = [estimator.update_position_velocity(t, truth(t)[0] + [0.0, 3.0, 0.0], truth(t)[1]) for t in new_times]
    assert accepted[:config.jump_confirm_count] == [False] * config.jump_confirm_count
    assert all(accepted[config.jump_confirm_count:])
    assert estimator.position_resets == 1 and estimator.resets == 0
    np.testing.assert_allclose(estimator.frame_offset_ned, [0.0, 3.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(estimator.reset_log[0].delta_p_ned, [0.0, 3.0, 0.0], atol=1e-5)
    # The estimate stays in the executor's frame: no jump, where the vehicle really is.
    np.testing.assert_allclose(estimator.estimate().s[:3], truth(new_times[-1])[0], atol=0.05)
    assert estimator.estimate().t_s == pytest.approx(new_times[-1])
