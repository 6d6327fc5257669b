"""Fuzz targets of the C ABI: references (the contract: fuzz_contract.py)."""

from __future__ import annotations

import math
from ctypes import c_double, c_size_t

import numpy as np
from hypothesis import strategies as st

from c_header import STATUS
from fuzz_contract import (
    C,
    FUZZ_WARNINGS,
    HUGE_COUNTS,
    OK,
    SENTINEL,
    _check_new_reference,
    addr,
    adopt,
    call,
    ContinuityTolerance,
    fuzz,
    fuzzes,
    handle_out,
    Handles,
    out,
    present,
    span_of,
)
from fuzz_strategies import (
    _reference_and_time,
    any_double,
    buffer_count,
    doubles,
    given_,
    null_or,
    raw,
    reference_specs,
    references,
    slices,
    time_arrays,
    times_around,
)

pytestmark = FUZZ_WARNINGS


@fuzzes("dwm_reference_create", "dwm_reference_destroy", "dwm_reference_coefficients",
        "dwm_reference_segment_count", "dwm_reference_span", "dwm_reference_extrema")
@fuzz
@given_(data=st.data(), n=st.one_of(st.integers(1, 4), st.just(0), st.sampled_from([2**20 + 1] + HUGE_COUNTS)))
def test_fuzz_reference_create(data, n):
    k = buffer_count(n, 2**20)
    if k == n and n:
        knots, coefficients = data.draw(reference_specs(n))
    else:
        knots, coefficients = data.draw(time_arrays(k + 1)), data.draw(raw(32 * k))
    handle = null_or(data.draw, handle_out())
    status = call("dwm_reference_create", addr(null_or(data.draw, knots)), n, addr(null_or(data.draw, coefficients)),
                  addr(handle), outputs=present(handle))
    if not 1 <= n <= 2**20:
        assert status != OK
    C["dwm_reference_destroy"](None)
    if handle is None or status != OK:
        return
    with Handles() as handles:
        reference = handles.keep(adopt(status, handle, "dwm_reference_destroy"))
        assert span_of(reference) == (knots[0], knots[-1])
        count = c_size_t()
        assert call("dwm_reference_segment_count", reference, addr(count), outputs=[count]) == OK
        assert count.value == n
        assert call("dwm_reference_segment_count", null_or(data.draw, reference), None) == STATUS["DWM_E_NULL_POINTER"]
        start, expiry = null_or(data.draw, c_double(SENTINEL)), null_or(data.draw, c_double(SENTINEL))
        call("dwm_reference_span", null_or(data.draw, reference), addr(start), addr(expiry),
             outputs=present(start, expiry))
        # The copy out: lengths right, off by one, zero or huge.
        knots_length, values_length = n + 1, 32 * n
        if data.draw(st.booleans()):
            knots_length = data.draw(st.sampled_from([n + 1, n, n + 2, 0, 2**63, 2**64 - 1]))
            values_length = data.draw(st.sampled_from([32 * n, 32 * n - 1, 32 * n + 1, 0, 2**64 - 1]))
        knots_out = null_or(data.draw, out(buffer_count(knots_length, 4096)))
        values_out = null_or(data.draw, out(buffer_count(values_length, 4096)))
        status = call("dwm_reference_coefficients", null_or(data.draw, reference), addr(knots_out), knots_length,
                      addr(values_out), values_length, outputs=present(knots_out, values_out))
        if status == OK:
            np.testing.assert_array_equal(knots_out, knots)
            np.testing.assert_array_equal(values_out, coefficients)
        # Exact extrema: any finite polynomials (or an overflow status), both outputs or neither.
        peaks, down = null_or(data.draw, out(12)), null_or(data.draw, out(2))
        status = call("dwm_reference_extrema", null_or(data.draw, reference), addr(peaks), addr(down),
                      outputs=present(peaks, down))
        if status == OK:
            assert np.all(peaks >= 0.0) and down[0] <= down[1]


@fuzzes("dwm_reference_create_cubic_spline")
@fuzz
@given_(data=st.data(), n=st.one_of(st.integers(0, 7), st.sampled_from([2**20 + 1] + HUGE_COUNTS)))
def test_fuzz_reference_cubic_spline(data, n):
    k = buffer_count(n, 2**20)
    t = null_or(data.draw, data.draw(time_arrays(k, min_step=data.draw(st.sampled_from([1e-9, 1e-3, 5e-324])))))
    p = null_or(data.draw, data.draw(doubles(3 * k, -1e3, 1e3)))
    yaw = null_or(data.draw, data.draw(doubles(k, -10.0, 10.0)))
    handle = null_or(data.draw, handle_out())
    status = call("dwm_reference_create_cubic_spline", addr(t), addr(p), addr(yaw), n, addr(handle),
                  outputs=present(handle))
    if not 2 <= n <= 2**20:
        assert status != OK
    if handle is None or status != OK:
        return
    with Handles() as handles:
        reference = handles.keep(adopt(status, handle, "dwm_reference_destroy"))
        assert span_of(reference) == (t[0], t[-1])
        samples = out(14 * n)  # OK means finite samples at every sample time
        assert call("dwm_reference_evaluate_many", reference, addr(t), n, addr(samples), outputs=[samples]) == OK


@fuzzes("dwm_reference_evaluate", "dwm_reference_evaluate_many", "dwm_reference_axis_derivatives",
        "dwm_reference_axis_derivatives_many")
@fuzz
@given_(data=st.data(), n=st.integers(0, 6),
        axis=st.one_of(st.integers(0, 3), st.sampled_from([-1, 4, -(2**31), 2**31 - 1])))
def test_fuzz_reference_evaluation(data, n, axis):
    with Handles() as handles:
        reference, start, expiry, target, t = _reference_and_time(data, handles)
        sample = null_or(data.draw, out(14))
        status = call("dwm_reference_evaluate", target, t, addr(sample), outputs=present(sample))
        if target is not None and sample is not None:
            assert (status == OK) == (start <= t <= expiry)
        ts = null_or(data.draw, np.array([data.draw(times_around(start, expiry)) for _ in range(n)]))
        samples = null_or(data.draw, out(14 * n))
        status = call("dwm_reference_evaluate_many", target, addr(ts), n, addr(samples),
                      outputs=present(samples))
        if status == OK and sample is not None and n and ts[0] == t:
            np.testing.assert_array_equal(samples[:14], sample)
        derivatives = null_or(data.draw, out(4))
        status = call("dwm_reference_axis_derivatives", target, t, axis, addr(derivatives),
                      outputs=present(derivatives))
        if status == OK:
            assert 0 <= axis <= 3 and start <= t <= expiry
        many = null_or(data.draw, out(4 * n))
        call("dwm_reference_axis_derivatives_many", target, addr(ts), n, axis, addr(many),
             outputs=present(many))


@fuzzes("dwm_reference_retime", "dwm_reference_shift", "dwm_reference_slice")
@fuzz
@given_(data=st.data(), speed=st.one_of(st.floats(0.01, 100.0), any_double),
        dt=st.one_of(st.floats(-1e3, 1e3), any_double))
def test_fuzz_reference_transforms(data, speed, dt):
    with Handles() as handles:
        reference = data.draw(references(handles))
        span = span_of(reference) if reference is not None else (0.0, 1.0)
        for name, *args in (("dwm_reference_retime", speed), ("dwm_reference_shift", dt),
                            ("dwm_reference_slice", *data.draw(slices(*span)))):
            handle = null_or(data.draw, handle_out())
            status = call(name, reference, *args, addr(handle), outputs=present(handle))
            if handle is not None:
                made = handles.keep(adopt(status, handle, "dwm_reference_destroy"))
                if made is not None:
                    _check_new_reference(made)


@fuzzes("dwm_reference_concatenate")
@fuzz
@given_(data=st.data(), gap=st.sampled_from([0.0, 0.0, 1e-10, -1e-10, 2e-9, 1.0]),
        limits=st.lists(st.sampled_from([math.inf, math.inf, 0.0, 1e-9, 1e-3, 1.0, 1e3]), min_size=5, max_size=5),
        broken=st.one_of(st.none(), st.tuples(st.integers(0, 4), any_double)))
def test_fuzz_reference_concatenate(data, gap, limits, broken):
    if broken is not None:
        limits[broken[0]] = broken[1]
    with Handles() as handles:
        first = data.draw(references(handles))
        second = data.draw(references(handles))
        if first is not None and second is not None:  # move second to start where first expires (+ gap)
            shifted = handle_out()
            status = call("dwm_reference_shift", second, span_of(first)[1] + gap - span_of(second)[0], addr(shifted),
                          outputs=[shifted])
            second = handles.keep(adopt(status, shifted, "dwm_reference_destroy")) or second
        tolerance = null_or(data.draw, ContinuityTolerance(*limits))
        handle = null_or(data.draw, handle_out())
        status = call("dwm_reference_concatenate", first, second, addr(tolerance), addr(handle),
                      outputs=present(handle))
        if handle is not None:
            made = handles.keep(adopt(status, handle, "dwm_reference_destroy"))
            if made is not None:
                assert all(limit >= 0.0 for limit in limits)
                _check_new_reference(made)
