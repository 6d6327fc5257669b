"""Phi (eq:prospective_state) against a numeric integration of the same model (solve_ivp)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from diffwam_exec.core import Reference
from diffwam_exec.errors import InvalidArgumentError, OutOfRangeError, ResultOverflowError
from diffwam_exec.planning.trajectory import TrackingModel, phi


def committed_reference(seed: int = 0) -> Reference:
    rng = np.random.default_rng(seed)
    t = np.linspace(10.0, 20.0, 21)
    return Reference.cubic_spline(t, np.cumsum(rng.normal(size=(21, 3)), axis=0), np.linspace(0.0, 1.0, 21))


def integrate(model: TrackingModel, error0: np.ndarray, P0: np.ndarray, horizon: float):
    """Integrates de/dt = A e and dP/dt = F P + P F^T + W for the full 9-state numerically."""
    F = np.zeros((9, 9))
    W = np.zeros((9, 9))
    for axis in range(3):
        index = [axis, 3 + axis, 6 + axis]
        F[np.ix_(index, index)] = model.error_dynamics[axis]
        W[6 + axis, 6 + axis] = model.jerk_noise_psd[axis]

    def rhs(_, y):
        e, P = y[:9], y[9:].reshape(9, 9)
        return np.concatenate([F @ e, (F @ P + P @ F.T + W).ravel()])

    solution = solve_ivp(rhs, (0.0, horizon), np.concatenate([error0, P0.ravel()]), method="DOP853",
                         rtol=1e-13, atol=1e-15)
    return solution.y[:9, -1], solution.y[9:, -1].reshape(9, 9)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_phi_equals_numeric_integration(seed):
    rng = np.random.default_rng(seed)
    model = TrackingModel.second_order(omega_rad_s=rng.uniform(0.5, 4.0, 3), zeta=rng.uniform(0.3, 1.5, 3),
                                       accel_lag_s=rng.uniform(0.05, 0.5, 3), jerk_noise_psd=rng.uniform(0.0, 2.0, 3))
    reference = committed_reference(seed % 7)
    t_s = rng.uniform(10.0, 15.0)
    horizon = rng.uniform(0.0, 4.0)
    error0 = rng.normal(size=9)  # metres, m/s, m/s^2 errors of order one
    L = rng.normal(size=(9, 9)) * 0.1
    P0 = L @ L.T
    s0 = reference.evaluate(t_s)[:9] + error0
    predicted = phi(s0, P0, t_s, reference, model, t_s + horizon)
    expected_error, expected_P = integrate(model, error0, P0, horizon)
    np.testing.assert_allclose(predicted.s, reference.evaluate(t_s + horizon)[:9] + expected_error, rtol=0, atol=1e-9)
    np.testing.assert_allclose(predicted.P, expected_P, rtol=0, atol=1e-9)


def test_zero_horizon_returns_the_state_and_zero_error_stays_on_the_reference():
    reference = committed_reference()
    model = TrackingModel.second_order()
    s = reference.evaluate(12.0)[:9] + np.arange(9) * 0.1
    P = np.diag(np.arange(1.0, 10.0))
    same = phi(s, P, 12.0, reference, model, 12.0)
    np.testing.assert_allclose(same.s, s, rtol=0, atol=1e-15)
    np.testing.assert_allclose(same.P, P, rtol=0, atol=1e-15)
    on = phi(reference.evaluate(12.0)[:9], P, 12.0, reference, model, 15.5)
    np.testing.assert_allclose(on.s, reference.evaluate(15.5)[:9], atol=1e-12)


def test_error_decays_and_uncertainty_settles():
    reference = committed_reference()
    model = TrackingModel.second_order(jerk_noise_psd=0.2)
    error = np.array([2.0, -1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    s = reference.evaluate(10.0)[:9] + error
    late = phi(s, np.eye(9), 10.0, reference, model, 19.0)
    assert np.linalg.norm(late.s - reference.evaluate(19.0)[:9]) < 1e-3 * np.linalg.norm(error)
    assert np.all(np.linalg.eigvalsh(late.P) > 0) and np.trace(late.P) < np.trace(np.eye(9))


def test_bad_inputs():
    reference = committed_reference()
    model = TrackingModel.second_order()
    s = reference.evaluate(12.0)[:9]
    with pytest.raises(InvalidArgumentError, match="horizon"):
        phi(s, np.eye(9), 12.0, reference, model, 11.0)  # t_h before t_s
    with pytest.raises(OutOfRangeError):
        phi(s, np.eye(9), 12.0, reference, model, 25.0)  # beyond the committed reference
    asymmetric = np.eye(9)
    asymmetric[0, 1] = 1.0
    with pytest.raises(InvalidArgumentError, match="symmetric"):
        phi(s, asymmetric, 12.0, reference, model, 13.0)
    with pytest.raises(InvalidArgumentError):
        TrackingModel.second_order(omega_rad_s=0.0)


def test_an_unstable_model_that_overflows_is_an_error_not_nan():
    reference = committed_reference()
    unstable = TrackingModel(np.stack([100.0 * np.eye(3)] * 3), np.zeros(3))
    with pytest.raises(ResultOverflowError, match="overflowed"):
        phi(reference.evaluate(10.0)[:9] + 1.0, np.eye(9), 10.0, reference, unstable, 19.9)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_phi_with_a_delay_integrates_the_error_against_the_late_reference(seed):
    """With delay d the model is e = s - s_ref(t - d): numeric integration of e from t_s to t_h,
    added to s_ref(t_h - d), is what phi predicts; the lag it reports is s_ref(t_h - d) - s_ref(t_h)."""
    rng = np.random.default_rng(seed)
    delay = rng.uniform(0.01, 0.8)
    model = TrackingModel.second_order(omega_rad_s=rng.uniform(0.5, 4.0, 3), zeta=rng.uniform(0.3, 1.5, 3),
                                       accel_lag_s=rng.uniform(0.05, 0.5, 3), jerk_noise_psd=rng.uniform(0.0, 2.0, 3),
                                       delay_s=delay)
    reference = committed_reference(seed % 7)
    t_s = rng.uniform(11.0, 15.0)
    t_h = t_s + rng.uniform(0.0, 4.0)
    error0 = rng.normal(size=9)
    P0 = np.diag(rng.uniform(0.0, 0.1, 9))
    s0 = reference.evaluate(t_s - delay)[:9] + error0
    predicted = phi(s0, P0, t_s, reference, model, t_h)
    expected_error, expected_P = integrate(model, error0, P0, t_h - t_s)
    np.testing.assert_allclose(predicted.s, reference.evaluate(t_h - delay)[:9] + expected_error, rtol=0, atol=1e-9)
    np.testing.assert_allclose(predicted.P, expected_P, rtol=0, atol=1e-9)
    np.testing.assert_allclose(predicted.lag, reference.evaluate(t_h - delay)[:9] - reference.evaluate(t_h)[:9],
                               rtol=0, atol=1e-12)


def test_a_vehicle_that_follows_late_is_tracking_not_off_its_plan():
    """Flying north at 3 m/s 0.4 s late is 1.2 m behind the setpoint: the generic model calls that
    a tracking error (it expects the vehicle to catch up), a model with the delay does not; a vehicle 1.2 m off to the side is an
    error for both."""
    from diffwam_exec.planning.handoff import tracking_mismatch
    from diffwam_exec.planning.handoff_config import HandoffConfig

    t = np.linspace(0.0, 10.0, 41)
    reference = Reference.cubic_spline(t, np.column_stack([3.0 * t, 0 * t, 0 * t - 2.0]), 0 * t)
    late = reference.evaluate(4.6)[:9]  # where the reference was 0.4 s before 5.0 s
    P = np.eye(9) * 1e-4
    generic, delayed = TrackingModel.second_order(), TrackingModel.second_order(delay_s=0.4)
    config = HandoffConfig()
    assert "error" in tracking_mismatch(phi(late, P, 5.0, reference, generic, 5.5), reference, config)
    assert tracking_mismatch(phi(late, P, 5.0, reference, delayed, 5.5), reference, config) == ""
    aside = late + np.array([1.2, 1.2, 0, 0, 0, 0, 0, 0, 0])
    assert "position error" in tracking_mismatch(phi(aside, P, 5.0, reference, delayed, 5.5), reference, config)


def test_for_autopilot_and_bad_delays():
    assert TrackingModel.for_autopilot("generic").delay_s == 0.0
    with pytest.raises(InvalidArgumentError, match="no identified tracking model"):
        TrackingModel.for_autopilot("betaflight")
    for bad in (-0.1, float("nan"), 5.0):
        with pytest.raises(InvalidArgumentError, match="tracking delay"):
            TrackingModel.second_order(delay_s=bad)
