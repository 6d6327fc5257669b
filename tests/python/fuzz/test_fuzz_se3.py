"""Fuzz targets of the C ABI: SO(3) / SE(3) (the contract: fuzz_contract.py)."""

from __future__ import annotations

import math
from ctypes import c_double

import numpy as np
from hypothesis import strategies as st

from c_header import STATUS
from fuzz_contract import C, FUZZ_WARNINGS, OK, ROTATION_TOLERANCE, SENTINEL, addr, call, fuzz, fuzzes, out, present
from fuzz_strategies import any_double, buffer_count, doubles, given_, null_or, pose_arrays, raw, sizes

pytestmark = FUZZ_WARNINGS


@fuzzes("dwm_se3_check")
@fuzz
@given_(data=st.data(), n=sizes(6), tolerance=st.one_of(st.just(ROTATION_TOLERANCE), st.just(0.1), any_double))
def test_fuzz_se3_check(data, n, tolerance):
    T = null_or(data.draw, data.draw(pose_arrays(buffer_count(n, 2**24))))
    status = call("dwm_se3_check", addr(T), n, tolerance)
    if T is not None and not 1 <= n <= 2**24:
        assert status == STATUS["DWM_E_INVALID_SIZE"]
    if not (0.0 < tolerance <= 0.1):
        assert status != OK


@fuzzes("dwm_se3_compose", "dwm_se3_inverse", "dwm_se3_interpolate", "dwm_se3_yaw_ned")
@fuzz
@given_(data=st.data(), alpha=st.one_of(st.floats(0.0, 1.0), any_double))
def test_fuzz_se3_pose_operations(data, alpha):
    a = null_or(data.draw, data.draw(pose_arrays(1)))
    b = null_or(data.draw, data.draw(pose_arrays(1)))
    composed = null_or(data.draw, out(16))
    status = call("dwm_se3_compose", addr(a), addr(b), addr(composed), outputs=present(composed))
    if status == OK:  # "out may alias an input": the same result written over a
        aliased = a.copy()
        assert call("dwm_se3_compose", addr(aliased), addr(b), addr(aliased), outputs=[aliased]) == OK
        np.testing.assert_array_equal(aliased, composed)
    inverse = null_or(data.draw, out(16))
    call("dwm_se3_inverse", addr(a), addr(inverse), outputs=present(inverse))
    interpolated = null_or(data.draw, out(16))
    status = call("dwm_se3_interpolate", addr(a), addr(b), alpha, addr(interpolated), outputs=present(interpolated))
    if status == OK:
        assert 0.0 <= alpha <= 1.0
    yaw = null_or(data.draw, c_double(SENTINEL))
    status = call("dwm_se3_yaw_ned", addr(a), addr(yaw), outputs=present(yaw))
    if status == OK:
        assert -math.pi < yaw.value <= math.pi


@fuzzes("dwm_so3_from_quaternion", "dwm_so3_to_quaternion")
@fuzz
@given_(data=st.data(), scale=st.sampled_from([1.0, 1e-13, 1e-200, 1e200, 1e300]))
def test_fuzz_so3_quaternions(data, scale):
    q = data.draw(st.one_of(doubles(4, -1.0, 1.0), raw(4)))
    q = null_or(data.draw, q * scale)
    R = null_or(data.draw, out(9))
    status = call("dwm_so3_from_quaternion", addr(q), addr(R), outputs=present(R))
    if status == OK:
        assert C["dwm_se3_check"](addr(_pose(R)), 1, 1e-9) == OK
    rotations = pose_arrays(1).map(lambda T: T.reshape(4, 4)[:3, :3].ravel().copy())
    R_in = null_or(data.draw, data.draw(st.one_of(rotations, raw(9))))
    q_out = null_or(data.draw, out(4))
    status = call("dwm_so3_to_quaternion", addr(R_in), addr(q_out), outputs=present(q_out))
    if status == OK:
        assert q_out[0] >= 0.0 and abs(np.linalg.norm(q_out) - 1.0) < 1e-9


def _pose(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    return T.reshape(-1).copy()
