"""Fuzz targets of the C ABI: capture-time lifting (the contract: fuzz_contract.py)."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from fuzz_contract import C, FUZZ_WARNINGS, OK, addr, adopt, call, fuzz, fuzzes, handle_out, Handles, out, present
from fuzz_strategies import buffer_count, given_, null_or, nulls, pose_arrays, sizes

pytestmark = FUZZ_WARNINGS


@fuzzes("dwm_lift_proposal", "dwm_lifter_create", "dwm_lifter_destroy", "dwm_lifter_lift")
@fuzz
@given_(data=st.data(), n=sizes(5))
def test_fuzz_lifting(data, n):
    k = buffer_count(n, 4096)
    valid = not nulls.allowed  # then valid poses too, so that some lifts get through
    capture = null_or(data.draw, data.draw(pose_arrays(1, valid=valid)))
    T_b_c = null_or(data.draw, data.draw(pose_arrays(1, valid=valid)))
    proposal = null_or(data.draw, data.draw(pose_arrays(k, first_identity=True, valid=valid)))
    outputs = [null_or(data.draw, out(size)) for size in (16 * k, 16 * k, k)]
    lifted = call("dwm_lift_proposal", addr(capture), addr(T_b_c), addr(proposal), n, *map(addr, outputs),
                  outputs=present(*outputs))
    if n > 4096 or n == 0:
        assert lifted != OK

    handle = null_or(data.draw, handle_out())
    status = call("dwm_lifter_create", addr(T_b_c), addr(handle), outputs=present(handle))
    with Handles() as handles:
        lifter = handles.keep(adopt(status, handle, "dwm_lifter_destroy")) if handle is not None else None
        block = null_or(data.draw, out(33 * k))
        status = call("dwm_lifter_lift", null_or(data.draw, lifter), addr(capture), addr(proposal), n, addr(block),
                      outputs=present(block))
        if status == OK and lifted == OK:  # the same computation both ways
            np.testing.assert_array_equal(block, np.concatenate(outputs))
    C["dwm_lifter_destroy"](None)
