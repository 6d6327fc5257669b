"""Identifying the tracking model of Phi from a recorded flight.

Given the reference the vehicle was flying and its measured state, both (n, 9) = p, v, a in NED
at times t_s (n,), the tracking error e = measured - reference is fitted per axis by the
default model family (``TrackingModel.second_order``): a pure delay d, then natural frequency
omega, damping zeta and acceleration lag tau. Two steps:

1. **The delay** (``fit_delay``): the d in [0, ``max_delay_s``] that minimises the mean squared
   position distance between the vehicle and the reference d earlier, |p(t) - p_ref(t - d)|^2
   (a grid of 5 ms, refined by a parabola through the best three). A real autopilot shapes the
   setpoints it is sent (ArduPilot's jerk-limited kinematic shaping, PX4's telemetry and
   estimator latency), so its vehicle follows them late by a roughly constant time; without d,
   that lag e = -d v_ref is forced by the reference, which no error dynamics de/dt = A e can
   describe, and the fit of omega, zeta, tau runs to its bounds.
2. **omega, zeta, tau** by least squares on the multi-step prediction error of the delayed error
   e_d(t) = s(t) - s_ref(t - d): for every pair of samples ``horizon_s`` apart, e_d(t + h)
   predicted as expm(A h) e_d(t) (Phi's own closed form) is compared with the measured
   e_d(t + h), each component scaled by its spread so that metres, m/s and m/s^2 weigh alike.
   The residual reported is the RMS of those scaled prediction errors (1.0 would mean the model
   predicts no better than the spread of the data).

Accuracy to expect (tests/python/estimation/test_identification.py): from 5 minutes of 50 Hz telemetry whose
tracking error is driven by white jerk, omega comes out within 5 %, zeta and the lag within about
15 %; more flight, or manoeuvres that excite the error more, tighten both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares

AXES = ("north", "east", "down")
FIT_LOWER = (0.05, 0.05, 1e-3)  # omega (rad/s), zeta, lag (s)
FIT_UPPER = (50.0, 5.0, 2.0)

PHI_HORIZONS_S = (0.05, 0.1, 0.2, 0.5)
"""The horizons Phi is asked for, pooled in the fit by default: from a result ready just before its
handoff (tens of ms) to one ready a margin early. A real autopilot's error is not exactly of the
family, and a fit at one horizon alone can run to its bounds (an ArduCopter square at 0.1 s gave
a lag of 2 s, the bound, and at 0.3 s a damping of 0.05); pooled, the fit is the best compromise
over the horizons that matter."""


@dataclass(frozen=True)
class AxisFit:
    axis: str
    omega_rad_s: float
    zeta: float
    accel_lag_s: float
    residual_rms: float
    pairs: int
    delay_s: float = 0.0

    @property
    def at_bound(self) -> bool:
        """A parameter ended on the fit's bounds: the flights did not determine this axis (an
        axis held still, such as the altitude of a level mission, gives too little error)."""
        values = (self.omega_rad_s, self.zeta, self.accel_lag_s)
        return any(np.isclose(v, lo, rtol=1e-3) or np.isclose(v, hi, rtol=1e-3)
                   for v, lo, hi in zip(values, FIT_LOWER, FIT_UPPER))


def error_dynamics(omega: float, zeta: float, lag: float) -> np.ndarray:
    """A of the default family (as the core builds it in TrackingModel::second_order)."""
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-omega**2 / lag, -2 * zeta * omega / lag, -1.0 / lag]])


def _pairs(t_s: np.ndarray, horizon_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices (i, j) with t_j - t_i as close to each horizon of ``horizon_s`` (a number or a
    sequence) as the samples allow, and the horizons."""
    found = []
    for horizon in np.atleast_1d(np.asarray(horizon_s, dtype=float)):
        j = np.searchsorted(t_s, t_s + horizon)
        valid = j < t_s.shape[0]
        found.append((np.flatnonzero(valid), j[valid]))
    i = np.concatenate([f[0] for f in found])
    j = np.concatenate([f[1] for f in found])
    return i, j, t_s[j] - t_s[i]


def fit_axis(segments: Sequence[tuple[np.ndarray, np.ndarray]], horizon_s=0.1, axis: str = "") -> AxisFit:
    """Fit omega, zeta, tau to one axis's error samples, ``segments`` of (t_s (n,), error (n, 3)
    = (e_p, e_v, e_a)) (one per flight: no pair spans two), on the prediction error at
    ``horizon_s`` (s; a number, or a sequence whose pairs are pooled)."""
    error = np.concatenate([e for _, e in segments])
    offsets = np.cumsum([0] + [t.shape[0] for t, _ in segments])
    found = [_pairs(t, horizon_s) for t, _ in segments]
    i = np.concatenate([f[0] + offset for f, offset in zip(found, offsets)])
    j = np.concatenate([f[1] + offset for f, offset in zip(found, offsets)])
    h = np.concatenate([f[2] for f in found])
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
    result = least_squares(residuals, start, bounds=(FIT_LOWER, FIT_UPPER), x_scale="jac")
    rms = float(np.sqrt(np.mean(result.fun**2)))
    return AxisFit(axis, float(result.x[0]), float(result.x[1]), float(result.x[2]), rms, int(i.shape[0]))


def delayed(t_s: np.ndarray, reference: np.ndarray, delay_s: float) -> np.ndarray:
    """``reference`` (n, k) sampled at ``t_s`` (n,), evaluated at t_s - delay_s by linear
    interpolation (held at the first sample before the recording)."""
    if delay_s == 0.0:
        return reference
    return np.column_stack([np.interp(t_s - delay_s, t_s, reference[:, k]) for k in range(reference.shape[1])])


Flight = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(t_s (n,), reference (n, 9), measured (n, 9)) of one flight."""


def fit_delay(flights: Sequence[Flight], max_delay_s: float = 1.0, step_s: float = 0.005) -> float:
    """The delay d (s) after which the vehicle's positions ``measured[:, 0:3]`` best follow the
    reference's ``reference[:, 0:3]``: argmin over d of mean |p(t) - p_ref(t - d)|^2 over the
    flights, on each flight's samples after its first + max_delay_s (so that every d is judged
    on the same samples)."""
    judged = [np.asarray(t) >= t[0] + max_delay_s for t, _, _ in flights]
    count = sum(int(np.count_nonzero(mask)) for mask in judged)
    if count < 10:
        raise ValueError(f"the recordings last {sum(t[-1] - t[0] for t, _, _ in flights):.2f} s; the delay fit "
                         f"needs more than {max_delay_s} s of each")
    grid = np.arange(0.0, max_delay_s + 0.5 * step_s, step_s)
    cost = np.array([sum(float(np.sum((meas[mask, 0:3] - delayed(t, ref[:, 0:3], d)[mask]) ** 2))
                         for (t, ref, meas), mask in zip(flights, judged)) / count for d in grid])
    best = int(np.argmin(cost))
    if 0 < best < grid.size - 1:  # the parabola's vertex through the best three
        c0, c1, c2 = cost[best - 1:best + 2]
        curvature = c0 - 2.0 * c1 + c2
        if curvature > 0.0:
            return float(grid[best] + 0.5 * step_s * (c0 - c2) / curvature)
    return float(grid[best])


def _checked(t_s, reference, measured) -> Flight:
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
    return t, ref, meas


def _delayed_error(flight: Flight, delay_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, e_d = measured - reference(t - delay_s)) of a flight, from its first sample plus the
    delay on (before it, the delayed reference is only held)."""
    t, ref, meas = flight
    judged = t >= t[0] + delay_s
    return t[judged], (meas - delayed(t, ref, delay_s))[judged]


def identify_flights(flights: Sequence[Flight], horizon_s=PHI_HORIZONS_S, max_delay_s: float = 1.0) -> list[AxisFit]:
    """Fits for north, east and down from several flights' ``(t_s, reference, measured)``, states
    (n, 9): one delay for all axes and flights (``fit_delay``; ``max_delay_s`` 0 fits without
    one), then omega, zeta, tau per axis."""
    flights = [_checked(*flight) for flight in flights]
    if not flights:
        raise ValueError("no flights to identify from")
    delay = fit_delay(flights, max_delay_s) if max_delay_s > 0.0 else 0.0
    segments = [_delayed_error(flight, delay) for flight in flights]
    fits = [fit_axis([(t, e[:, [axis, 3 + axis, 6 + axis]]) for t, e in segments], horizon_s, AXES[axis])
            for axis in range(3)]
    return [AxisFit(f.axis, f.omega_rad_s, f.zeta, f.accel_lag_s, f.residual_rms, f.pairs, delay) for f in fits]


def identify(t_s, reference, measured, horizon_s=PHI_HORIZONS_S, max_delay_s: float = 1.0) -> list[AxisFit]:
    """``identify_flights`` of one flight."""
    return identify_flights([(t_s, reference, measured)], horizon_s, max_delay_s)


def prediction_error_m(flights: Sequence[Flight], error_dynamics_per_axis, delay_s: float,
                       horizon_s: float) -> tuple[float, float]:
    """How well a model predicts where the vehicle will be ``horizon_s`` ahead, as Phi uses it:
    RMS and P95 over the flights (m) of |p(t + h) - p_ref(t + h - d) - [expm(A h) e_d(t)]_p|,
    e_d = s - s_ref(t - d), for the per-axis ``error_dynamics_per_axis`` (3, 3, 3) and delay d
    (``TrackingModel.error_dynamics`` and ``delay_s``)."""
    transitions = [expm(np.asarray(A, dtype=float) * horizon_s) for A in error_dynamics_per_axis]
    misses = []
    for flight in flights:
        t, error = _delayed_error(_checked(*flight), delay_s)
        i, j, _ = _pairs(t, horizon_s)
        miss = np.column_stack([error[i][:, [axis, 3 + axis, 6 + axis]] @ transitions[axis][0] - error[j, axis]
                                for axis in range(3)])
        misses.append(np.linalg.norm(miss, axis=1))
    miss = np.concatenate(misses)
    if miss.size == 0:
        raise ValueError(f"no sample pairs {horizon_s} s apart")
    return float(np.sqrt(np.mean(miss**2))), float(np.percentile(miss, 95))


def followed_span_s(record) -> tuple[float, float]:
    """When the autopilot followed the executor's setpoints (executor clock, s): from the link's
    first ``engaged`` to the next ``disengaged`` or ``landing_handed_over`` (after which the
    autopilot lands by itself), or to the end; the whole record where the link says neither (a
    record without a MAVLink link)."""
    events = [(t, m["event"]) for t, m in record.on("link")]
    engaged = [t for t, event in events if event == "engaged"]
    if not engaged:
        return -math.inf, math.inf
    ends = [t for t, event in events if t > engaged[0] and event in ("disengaged", "landing_handed_over")]
    return engaged[0], (ends[0] if ends else math.inf)


def tracking_from_record(record) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s, reference, measured)`` for ``identify`` from a flight record
    (``record.flight_record.FlightRecord``): at each state estimate's time (the ``estimate`` channel:
    p, v, a of the filter), the setpoints sent (the ``setpoint`` channel: p, v, a of the
    reference) interpolated linearly, over the span where both exist and the autopilot followed
    them (``followed_span_s``)."""
    t_first, t_last = followed_span_s(record)
    setpoints = [(t, m) for t, m in record.on("setpoint") if t_first <= t <= t_last]
    estimates = [(t, m) for t, m in record.on("estimate") if t_first <= t <= t_last]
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
