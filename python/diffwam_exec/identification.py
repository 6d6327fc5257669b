"""Identifying the tracking model of Phi from a recorded flight.

Given the reference the vehicle was flying and its measured state, both (n, 9) = p, v, a in NED
at times t_s (n,), the tracking error e = measured - reference is fitted per axis by the
default model family (``TrackingModel.second_order``): natural frequency omega, damping zeta and
acceleration lag tau. Least squares on the multi-step prediction error: for every pair of
samples ``horizon_s`` apart, e(t + h) predicted as expm(A h) e(t) (Phi's own closed form) is
compared with the measured e(t + h), each component scaled by its spread so that metres, m/s and
m/s^2 weigh alike. The residual reported is the RMS of those scaled prediction errors (1.0 would
mean the model predicts no better than the spread of the data).

Accuracy to expect (tests/python/test_identification.py): from 5 minutes of 50 Hz telemetry whose
tracking error is driven by white jerk, omega comes out within 5 %, zeta and the lag within about
15 %; more flight, or manoeuvres that excite the error more, tighten both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares

AXES = ("north", "east", "down")


@dataclass(frozen=True)
class AxisFit:
    axis: str
    omega_rad_s: float
    zeta: float
    accel_lag_s: float
    residual_rms: float
    pairs: int


def error_dynamics(omega: float, zeta: float, lag: float) -> np.ndarray:
    """A of the default family (as the core builds it in TrackingModel::second_order)."""
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-omega**2 / lag, -2 * zeta * omega / lag, -1.0 / lag]])


def _pairs(t_s: np.ndarray, horizon_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices (i, j) with t_j - t_i as close to horizon_s as the samples allow, and the horizons."""
    j = np.searchsorted(t_s, t_s + horizon_s)
    valid = j < t_s.shape[0]
    i = np.flatnonzero(valid)
    j = j[valid]
    return i, j, t_s[j] - t_s[i]


def fit_axis(t_s: np.ndarray, error: np.ndarray, horizon_s: float = 0.1, axis: str = "") -> AxisFit:
    """Fit omega, zeta, tau to one axis's error samples ``error`` (n, 3) = (e_p, e_v, e_a)."""
    i, j, h = _pairs(t_s, horizon_s)
    if i.shape[0] < 10:
        raise ValueError(f"{axis}: {i.shape[0]} sample pairs {horizon_s} s apart; need at least 10")
    scale = np.std(error, axis=0)
    scale[scale == 0] = 1.0
    # Group pairs by their horizon (telemetry at a steady rate gives few distinct values).
    horizons, inverse = np.unique(np.round(h, 9), return_inverse=True)

    def residuals(params: np.ndarray) -> np.ndarray:
        A = error_dynamics(*params)
        predicted = np.empty((i.shape[0], 3))
        for g, horizon in enumerate(horizons):
            rows = inverse == g
            predicted[rows] = error[i[rows]] @ expm(A * horizon).T
        return ((predicted - error[j]) / scale).ravel()

    start = np.array([2.0, 0.8, 0.1])
    result = least_squares(residuals, start, bounds=([0.05, 0.05, 1e-3], [50.0, 5.0, 2.0]), x_scale="jac")
    rms = float(np.sqrt(np.mean(result.fun**2)))
    return AxisFit(axis, float(result.x[0]), float(result.x[1]), float(result.x[2]), rms, int(i.shape[0]))


def identify(t_s, reference, measured, horizon_s: float = 0.1) -> list[AxisFit]:
    """Fits for north, east and down from ``reference`` and ``measured`` states (n, 9)."""
    t = np.asarray(t_s, dtype=float)
    ref = np.asarray(reference, dtype=float)
    meas = np.asarray(measured, dtype=float)
    n = t.shape[0]
    if t.ndim != 1 or ref.shape != (n, 9) or meas.shape != (n, 9):
        raise ValueError(f"expected t_s (n,), reference and measured (n, 9); got {t.shape}, {ref.shape}, {meas.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(ref)) and np.all(np.isfinite(meas))):
        raise ValueError("recording holds NaN or Inf")
    if np.any(np.diff(t) <= 0):
        raise ValueError("recording times must be strictly increasing")
    error = meas - ref
    return [fit_axis(t, error[:, [axis, 3 + axis, 6 + axis]], horizon_s, AXES[axis]) for axis in range(3)]


def tracking_from_record(record) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s, reference, measured)`` for ``identify`` from a flight record
    (``flight_record.FlightRecord``): at each state estimate's time (the ``estimate`` channel:
    p, v, a of the filter), the setpoints sent (the ``setpoint`` channel: p, v, a of the
    reference) interpolated linearly, over the span where both exist."""
    setpoints = record.on("setpoint")
    estimates = record.on("estimate")
    if len(setpoints) < 2 or len(estimates) < 2:
        raise ValueError(f"the record has {len(setpoints)} setpoints and {len(estimates)} estimates; need 2 of each")
    t_ref = np.array([t for t, _ in setpoints])
    ref = np.array([[*m["p_ned"], *m["v_ned"], *m["a_ned"]] for _, m in setpoints], dtype=float)
    order = np.argsort(t_ref, kind="stable")
    t_ref, ref = t_ref[order], ref[order]
    keep = np.concatenate([[True], np.diff(t_ref) > 0])
    t_ref, ref = t_ref[keep], ref[keep]
    t_est = np.array([t for t, _ in estimates])
    measured = np.array([m["s"] for _, m in estimates], dtype=float)
    inside = (t_est >= t_ref[0]) & (t_est <= t_ref[-1])
    inside &= np.concatenate([[True], np.diff(t_est) > 0])
    t_est, measured = t_est[inside], measured[inside]
    reference = np.column_stack([np.interp(t_est, t_ref, ref[:, k]) for k in range(9)])
    return t_est, reference, measured


def tracking_error_m(record) -> dict[str, float]:
    """The vehicle's distance from the setpoints (m) over the flight: mean, P95 and max of the 3-D
    position error between the estimate and the reference at the estimate's time."""
    _, reference, measured = tracking_from_record(record)
    error = np.linalg.norm(measured[:, 0:3] - reference[:, 0:3], axis=1)
    return {"mean_m": float(np.mean(error)), "p95_m": float(np.percentile(error, 95)), "max_m": float(np.max(error))}
