"""Fuzz targets of the C ABI: state propagation Phi (the contract: fuzz_contract.py)."""

from __future__ import annotations

import math
from ctypes import c_double

import numpy as np
from hypothesis import strategies as st

from fuzz_contract import (
    FUZZ_WARNINGS,
    OK,
    SENTINEL,
    addr,
    call,
    fuzz,
    fuzzes,
    Handles,
    out,
    present,
    span_of,
    TrackingModel,
)
from fuzz_strategies import any_double, doubles, given_, null_or, references, seeds, times_around, tracking_models

pytestmark = FUZZ_WARNINGS


@fuzzes("dwm_tracking_model_second_order")
@fuzz
@given_(data=st.data())
def test_fuzz_tracking_model_second_order(data):
    parameters = [null_or(data.draw, data.draw(doubles(3, 0.0, 10.0))) for _ in range(4)]
    model = null_or(data.draw, TrackingModel(error_dynamics=(c_double * 27)(*[SENTINEL] * 27),
                                             jerk_noise_psd=(c_double * 3)(*[SENTINEL] * 3)))
    status = call("dwm_tracking_model_second_order", *map(addr, parameters), addr(model),
                  outputs=present(model))
    if status == OK:
        omega, zeta, lag, psd = parameters
        assert (omega > 0).all() and (zeta > 0).all() and (lag > 0).all() and (psd >= 0).all()


@fuzzes("dwm_propagate_state")
@fuzz
@given_(data=st.data(), fraction=st.one_of(st.floats(0.0, 1.0), st.floats(1.0, 2.0), st.just(-0.1)),
        horizon=st.one_of(st.none(), any_double))
def test_fuzz_propagate_state(data, fraction, horizon):
    with Handles() as handles:
        committed = data.draw(references(handles))
        span = span_of(committed) if committed is not None else (0.0, 1.0)
        t = data.draw(times_around(*span))
        if horizon is None:  # mostly t + horizon inside the reference too
            horizon = fraction * (span[1] - t) if math.isfinite(t) else 1.0
        model = null_or(data.draw, data.draw(tracking_models()))
        s = null_or(data.draw, data.draw(doubles(9, -10.0, 10.0)))
        kind = data.draw(st.sampled_from(["covariance", "covariance", "asymmetric", "random"]))
        if kind == "random":
            P = data.draw(doubles(81, -10.0, 10.0))
        else:
            scale = data.draw(st.sampled_from([0.0, 1e-3, 1.0, 1e3]))
            M = np.random.default_rng(data.draw(seeds)).normal(size=(9, 9)) * scale
            P = M @ M.T
            if kind == "asymmetric":
                P[0, 1] += data.draw(st.sampled_from([1e-12, 1e-6, 1.0]))
            P = P.ravel().copy()
        P = null_or(data.draw, P)
        s_out, P_out = null_or(data.draw, out(9)), null_or(data.draw, out(81))
        call("dwm_propagate_state", committed, addr(model), t, addr(s), addr(P), horizon, addr(s_out), addr(P_out),
             outputs=present(s_out, P_out))
