"""SO(3) / SE(3) in the core: pose checks, compose, inverse, interpolation, quaternions and NED
yaw. Poses are (4, 4) arrays ``T_a_b`` (row-major, x_a = R x_b + p); batches are (n, 4, 4)."""

from __future__ import annotations

import ctypes
from ctypes import c_double

import numpy as np

from diffwam_exec.checks import ROTATION_TOLERANCE
from diffwam_exec.core._abi import (
    dwm_se3_check,
    dwm_se3_compose,
    dwm_se3_interpolate,
    dwm_se3_inverse,
    dwm_se3_yaw_ned,
    dwm_so3_from_quaternion,
    dwm_so3_to_quaternion,
)
from diffwam_exec.core._arrays import address, as_f64, as_pose_batch, float64_array, raise_for


def se3_check(T, tolerance: float = ROTATION_TOLERANCE) -> None:
    """Raise unless ``T`` ((4, 4) or (n, 4, 4)) holds valid poses: finite, orthonormal rotation
    within ``tolerance`` with det +1, bottom row (0, 0, 0, 1)."""
    array = float64_array(T, "T")
    batch = array.reshape(1, 4, 4) if array.shape == (4, 4) else as_pose_batch(array, "T")
    status = dwm_se3_check(address(batch), batch.shape[0], tolerance)
    if status:
        raise_for(status)


def se3_compose(T_a_b, T_b_c) -> np.ndarray:
    """``T_a_c = T_a_b @ T_b_c``, both inputs checked as poses."""
    a = as_f64(T_a_b, (4, 4), "T_a_b")
    b = as_f64(T_b_c, (4, 4), "T_b_c")
    out = np.empty((4, 4))
    status = dwm_se3_compose(address(a), address(b), address(out))
    if status:
        raise_for(status)
    return out


def se3_inverse(T_a_b) -> np.ndarray:
    """``T_b_a = (R^T, -R^T p)``."""
    a = as_f64(T_a_b, (4, 4), "T_a_b")
    out = np.empty((4, 4))
    status = dwm_se3_inverse(address(a), address(out))
    if status:
        raise_for(status)
    return out


def se3_interpolate(T0, T1, alpha: float) -> np.ndarray:
    """Slerp of the rotations (shorter arc), linear in translation; ``alpha`` in [0, 1]."""
    a = as_f64(T0, (4, 4), "T0")
    b = as_f64(T1, (4, 4), "T1")
    out = np.empty((4, 4))
    status = dwm_se3_interpolate(address(a), address(b), alpha, address(out))
    if status:
        raise_for(status)
    return out


def so3_from_quaternion(q_wxyz) -> np.ndarray:
    """(3, 3) rotation from a Hamilton quaternion (w, x, y, z), normalised first."""
    q = as_f64(q_wxyz, (4,), "q_wxyz")
    out = np.empty((3, 3))
    status = dwm_so3_from_quaternion(address(q), address(out))
    if status:
        raise_for(status)
    return out


def so3_to_quaternion(R) -> np.ndarray:
    """Unit Hamilton quaternion (w, x, y, z) with w >= 0 from a checked rotation matrix."""
    r = as_f64(R, (3, 3), "R")
    out = np.empty(4)
    status = dwm_so3_to_quaternion(address(r), address(out))
    if status:
        raise_for(status)
    return out


def se3_yaw_ned(T_w_b) -> float:
    """Yaw (rad, (-pi, pi]) of a body FRD pose in world NED: atan2(R[1, 0], R[0, 0])."""
    a = as_f64(T_w_b, (4, 4), "T_w_b")
    yaw = c_double()
    status = dwm_se3_yaw_ned(address(a), ctypes.byref(yaw))
    if status:
        raise_for(status)
    return yaw.value
