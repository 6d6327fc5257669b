"""Fuzz targets of the C ABI: the dense QP and the transition (the contract: fuzz_contract.py)."""

from __future__ import annotations

import math
from ctypes import c_double, c_size_t

from hypothesis import note, strategies as st

from c_header import STATUS_NAMES
from fuzz_contract import (
    FUZZ_WARNINGS,
    OK,
    QP_FAILURES,
    SENTINEL,
    _check_new_reference,
    _doubles,
    addr,
    adopt,
    call,
    fuzz,
    fuzzes,
    handle_out,
    Handles,
    out,
    present,
    QpInfo,
    QpSettings,
    span_of,
    TransitionInfo,
    TransitionSettings,
)
from fuzz_strategies import any_double, given_, null_or, qp_problems, transition_case

pytestmark = FUZZ_WARNINGS


@fuzzes("dwm_qp_solve")
@fuzz
@given_(data=st.data(), problem=qp_problems(),
        qp_settings=st.one_of(st.none(), st.tuples(st.sampled_from([-1, 0, 1, 2, 5, 500, 2**31 - 1]),
                                                   st.one_of(st.sampled_from([1e-9, 1e-3, 0.999]), any_double))))
def test_fuzz_qp_solve(data, problem, qp_settings):
    n, P, q, m_eq, A_eq, b_eq, m_in, A_in, l_in, u_in = problem
    arrays = [null_or(data.draw, a) for a in (P, q, A_eq, b_eq, A_in, l_in, u_in)]
    if not m_eq and data.draw(st.booleans()):  # "with m_eq or m_in 0 their pointers may be NULL"
        arrays[2] = arrays[3] = None
    if not m_in and data.draw(st.booleans()):
        arrays[4] = arrays[5] = arrays[6] = None
    P_, q_, A_eq_, b_eq_, A_in_, l_in_, u_in_ = arrays
    settings_ = None if qp_settings is None else QpSettings(*qp_settings)
    x = null_or(data.draw, out(len(q)))
    info = null_or(data.draw, QpInfo(status=-12345, iterations=-12345, objective=SENTINEL, max_violation=SENTINEL))
    written = [v for v in (x, info) if v is not None]
    status = call("dwm_qp_solve", n, addr(P_), addr(q_), m_eq, addr(A_eq_), addr(b_eq_), m_in, addr(A_in_),
                  addr(l_in_), addr(u_in_), addr(settings_), addr(x), addr(info), outputs=written,
                  failure_writes=lambda s: written if s in QP_FAILURES else ())
    if status == OK:
        assert info.status == 0 and 0 <= info.iterations
    elif status in QP_FAILURES:
        assert info.status == QP_FAILURES[status], f"status {STATUS_NAMES[status]} with info.status {info.status}"
        assert all(math.isfinite(v) for v in _doubles(x) + _doubles(info)), "a QP failure wrote a NaN or Inf"


@fuzzes("dwm_transition_default_settings")
@fuzz
@given_(data=st.data())
def test_fuzz_transition_default_settings(data):
    four = (c_double * 4)(*[SENTINEL] * 4)
    settings_ = null_or(data.draw, TransitionSettings(four, four, four, SENTINEL, -12345, -12345, QpSettings(-12345, SENTINEL)))
    status = call("dwm_transition_default_settings", addr(settings_), outputs=present(settings_))
    assert (status == OK) == (settings_ is not None)
    if status == OK:  # "the limits are the caller's": written as 0, which a plan refuses
        assert list(settings_.max_velocity) == list(settings_.max_acceleration) == list(settings_.max_jerk) == [0.0] * 4
        assert settings_.tracking_weight > 0 and 2 <= settings_.bound_samples <= 1000
        assert settings_.qp.max_iterations >= 1 and 0 < settings_.qp.feasibility_tolerance < 1


@fuzzes("dwm_transition_qp")
@fuzz
@given_(data=st.data(), axis=st.one_of(st.integers(0, 3), st.sampled_from([-1, 4, 2**31 - 1])))
def test_fuzz_transition_qp(data, axis):
    with Handles() as handles:
        committed, proposal, t_h, duration, settings_ = data.draw(transition_case(handles))
        samples = settings_.bound_samples if settings_ is not None and 2 <= settings_.bound_samples <= 1000 else 2
        P, q, A_eq, b_eq = out(64), out(8), out(6 * 8), out(6)
        A_in, l_in, u_in = out(3 * samples * 8), out(3 * samples), out(3 * samples)
        m_eq = c_size_t(12345)
        buffers = [null_or(data.draw, b) for b in (P, q, m_eq, A_eq, b_eq, A_in, l_in, u_in)]
        status = call("dwm_transition_qp", committed, proposal, t_h, duration, addr(settings_), axis,
                      *map(addr, buffers), outputs=[b for b in buffers if b is not None])
        if status == OK:
            rows = 6 if settings_.continuous_acceleration else 4
            assert m_eq.value == rows
            assert (A_eq[8 * rows:] == SENTINEL).all() and (b_eq[rows:] == SENTINEL).all()


@fuzzes("dwm_transition_plan")
@fuzz
@given_(data=st.data())
def test_fuzz_transition_plan(data):
    with Handles() as handles:
        committed, proposal, t_h, duration, settings_ = data.draw(transition_case(handles))
        info = null_or(data.draw, TransitionInfo(-12345, -12345, -12345, -12345, SENTINEL, SENTINEL))
        handle = null_or(data.draw, handle_out())
        arguments_present = None not in (committed, proposal, settings_, info, handle)
        status = call("dwm_transition_plan", committed, proposal, t_h, duration, addr(settings_), addr(info),
                      addr(handle), outputs=present(info, handle), failure_writes=lambda s: present(info))
        note(f"status {STATUS_NAMES[status]}")
        if status == OK:
            assert info.status == 0 and info.failed_axis == -1
            segment = handles.keep(adopt(status, handle, "dwm_reference_destroy"))
            assert span_of(segment) == (t_h, t_h + duration)
            _check_new_reference(segment)
        elif info is not None and (arguments_present or info.status != -12345):
            # "info is written in every case" (the core leaves it alone when another pointer is
            # NULL; either is accepted then): DWM_QP_NOT_RUN unless a QP ran and failed.
            assert info.status == QP_FAILURES.get(status, -1), (STATUS_NAMES[status], info.status)
            assert (info.failed_axis >= 0) == (status in QP_FAILURES)
