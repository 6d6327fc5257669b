"""The C ABI's contract, checked on every raw call of the fuzz targets (tests/python/fuzz/):
the header's functions bound through ctypes with signatures read from the header itself
(bypassing diffwam_exec.core's checks, so that the C side's own validation is what is exercised),
the header's structs mirrored, ``call`` (which checks what every call must do, below), handle
bookkeeping, and the registry of targets (``fuzzes``).

What every call must do (c_api.h's preamble and each function's comment):
  - return, with DWM_OK or one of the header's negative dwm_status values, never DWM_E_INTERNAL
    (which the header calls a bug);
  - on failure leave a fresh, non-empty dwm_last_error() and every output untouched (compared
    byte for byte with a sentinel fill), except what the header lets dwm_qp_solve and
    dwm_transition_plan write on failure;
  - on success leave no NaN or Inf in any output;
  - all or nothing for dwm_pose_history_push; every handle made is destroyed (counted here, and
    under AddressSanitizer checked by LeakSanitizer after the targets, test_zz_contract.py).

Examples per target: DIFFWAM_FUZZ_EXAMPLES (default 100, about 6 s here and 10-20 s under ASan on
2 cores; for a long run by hand, e.g. 5000). DIFFWAM_FUZZ_STATISTICS=1 (with -s) prints how often
each function returned each status. Against the sanitized core, as tools/run-tests runs it:
  LD_PRELOAD="$(g++ -print-file-name=libasan.so) $(g++ -print-file-name=libstdc++.so)" \\
    PYTHONMALLOC=malloc ASAN_OPTIONS=detect_leaks=1:leak_check_at_exit=0 \\
    DIFFWAM_CORE_LIBRARY=build-asan PYTHONPATH=python \\
    .venv/bin/python -m pytest -q --capture=sys tests/python/fuzz
"""

from __future__ import annotations

import ctypes
import math
import os
from ctypes import c_char_p, c_double, c_int, c_ubyte, c_void_p

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from c_header import DECLARATIONS, DEFINES, SCALAR_CTYPES, STATUS, STATUS_NAMES, type_tokens
from diffwam_exec.core._library import load_library

EXAMPLES = int(os.environ.get("DIFFWAM_FUZZ_EXAMPLES", "100"))
# Inputs are made to overflow on purpose.
FUZZ_WARNINGS = [pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                                           "ignore:invalid value encountered:RuntimeWarning")]
fuzz = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)


OK = STATUS["DWM_OK"]
OVERFLOW = STATUS["DWM_E_OVERFLOW"]
QP_FAILURES = {STATUS["DWM_E_INFEASIBLE"]: 1, STATUS["DWM_E_NOT_CONVERGED"]: 2, STATUS["DWM_E_NOT_CONVEX"]: 3}
ROTATION_TOLERANCE = DEFINES["DWM_ROTATION_TOLERANCE"]
MAX_TRANSLATION = DEFINES["DWM_MAX_TRANSLATION_M"]


def _ctype(declaration: str, is_return: bool):
    """The ctypes type of one C type: every pointer crosses as a raw address (c_void_p)."""
    tokens = type_tokens(declaration)
    if "*" in tokens:
        return c_char_p if is_return and tokens[0] == "char" else c_void_p
    base = tokens[0] if is_return else " ".join(tokens[:-1])  # a parameter ends with its name
    known = {**SCALAR_CTYPES, "void": None}
    assert base in known, f"no ctypes mapping for C type {base!r} ({declaration}): extend SCALAR_CTYPES"
    return known[base]


class _Counted:
    """A C function that counts its calls (test_zz_after_the_targets checks every one was made)."""

    __slots__ = ("function", "calls")

    def __init__(self, function) -> None:
        self.function, self.calls = function, 0

    def __call__(self, *args):
        self.calls += 1
        return self.function(*args)


def _bind() -> dict:
    library = load_library()  # a CDLL of our own: diffwam_exec.core's function objects keep their declarations
    functions = {}
    for name, (restype, params) in DECLARATIONS.items():
        function = getattr(library, name)
        function.restype = _ctype(restype, True)
        function.argtypes = [_ctype(param, False) for param in params]
        functions[name] = _Counted(function)
    return functions


C = _bind()


class ContinuityTolerance(ctypes.Structure):
    _fields_ = [(n, c_double) for n in ("position_m", "velocity_m_s", "acceleration_m_s2", "yaw_rad", "yaw_rate_rad_s")]


class TrackingModel(ctypes.Structure):
    _fields_ = [("error_dynamics", c_double * 27), ("jerk_noise_psd", c_double * 3)]


class QpSettings(ctypes.Structure):
    _fields_ = [("max_iterations", c_int), ("feasibility_tolerance", c_double)]


class QpInfo(ctypes.Structure):
    _fields_ = [("status", c_int), ("iterations", c_int), ("objective", c_double), ("max_violation", c_double)]


class TransitionSettings(ctypes.Structure):
    _fields_ = [("max_velocity", c_double * 4), ("max_acceleration", c_double * 4), ("max_jerk", c_double * 4),
                ("tracking_weight", c_double), ("bound_samples", c_int), ("continuous_acceleration", c_int),
                ("qp", QpSettings)]


class TransitionInfo(ctypes.Structure):
    _fields_ = [("status", c_int), ("failed_axis", c_int), ("acceleration_continuous", c_int), ("iterations", c_int),
                ("objective", c_double), ("max_violation", c_double)]


class MavlinkIds(ctypes.Structure):
    _fields_ = [(n, c_int) for n in ("seq", "system_id", "component_id", "target_system", "target_component")]


SENTINEL = -8.125e299  # finite, so a part an OK call rightly leaves alone does not read as a NaN
HANDLE_SENTINEL = 0x5E571E0  # what an out-handle holds before the call
HUGE_COUNTS = [2**24 + 1, 2**32 + 1, 2**62, 2**63, 2**64 - 1]
LIVE_HANDLES: dict[int, str] = {}  # address -> its destroy function
STATISTICS: dict[str, dict[int, int]] = {name: {} for name in DECLARATIONS}  # name -> status -> calls


def out(n: int) -> np.ndarray:
    return np.full(n, SENTINEL)


def present(*xs) -> list:
    """The outputs that are not NULL."""
    return [x for x in xs if x is not None]


def handle_out() -> c_void_p:
    return c_void_p(HANDLE_SENTINEL)


def addr(x):
    if x is None:
        return None
    if isinstance(x, np.ndarray):
        assert x.dtype == np.float64 and x.flags.c_contiguous
        return x.ctypes.data
    return ctypes.addressof(x)


def _bytes(x) -> bytes:
    return x.tobytes() if isinstance(x, np.ndarray) else ctypes.string_at(ctypes.addressof(x), ctypes.sizeof(x))


def _doubles(x, skip=()) -> list[float]:
    """The float64 values in an output (a struct's fields but those named in skip)."""
    if isinstance(x, np.ndarray):
        return x.ravel().tolist()
    if isinstance(x, c_double):
        return [x.value]
    if isinstance(x, ctypes.Structure):
        values = []
        for name, kind in x._fields_:
            if name in skip:
                continue
            value = getattr(x, name)
            if kind is c_double:
                values.append(value)
            elif isinstance(value, ctypes.Array) and kind._type_ is c_double:
                values.extend(value)
            elif isinstance(value, ctypes.Structure):
                values.extend(_doubles(value))
        return values
    return []


def call(name: str, *args, outputs=(), failure_writes=lambda status: ()) -> int:
    """``name(*args)``, checking the contract. ``outputs``: the buffers and ctypes objects it may
    write (pre-filled by the caller); ``failure_writes(status)``: those the header lets it write
    also on that failure. Returns the status."""
    marker = None
    if name != "dwm_noop3":  # a known message, which a failure must replace with its own
        assert C["dwm_noop3"](None, None, None) == STATUS["DWM_E_NULL_POINTER"]
        marker = C["dwm_last_error"]()
    before = [_bytes(x) for x in outputs]
    status = C[name](*args)
    STATISTICS[name][status] = STATISTICS[name].get(status, 0) + 1
    assert status in STATUS_NAMES, f"{name} returned {status}, not a dwm_status"
    message = C["dwm_last_error"]()
    if status == STATUS["DWM_E_INTERNAL"]:
        raise AssertionError(f"{name}: DWM_E_INTERNAL (a core bug): {message!r}")
    if status == OK:
        for x in outputs:
            values = _doubles(x)
            assert all(math.isfinite(v) for v in values), \
                f"{name}{args} returned DWM_OK with a NaN or Inf output: {values if len(values) <= 16 else '...'}"
        return status
    assert status < 0
    assert message and message != marker, f"{name} failed ({STATUS_NAMES[status]}) without a message of its own"
    message.decode("utf-8")
    allowed = {id(x) for x in failure_writes(status)}
    for x, old in zip(outputs, before):
        if id(x) not in allowed:
            assert _bytes(x) == old, f"{name} failed ({STATUS_NAMES[status]}: {message!r}) but wrote an output"
    return status


def adopt(status: int, handle: c_void_p, destroy: str):
    """The handle an OK call made (registered until destroyed), or None."""
    if status != OK:
        assert handle.value == HANDLE_SENTINEL
        return None
    assert handle.value not in (None, HANDLE_SENTINEL)
    assert handle.value not in LIVE_HANDLES
    LIVE_HANDLES[handle.value] = destroy
    return handle.value


def destroy(handle) -> None:
    if handle is not None:
        C[LIVE_HANDLES.pop(handle)](handle)


class Handles:
    """Destroys every handle made inside it."""

    def __enter__(self):
        self.made = []
        return self

    def keep(self, handle):
        if handle is not None:
            self.made.append(handle)
        return handle

    def __exit__(self, *exc):
        for handle in self.made:
            destroy(handle)


def span_of(reference) -> tuple[float, float]:
    start, expiry = c_double(), c_double()
    assert call("dwm_reference_span", reference, addr(start), addr(expiry), outputs=[start, expiry]) == OK
    return start.value, expiry.value


TARGETS: dict[str, list[str]] = {}


def fuzzes(*names: str):
    def register(test):
        for name in names:
            TARGETS.setdefault(name, []).append(test.__name__)
        return test

    return register


def _check_new_reference(reference) -> None:
    """A reference an OK call made: finite span, samples at both ends finite or (coefficients of
    extreme magnitude, made from such a reference) refused as DWM_E_OVERFLOW."""
    start, expiry = span_of(reference)
    assert math.isfinite(start) and math.isfinite(expiry) and start < expiry
    for t in (start, expiry):
        sample = out(14)
        assert call("dwm_reference_evaluate", reference, t, addr(sample), outputs=[sample]) in (OK, OVERFLOW)


def _frame_buffer(capacity: int):
    """Exactly as many bytes as the capacity claims (at most 66: the frame is 65)."""
    buffer = (c_ubyte * max(1, min(capacity, 66)))()
    ctypes.memset(buffer, 0xAB, ctypes.sizeof(buffer))
    return buffer
