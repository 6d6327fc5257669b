"""Fuzz targets of the C ABI: versions, status names and the no-ops (the contract: fuzz_contract.py)."""

from __future__ import annotations

import re

from hypothesis import strategies as st

from c_header import DEFINES, STATUS_NAMES
from fuzz_contract import C, FUZZ_WARNINGS, OK, SENTINEL, addr, call, fuzz, fuzzes, out, present
from fuzz_strategies import given_, null_or, raw

pytestmark = FUZZ_WARNINGS


@fuzzes("dwm_status_name", "dwm_abi_version", "dwm_version", "dwm_noop", "dwm_last_error")
@fuzz
@given_(status=st.one_of(st.integers(-(2**31), 2**31 - 1), st.sampled_from(sorted(STATUS_NAMES))))
def test_fuzz_status_name_and_constants(status):
    assert C["dwm_status_name"](status).decode() == STATUS_NAMES.get(status, "unknown status")
    assert C["dwm_abi_version"]() == int(DEFINES["DWM_ABI_VERSION"])
    assert re.fullmatch(rb"\d+\.\d+\.\d+", C["dwm_version"]())
    assert C["dwm_noop"]() == OK
    assert C["dwm_last_error"]() is not None


@fuzzes("dwm_noop3")
@fuzz
@given_(data=st.data())
def test_fuzz_noop3(data):
    a, b = (null_or(data.draw, data.draw(raw(16))) for _ in range(2))
    result = null_or(data.draw, out(16))
    status = call("dwm_noop3", addr(a), addr(b), addr(result), outputs=present(result))
    assert (status == OK) == (a is not None and b is not None and result is not None)
    assert result is None or (result == SENTINEL).all()  # "does nothing", also on success
