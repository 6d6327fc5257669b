"""Fuzz targets of the C ABI: minimal reproductions of what the targets found, fixed (the contract: fuzz_contract.py)."""

from __future__ import annotations

from ctypes import c_double, c_size_t, c_void_p

import numpy as np
import pytest

from c_header import STATUS, STATUS_NAMES
from fuzz_contract import (
    C,
    FUZZ_WARNINGS,
    HANDLE_SENTINEL,
    OK,
    OVERFLOW,
    SENTINEL,
    _doubles,
    _frame_buffer,
    addr,
    adopt,
    call,
    destroy,
    handle_out,
    MavlinkIds,
    out,
    QpInfo,
    QpSettings,
    TransitionInfo,
    TransitionSettings,
)

pytestmark = FUZZ_WARNINGS


def _reference(knots, coefficients) -> int:
    """A one-axis reference (north; the other axes zero) from knots and ascending coefficients."""
    knots = np.array(knots, dtype=float)
    values = np.zeros((len(knots) - 1, 4, 8))
    values[:, 0, : len(coefficients)] = coefficients
    handle = handle_out()
    status = call("dwm_reference_create", addr(knots), len(knots) - 1, addr(values.ravel().copy()), addr(handle),
                  outputs=[handle])
    assert status == OK
    return adopt(status, handle, "dwm_reference_destroy")


def _refused_as_overflow(status: int, *outputs_and_sentinels) -> None:
    """Was DWM_OK with a NaN or Inf output; now DWM_E_OVERFLOW and nothing written."""
    assert status == OVERFLOW, (STATUS_NAMES[status], C["dwm_last_error"]())
    assert b"overflows float64" in C["dwm_last_error"]()
    for x in outputs_and_sentinels:
        assert all(v == SENTINEL for v in _doubles(x)), "an output was written"


@pytest.mark.parametrize("knots, coefficients, t", [
    ([0.0, 1.0], [1.7e308, 1.7e308], 1.0),  # p(1) = c0 + c1 overflows
    ([0.0, 1.0], [0, 0, 0, 0, 0, 0, 0, 1e307], 1.0),  # p''(1) = 42 c7 overflows
    ([-1e308, 1e308], [1.0], 1e308),  # t - knot = 2e308 = Inf, then 0 * Inf = NaN
])
def test_reference_evaluation_that_overflows_is_refused(knots, coefficients, t):
    reference = _reference(knots, coefficients)
    try:
        sample, derivatives, ts = out(14), out(4), np.array([t, t])
        _refused_as_overflow(C["dwm_reference_evaluate"](reference, t, addr(sample)), sample)
        _refused_as_overflow(C["dwm_reference_axis_derivatives"](reference, t, 0, addr(derivatives)), derivatives)
        samples, many = out(28), out(8)
        _refused_as_overflow(C["dwm_reference_evaluate_many"](reference, addr(ts), 2, addr(samples)), samples)
        _refused_as_overflow(C["dwm_reference_axis_derivatives_many"](reference, addr(ts), 2, 0, addr(many)), many)
        framed, frame, length = out(14), _frame_buffer(65), c_size_t(12345)
        ids = MavlinkIds(0, 1, 191, 1, 1)
        _refused_as_overflow(C["dwm_reference_setpoint_frame"](reference, t, 0, addr(ids), addr(framed), addr(frame),
                                                               65, addr(length)), framed)
        assert (bytes(frame), length.value) == (b"\xab" * 65, 12345)
    finally:
        destroy(reference)


@pytest.mark.parametrize("P, q, A_eq, b_eq", [
    ([1.0], [1e155], [], []),  # x = -1e155, objective 0.5 x^2 - 1e155 x = Inf - Inf = NaN
    ([1e-300], [1e300], [], []),  # x = -1e600 = -Inf
    ([1.0], [1.0], [5e-324], [1.0]),  # x = 1 / 5e-324 = Inf
])
def test_a_qp_whose_solution_overflows_is_refused(P, q, A_eq, b_eq):
    P, q, A_eq, b_eq = (np.array(v, dtype=float) for v in (P, q, A_eq, b_eq))
    x, info = out(1), QpInfo(-7, -7, SENTINEL, SENTINEL)
    status = C["dwm_qp_solve"](1, addr(P), addr(q), len(b_eq), addr(A_eq) if len(b_eq) else None,
                               addr(b_eq) if len(b_eq) else None, 0, None, None, None, None, addr(x), addr(info))
    _refused_as_overflow(status, x, info)
    assert (info.status, info.iterations) == (-7, -7)


@pytest.mark.parametrize("name", ["dwm_reference_evaluate_many", "dwm_reference_axis_derivatives_many"])
@pytest.mark.parametrize("n", [2**24 + 1, 2**62, 2**64 - 1])
def test_impossible_counts_are_invalid_size_before_anything_is_read(name, n):
    """Found by fuzzing (it was DWM_E_INTERNAL from std::length_error): a count above
    DWM_MAX_BATCH is DWM_E_INVALID_SIZE before any allocation or read (the buffers here hold one
    sample, so AddressSanitizer would see a read past them)."""
    reference = _reference([0.0, 1.0], [0.0])
    try:
        t, result = np.array([0.5]), out(14)
        axis = (0,) if name == "dwm_reference_axis_derivatives_many" else ()
        status = C[name](reference, addr(t), n, *axis, addr(result))
        assert status == STATUS["DWM_E_INVALID_SIZE"], (STATUS_NAMES[status], C["dwm_last_error"]())
    finally:
        destroy(reference)


def test_a_spline_of_ill_scaled_times_is_refused_as_bad_input():
    """Finite, strictly increasing times whose steps differ by ~1e150: the tridiagonal solve meets
    an exact zero pivot. Was DWM_E_INTERNAL; now DWM_E_INVALID_ARGUMENT, a status of the input."""
    t = np.array([0.0, 1.2941712125819037e-236, 3.6877479118463686e-204, 3.22013361810052e-49])
    p, yaw, handle = np.zeros(12), np.zeros(4), handle_out()
    status = C["dwm_reference_create_cubic_spline"](addr(t), addr(p), addr(yaw), 4, addr(handle))
    if status == OK:
        destroy(adopt(status, handle, "dwm_reference_destroy"))
    assert status == STATUS["DWM_E_INVALID_ARGUMENT"], C["dwm_last_error"]()
    assert b"unevenly spaced" in C["dwm_last_error"]()


def _plain_settings() -> TransitionSettings:
    four = (c_double * 4)(5.0, 5.0, 5.0, 5.0)
    return TransitionSettings(four, four, four, 1.0, 20, 1, QpSettings(500, 1e-9))


def test_the_transition_qp_of_a_tiny_duration_is_refused():
    """duration 1e-70 s is in the documented domain (finite, > 0); P = jerk Gram / T^5 = Inf."""
    committed, proposal = _reference([0.0, 10.0], [0.0]), _reference([0.0, 10.0], [0.0])
    try:
        P, q, A_eq, b_eq, A_in, l_in, u_in = out(64), out(8), out(48), out(6), out(480), out(60), out(60)
        m_eq = c_size_t()
        settings_ = _plain_settings()
        status = C["dwm_transition_qp"](committed, proposal, 1.0, 1e-70, addr(settings_), 0, addr(P), addr(q),
                                        addr(m_eq), addr(A_eq), addr(b_eq), addr(A_in), addr(l_in), addr(u_in))
        _refused_as_overflow(status, P, q, A_eq, b_eq, A_in, l_in, u_in)
    finally:
        destroy(committed)
        destroy(proposal)


def test_a_transition_plan_far_from_the_origin_is_refused():
    """Both references hold north = 1e160 m (finite coefficients, accepted): was DWM_OK with
    info.objective NaN; now DWM_E_OVERFLOW, no segment, info as for refused arguments."""
    committed, proposal = _reference([0.0, 10.0], [1e160]), _reference([0.0, 10.0], [1e160])
    try:
        info, handle = TransitionInfo(), handle_out()
        settings_ = _plain_settings()
        status = C["dwm_transition_plan"](committed, proposal, 1.0, 1.0, addr(settings_), addr(info), addr(handle))
        if status == OK:
            destroy(adopt(status, handle, "dwm_reference_destroy"))
        assert status == OVERFLOW, (STATUS_NAMES[status], C["dwm_last_error"]())
        assert handle.value == HANDLE_SENTINEL
        assert (info.status, info.failed_axis, info.objective, info.max_violation) == (-1, -1, 0.0, 0.0)
    finally:
        destroy(committed)
        destroy(proposal)


@pytest.mark.parametrize("n", [2**24 + 1, 2**64 - 1])
def test_an_impossible_pose_count_is_refused_before_the_buffers_are_read(n):
    history = c_void_p()
    assert C["dwm_pose_history_create"](64, 0.02, addr(history)) == STATUS["DWM_OK"]
    try:
        t, poses = np.array([0.0]), np.eye(4).reshape(16).copy()
        status = C["dwm_pose_history_push"](history, addr(t), addr(poses), n)
        assert status == STATUS["DWM_E_INVALID_SIZE"], C["dwm_last_error"]()
    finally:
        C["dwm_pose_history_destroy"](history)
