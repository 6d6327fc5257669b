"""Fuzz targets of the C ABI: the pose history (the contract: fuzz_contract.py)."""

from __future__ import annotations

import math
from ctypes import c_double, c_size_t

import pytest
from hypothesis import note, strategies as st

from c_header import STATUS, STATUS_NAMES
from fuzz_contract import (
    C,
    FUZZ_WARNINGS,
    HUGE_COUNTS,
    OK,
    SENTINEL,
    addr,
    adopt,
    call,
    destroy,
    fuzz,
    fuzzes,
    handle_out,
    Handles,
    out,
    present,
)
from fuzz_strategies import any_double, given_, null_or, pose_arrays, time_arrays, times_around

pytestmark = FUZZ_WARNINGS


@fuzzes("dwm_pose_history_create", "dwm_pose_history_destroy")
@fuzz
@given_(data=st.data(), capacity=st.one_of(st.integers(0, 10), st.sampled_from([2**24, 2**24 + 1] + HUGE_COUNTS)),
        tolerance=st.one_of(st.sampled_from([0.0, 0.02]), any_double))
def test_fuzz_pose_history_create(data, capacity, tolerance):
    handle = null_or(data.draw, handle_out())
    status = call("dwm_pose_history_create", capacity, tolerance, addr(handle), outputs=present(handle))
    if status == OK:
        assert 2 <= capacity <= 2**24 and math.isfinite(tolerance) and tolerance >= 0.0
    destroy(adopt(status, handle, "dwm_pose_history_destroy") if handle is not None else None)
    C["dwm_pose_history_destroy"](None)  # "Accepts NULL"


def _history_state(history) -> tuple:
    n, oldest, newest = c_size_t(), c_double(), c_double()
    assert C["dwm_pose_history_size"](history, addr(n)) == OK
    status = C["dwm_pose_history_span"](history, addr(oldest), addr(newest))
    assert status == (OK if n.value else STATUS["DWM_E_EMPTY"])
    return n.value, oldest.value if n.value else None, newest.value if n.value else None


HISTORY_OPS = ["push", "push", "push", "at", "at", "size", "span", "clear"]


@fuzzes("dwm_pose_history_push", "dwm_pose_history_at", "dwm_pose_history_size", "dwm_pose_history_span",
        "dwm_pose_history_clear")
@fuzz
@given_(data=st.data(), capacity=st.integers(2, 6), tolerance=st.sampled_from([0.0, 0.01, 1.0]),
        ops=st.lists(st.sampled_from(HISTORY_OPS), min_size=1, max_size=12))
def test_fuzz_pose_history(data, capacity, tolerance, ops):
    handle = handle_out()
    with Handles() as handles:
        history = handles.keep(adopt(call("dwm_pose_history_create", capacity, tolerance, addr(handle),
                                          outputs=[handle]), handle, "dwm_pose_history_destroy"))
        times: list[float] = []  # what the history should hold
        for op in ops:
            target = null_or(data.draw, history)
            before = _history_state(history)
            if op == "push":
                n = data.draw(st.integers(0, 4))
                start = times[-1] + data.draw(st.sampled_from([1e-9, 0.01, 1.0, 0.0, -1.0])) if times else None
                t = null_or(data.draw, data.draw(time_arrays(n, start=start)))
                T = null_or(data.draw, data.draw(pose_arrays(n)))
                status = call("dwm_pose_history_push", target, addr(t), addr(T), n)
                note(f"push n={n} -> {STATUS_NAMES[status]}")
                if status == OK:
                    times = (times + list(t))[-capacity:]
                else:
                    assert _history_state(history) == before, "a failed push changed the history"
            elif op == "at":
                query = data.draw(times_around(times[0], times[-1]) if times else any_double)
                T_out = null_or(data.draw, out(16))
                status = call("dwm_pose_history_at", target, query, addr(T_out), outputs=present(T_out))
                if status == OK:
                    assert times and times[0] - tolerance <= query <= times[-1] + tolerance
                    assert C["dwm_se3_check"](addr(T_out), 1, 1e-5) == OK
                elif target is not None and T_out is not None and times and times[0] <= query <= times[-1]:
                    pytest.fail(f"dwm_pose_history_at({query}) inside [{times[0]}, {times[-1]}] failed")
            elif op == "size":
                n_out = null_or(data.draw, c_size_t(12345))
                call("dwm_pose_history_size", target, addr(n_out), outputs=present(n_out))
            elif op == "span":
                oldest, newest = null_or(data.draw, c_double(SENTINEL)), null_or(data.draw, c_double(SENTINEL))
                call("dwm_pose_history_span", target, addr(oldest), addr(newest),
                     outputs=present(oldest, newest))
            else:
                if call("dwm_pose_history_clear", target) == OK:
                    times = []
            assert _history_state(history) == (len(times), times[0] if times else None, times[-1] if times else None)
