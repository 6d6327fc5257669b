"""Independent numpy implementations of the core's equations, for comparison in tests.

Written from the paper and DESIGN.md, not from the C++: plain matrix algebra, rotation
interpolation through Rodrigues' formula, quaternions by the trace method.
"""

from __future__ import annotations

import numpy as np


def make_pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def inverse(T: np.ndarray) -> np.ndarray:
    R, p = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, p)
    out[..., 3, 3] = 1.0
    return out


def rodrigues(axis_angle: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(axis_angle)
    if angle == 0.0:
        return np.eye(3)
    k = axis_angle / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Axis-angle of R for angles well inside (0, pi)."""
    cos_angle = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    sin_angle = np.linalg.norm(w)
    angle = np.arctan2(sin_angle, cos_angle)
    if sin_angle < 1e-300:
        return np.zeros(3)
    return w / sin_angle * angle


def interpolate(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    R0, R1 = T0[:3, :3], T1[:3, :3]
    R = R0 @ rodrigues(alpha * rotation_log(R0.T @ R1))
    return make_pose(R, (1 - alpha) * T0[:3, 3] + alpha * T1[:3, 3])


def quaternion_to_rotation(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q_wxyz) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def yaw_ned(R: np.ndarray) -> np.ndarray:
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def lift(T_w_b: np.ndarray, T_b_c: np.ndarray, T_cn_ck: np.ndarray):
    """eq:world_transform and eq:body_transform, vectorised over the proposal."""
    T_w_cn = T_w_b @ T_b_c
    T_w_ck = T_w_cn @ T_cn_ck
    T_w_bk = T_w_ck @ inverse(T_b_c)
    return T_w_ck, T_w_bk, yaw_ned(T_w_bk[:, :3, :3])


def numpy_extrema(reference) -> tuple[np.ndarray, float, float]:
    """Independent reference: per piece and axis, |p^(m)| at the ends and at the real roots of
    p^(m+1) found by numpy's companion-matrix eigenvalues (np.roots)."""
    knots, coefficients = reference.polynomials()
    peaks = np.zeros((3, 4))
    downs = []
    for i in range(knots.shape[0] - 1):
        length = knots[i + 1] - knots[i]
        for axis in range(4):
            poly = np.polynomial.Polynomial(coefficients[i, axis])
            for m in range(0 if axis == 2 else 1, 4):
                derivative = poly.deriv(m)
                roots = np.roots(derivative.deriv().coef[::-1]) if derivative.deriv().degree() > 0 else []
                at = [0.0, length] + [r.real for r in roots if abs(r.imag) < 1e-9 and 0.0 <= r.real <= length]
                values = derivative(np.array(at))
                if m == 0:
                    downs += list(values)
                else:
                    peaks[m - 1, axis] = max(peaks[m - 1, axis], np.abs(values).max())
    return peaks, min(downs), max(downs)
