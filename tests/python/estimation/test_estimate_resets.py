"""The estimate-jump gate against a real EKF: a PX4 SIH flight's LOCAL_POSITION_NED (the demo
mission at 50 Hz on a busy 2-core machine, recorded by the executor's telemetry channel,
``data/px4_sih_local_position.npz``) replayed through the estimator, as it is and with resets and
outliers injected. No false jump on the real trace; a position reset becomes a frame offset that
keeps the estimate continuous; a velocity reset restarts the filter; an outlier is dropped."""

from __future__ import annotations

import os

import numpy as np
import pytest

from diffwam_exec.estimation.state_estimation import EstimatorConfig, StateEstimator

TRACE = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "px4_sih_local_position.npz")


@pytest.fixture(scope="module")
def trace():
    with np.load(TRACE) as data:
        return data["t_autopilot_s"].copy(), data["p_ned"].astype(float), data["v_ned"].astype(float)


def _replay(t, p, v, config=EstimatorConfig()):
    estimator = StateEstimator(config)
    estimates = []
    for k in range(t.shape[0]):
        if estimator.update_position_velocity(t[k], p[k], v[k]):
            estimates.append((t[k], estimator.estimate().s[:3].copy()))
    return estimator, estimates


def test_the_real_px4_trace_has_no_false_jump_and_a_wide_margin(trace):
    t, p, v = trace
    assert t.shape[0] > 3000 and np.ptp(np.linalg.norm(v, axis=1)) > 1.0  # a real flight, not a hover
    estimator, estimates = _replay(t, p, v)
    assert estimator.rejected["jump"] == 0 and estimator.resets == 0 and estimator.position_resets == 0
    assert estimator.accepted == t.shape[0]
    # The margin: consecutive messages agree with their velocities to 1.4 cm; the gate is 0.3 m.
    dt = np.diff(t)
    flying = dt < EstimatorConfig().max_gap_s
    mismatch = np.linalg.norm(p[1:] - (p[:-1] + 0.5 * (v[:-1] + v[1:]) * dt[:, None]), axis=1)[flying]
    assert mismatch.max() < EstimatorConfig().position_jump_m / 10


def test_an_injected_position_reset_becomes_a_frame_offset_and_the_estimate_never_jumps(trace):
    t, p, v = trace
    k = t.shape[0] // 2  # mid-orbit
    delta = np.array([0.8, -0.9, 0.1])
    shifted = p.copy()
    shifted[k:] += delta  # the autopilot's EKF moved its local frame
    estimator, estimates = _replay(t, shifted, v)
    assert estimator.position_resets == 1 and estimator.resets == 0
    assert estimator.reset_log[0].t_s == t[k]
    np.testing.assert_allclose(estimator.frame_offset_ned, delta, atol=0.01)
    _, reference = _replay(t, p, v)  # the same flight without the reset
    positions = np.array([e for _, e in estimates])
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert steps.max() < 0.1  # continuous: the reset is nowhere in the executor's frame
    truth = dict((round(time_s, 6), e) for time_s, e in reference)
    after = [(time_s, e) for time_s, e in estimates if time_s > t[k] + 1.0]
    assert max(np.linalg.norm(e - truth[round(time_s, 6)]) for time_s, e in after) < 0.02
    assert estimator.rejected["jump"] == EstimatorConfig().jump_confirm_count  # held back until confirmed


def test_an_injected_velocity_reset_restarts_the_filter(trace):
    t, p, v = trace
    k = t.shape[0] // 3
    dv = np.array([0.0, 1.2, 0.0])
    p2, v2 = p.copy(), v.copy()
    v2[k:] += dv
    p2[k:] += dv * (t[k:] - t[k - 1])[:, None]  # positions follow the new velocities
    estimator, _ = _replay(t, p2, v2)
    assert estimator.resets == 1 and estimator.position_resets == 0
    np.testing.assert_allclose(estimator.reset_log[0].delta_v_ned, dv, atol=0.05)


@pytest.mark.parametrize("size_m", [0.5, 2.0, 20.0])
def test_an_injected_outlier_is_dropped_and_changes_nothing(trace, size_m):
    t, p, v = trace
    k = 2 * t.shape[0] // 3
    bad = p.copy()
    bad[k] += np.array([size_m, 0.0, 0.0])
    estimator, estimates = _replay(t, bad, v)
    _, clean = _replay(t, p, v)
    assert estimator.rejected["jump"] == 1 and estimator.position_resets == 0 and estimator.resets == 0
    assert estimator.accepted == t.shape[0] - 1
    assert len(estimates) == len(clean) - 1
