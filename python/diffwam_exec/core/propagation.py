"""State propagation Phi in the core (eq:prospective_state): the tracking model and the state
and covariance it carries to the handoff."""

from __future__ import annotations

import ctypes
from ctypes import c_double

import numpy as np

from diffwam_exec.core._abi import (
    dwm_propagate_state,
    dwm_tracking_model,
    dwm_tracking_model_second_order,
)
from diffwam_exec.core._arrays import COVARIANCE, STATE, address, as_f64, raise_for
from diffwam_exec.core.reference import Reference


def tracking_model_second_order(omega_rad_s, zeta, accel_lag_s, jerk_noise_psd) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis error dynamics A (3, 3, 3) and jerk PSD (3,) of the default tracking model."""
    arrays = [as_f64(np.broadcast_to(np.asarray(v, dtype=np.float64), (3,)), (3,), name) for v, name in
              ((omega_rad_s, "omega_rad_s"), (zeta, "zeta"), (accel_lag_s, "accel_lag_s"), (jerk_noise_psd, "jerk_noise_psd"))]
    model = dwm_tracking_model()
    status = dwm_tracking_model_second_order(*(address(a) for a in arrays), ctypes.byref(model))
    if status:
        raise_for(status)
    return np.array(model.error_dynamics).reshape(3, 3, 3), np.array(model.jerk_noise_psd)


def propagate_state(committed: Reference, error_dynamics, jerk_noise_psd, t_s: float, s, P,
                    horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi (eq:prospective_state): the state (9,) and covariance (9, 9) at ``t_s + horizon_s``."""
    A = as_f64(error_dynamics, (3, 3, 3), "error_dynamics")
    q = as_f64(jerk_noise_psd, (3,), "jerk_noise_psd")
    model = dwm_tracking_model((c_double * 27)(*A.ravel()), (c_double * 3)(*q))
    state = as_f64(s, STATE, "s")
    covariance = as_f64(P, COVARIANCE, "P")
    s_out = np.empty(9)
    P_out = np.empty((9, 9))
    status = dwm_propagate_state(committed._handle, ctypes.byref(model), t_s, address(state), address(covariance),
                              horizon_s, address(s_out), address(P_out))
    if status:
        raise_for(status)
    return s_out, P_out
