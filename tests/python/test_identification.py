"""The tracking-model fit recovers the parameters of a simulated flight."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from diffwam_exec.identification import error_dynamics, identify

ROOT = Path(__file__).resolve().parents[2]


def simulated_flight(omega, zeta, lag, seed=0, n=15000, dt=0.02, jerk_psd=0.5, noise=1e-3):
    """Reference: a smooth wander; vehicle: reference + a tracking error driven by white jerk of
    PSD ``jerk_psd`` through the model (exact discretisation, Van Loan); measurements with a
    little noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    reference = np.zeros((n, 9))
    for axis in range(3):
        phase = rng.uniform(0, 2 * np.pi)
        reference[:, axis] = 3 * np.sin(0.3 * t + phase)
        reference[:, 3 + axis] = 0.9 * np.cos(0.3 * t + phase)
        reference[:, 6 + axis] = -0.27 * np.sin(0.3 * t + phase)
    error = np.zeros((n, 9))
    for axis in range(3):
        A = error_dynamics(omega[axis], zeta[axis], lag[axis])
        M = np.zeros((6, 6))
        M[:3, :3], M[2, 5], M[3:, 3:] = -A * dt, jerk_psd * dt, A.T * dt
        C = expm(M)
        F = C[3:, 3:].T
        Q = F @ C[:3, 3:]
        L = np.linalg.cholesky(0.5 * (Q + Q.T) + 1e-15 * np.eye(3))
        e = np.zeros(3)
        for k in range(n):
            error[k, [axis, 3 + axis, 6 + axis]] = e
            e = F @ e + L @ rng.normal(size=3)
    measured = reference + error + rng.normal(scale=noise, size=(n, 9))
    return t, reference, measured


def test_fit_recovers_omega_zeta_and_lag():
    omega, zeta, lag = (1.5, 2.5, 3.0), (0.7, 0.9, 1.1), (0.08, 0.15, 0.05)
    for seed in (0, 1):
        t, reference, measured = simulated_flight(omega, zeta, lag, seed=seed)
        fits = identify(t, reference, measured, horizon_s=0.1)
        for axis, fit in enumerate(fits):
            assert fit.omega_rad_s == pytest.approx(omega[axis], rel=0.05)
            assert fit.zeta == pytest.approx(zeta[axis], rel=0.15)
            assert fit.accel_lag_s == pytest.approx(lag[axis], rel=0.15)
            assert fit.residual_rms < 0.8  # predicts well inside the data's own spread


def test_tool_prints_the_fit(tmp_path):
    t, reference, measured = simulated_flight((2.0, 2.0, 2.0), (0.8, 0.8, 0.8), (0.1, 0.1, 0.1), seed=5)
    recording = tmp_path / "flight.npz"
    np.savez(recording, t_s=t, reference=reference, measured=measured)
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "identify_tracking_model.py"), str(recording)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[0].split()[:3] == ["axis", "omega", "[rad/s]"]
    north = lines[1].split()
    assert north[0] == "north" and float(north[1]) == pytest.approx(2.0, rel=0.1)
    bad = subprocess.run([sys.executable, str(ROOT / "tools" / "identify_tracking_model.py"), str(tmp_path / "none.npz")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "identify_tracking_model:" in bad.stderr


def test_bad_recordings_are_refused():
    t = np.arange(10.0)
    with pytest.raises(ValueError, match="expected"):
        identify(t, np.zeros((10, 8)), np.zeros((10, 9)))
    with pytest.raises(ValueError, match="increasing"):
        identify(t[::-1], np.zeros((10, 9)), np.zeros((10, 9)))
