"""Fuzz targets of the C ABI: the same through diffwam_exec.core's wrappers (typed errors, whatever they get) (the contract: fuzz_contract.py)."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from diffwam_exec import core
from diffwam_exec.errors import CoreError
from fuzz_contract import FUZZ_WARNINGS, fuzz
from fuzz_strategies import any_double, doubles, given_, pose_arrays

pytestmark = FUZZ_WARNINGS


@st.composite
def any_arrays(draw):
    """Arrays of awkward shapes and dtypes, as a caller of diffwam_exec.core might pass."""
    shape = draw(st.sampled_from([(), (0,), (4,), (16,), (4, 4), (3, 3), (1, 4, 4), (2, 4, 4), (4, 4, 1), (0, 4, 4)]))
    dtype = draw(st.sampled_from([np.float64, np.float32, np.int64, np.bool_, np.complex128, object]))
    size = int(np.prod(shape))
    values = np.eye(4).ravel()[:size] if size <= 16 and draw(st.booleans()) else draw(doubles(size)).ravel()
    if size == 16 and shape in ((4, 4), (1, 4, 4)) and draw(st.booleans()):
        values = draw(pose_arrays(1))
    try:
        array = np.resize(values, shape).astype(dtype)
    except (ValueError, OverflowError):
        array = np.zeros(shape, dtype)
    if draw(st.integers(0, 3)) == 0 and array.ndim >= 2:
        array = np.asfortranarray(array)
    return array


@fuzz
@given_(a=any_arrays(), b=any_arrays(), alpha=any_double)
def test_fuzz_core_wrappers_raise_typed_errors(a, b, alpha):
    """diffwam_exec.core's wrappers either answer or raise one of errors.py's types, whatever they get."""
    operations = [
        lambda: core.se3_check(a),
        lambda: core.se3_compose(a, b),
        lambda: core.se3_inverse(a),
        lambda: core.se3_interpolate(a, b, alpha),
        lambda: core.so3_from_quaternion(a),
        lambda: core.so3_to_quaternion(a),
        lambda: core.se3_yaw_ned(a),
        lambda: core.lift_proposal_arrays(a, b, a),
        lambda: core.qp_solve(a, b),
    ]
    for operation in operations:
        try:
            result = operation()
        except CoreError:
            continue
        for value in result if isinstance(result, tuple) else (result,):
            if isinstance(value, (np.ndarray, float)):
                assert np.isfinite(value).all()
