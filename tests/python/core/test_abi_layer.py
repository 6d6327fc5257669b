"""``diffwam_exec.core._abi`` held to ``include/diffwam/c_api.h``: every function declared once
with the header's types and its prototype beside it, the structs' fields, the constants and the
statuses. A change to the header that the Python side does not follow fails here, not in flight."""

from __future__ import annotations

import ctypes
import re
from ctypes import c_char_p, c_void_p
from pathlib import Path

from c_header import (DECLARATIONS, DEFINES, HEADER_TEXT, SCALAR_CTYPES as SCALARS, STATUS, strip_comments,
                      struct_fields, type_tokens)
from diffwam_exec.core import _abi
from diffwam_exec.errors import ERROR_BY_STATUS

ABI_SOURCE = Path(_abi.__file__).read_text()


def expected_ctype(declaration: str, is_return: bool):
    """The ctypes type the layer must use for one C type: a pointer to a header struct is a
    POINTER of its mirror, a handle or an array is a raw address (c_void_p)."""
    tokens = type_tokens(declaration)
    base = tokens[0]
    if tokens.count("*") == 1 and hasattr(_abi, base) and isinstance(getattr(_abi, base), type):
        return ctypes.POINTER(getattr(_abi, base))
    if tokens.count("*") == 2:
        return ctypes.POINTER(c_void_p)  # a handle written by a create function
    if "*" in tokens:
        return c_char_p if is_return and base == "char" else c_void_p
    if is_return:
        return None if base == "void" else SCALARS[base]
    return SCALARS[" ".join(tokens[:-1])]


def accepted_ctypes(declaration: str) -> tuple:
    """A parameter's ctypes type, or for a pointer to a scalar also POINTER of the scalar (an
    out-value the wrapper passes with byref)."""
    expected = expected_ctype(declaration, False)
    tokens = type_tokens(declaration)
    if tokens.count("*") == 1 and tokens[0] in SCALARS:
        return expected, ctypes.POINTER(SCALARS[tokens[0]])
    return (expected,)


def test_every_header_function_is_declared_with_the_headers_types():
    for name, (restype, params) in DECLARATIONS.items():
        function = getattr(_abi, name)
        assert function.restype == expected_ctype(restype, True), name
        assert len(function.argtypes) == len(params), name
        for argtype, param in zip(function.argtypes, params):
            assert argtype in accepted_ctypes(param), (name, param, argtype)
    declared = set(re.findall(r"^(dwm_\w+) = _declare\(", ABI_SOURCE, re.M))
    assert declared == set(DECLARATIONS)


def test_each_declaration_has_the_headers_prototype_beside_it():
    blocks = re.findall(r"((?:^# .*\n)+)(dwm_\w+) = _declare\(", ABI_SOURCE, re.M)
    assert len(blocks) == len(DECLARATIONS)
    for comment, name in blocks:
        prototype = " ".join(line[2:].strip() for line in comment.splitlines())
        restype, params = DECLARATIONS[name]
        assert " ".join(prototype.split()) == f"{restype} {name}({', '.join(params) or 'void'});"


def test_the_layer_follows_the_headers_order():
    order = re.findall(r"\bDWM_API\s+[^;(){}]*?\b(dwm_\w+)\s*\(", strip_comments(HEADER_TEXT))
    assert re.findall(r"^(dwm_\w+) = _declare\(", ABI_SOURCE, re.M) == order


def test_the_structs_carry_the_headers_fields():
    for name in ("dwm_continuity_tolerance", "dwm_tracking_model", "dwm_qp_settings", "dwm_qp_info",
                 "dwm_transition_settings", "dwm_transition_info", "dwm_mavlink_ids"):
        mirrored = [field for field, _ in getattr(_abi, name)._fields_]
        assert mirrored == struct_fields(HEADER_TEXT, name), name


def test_the_constants_are_the_headers():
    assert _abi.EXPECTED_ABI_VERSION == DEFINES["DWM_ABI_VERSION"] == _abi.dwm_abi_version()
    for constant in ("MAX_TRANSLATION_M", "REFERENCE_AXES", "MAX_DEGREE", "COEFFICIENTS", "SAMPLE_SIZE", "MAX_BATCH",
                     "TRANSITION_COEFFICIENTS", "MAVLINK_SETPOINT_FRAME_MAX", "QP_NOT_RUN", "QP_SOLVED",
                     "QP_INFEASIBLE", "QP_MAX_ITERATIONS", "QP_NOT_CONVEX"):
        assert getattr(_abi, constant) == DEFINES[f"DWM_{constant}"], constant


def test_every_status_has_its_exception_and_name():
    for name, value in STATUS.items():
        if value == 0:
            continue
        assert ERROR_BY_STATUS[value].status_name == name
        assert _abi.dwm_status_name(value).decode() == name
    assert set(ERROR_BY_STATUS) == {value for value in STATUS.values() if value != 0}
