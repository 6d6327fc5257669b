"""Fuzz targets for every function of the C ABI, include/diffwam/c_api.h.

Each function is called raw through ctypes, with signatures read from the header itself and
bypassing diffwam_exec.core's shape and type checks, so what is exercised is the C side's own validation.
Inputs: random bytes read as float64 arrays; valid poses, times and references with one thing
broken (NaN, Inf, huge, subnormal, a non-orthonormal or reflected rotation, a damaged bottom row, a
translation beyond DWM_MAX_TRANSLATION_M, times not increasing, a time outside a span); NULL for
any pointer; counts that are zero, small (with buffers of exactly that many values, so that
AddressSanitizer sees any access past them) or beyond a documented limit (with a one-element
buffer: the call must refuse before touching it).

What every call must do (c_api.h's preamble and each function's comment):
  - return, with DWM_OK or one of the header's negative dwm_status values, never DWM_E_INTERNAL
    (which the header calls a bug);
  - on failure leave a fresh, non-empty dwm_last_error() and every output untouched (compared
    byte for byte with a sentinel fill), except what the header lets dwm_qp_solve and
    dwm_transition_plan write on failure;
  - on success leave no NaN or Inf in any output;
  - all or nothing for dwm_pose_history_push; every handle made is destroyed (counted here, and
    under AddressSanitizer checked by LeakSanitizer at the end of the module).

Every function the header declares must have a target (test_every_c_function_has_a_fuzz_target).

Examples per target: DIFFWAM_FUZZ_EXAMPLES (default 100, about 6 s here and 10-20 s under ASan on
2 cores; for a long run by hand, e.g. 5000). DIFFWAM_FUZZ_STATISTICS=1 (with -s) prints how often
each function returned each status. Against the sanitized core, as tools/run-tests runs it:
  LD_PRELOAD="$(g++ -print-file-name=libasan.so) $(g++ -print-file-name=libstdc++.so)" \\
    PYTHONMALLOC=malloc ASAN_OPTIONS=detect_leaks=1:leak_check_at_exit=0 \\
    DIFFWAM_CORE_LIBRARY=build-asan PYTHONPATH=python \\
    .venv/bin/python -m pytest -q --capture=sys tests/python/test_fuzz_c_abi.py
"""

from __future__ import annotations

import ctypes
import math
import os
import re
from ctypes import c_char_p, c_double, c_int, c_size_t, c_ubyte, c_uint32, c_void_p
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

from diffwam_exec import core
from diffwam_exec.core._library import load_library
from diffwam_exec.errors import CoreError

from c_header import DECLARATIONS, DEFINES, HEADER_TEXT, STATUS, STATUS_NAMES, struct_fields

EXAMPLES = int(os.environ.get("DIFFWAM_FUZZ_EXAMPLES", "100"))
# Inputs are made to overflow on purpose.
pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                                        "ignore:invalid value encountered:RuntimeWarning")
fuzz = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)

# ---- The header, read as the source of truth (c_header.py) ------------------------------------

OK = STATUS["DWM_OK"]
OVERFLOW = STATUS["DWM_E_OVERFLOW"]
QP_FAILURES = {STATUS["DWM_E_INFEASIBLE"]: 1, STATUS["DWM_E_NOT_CONVERGED"]: 2, STATUS["DWM_E_NOT_CONVEX"]: 3}
ROTATION_TOLERANCE = DEFINES["DWM_ROTATION_TOLERANCE"]
MAX_TRANSLATION = DEFINES["DWM_MAX_TRANSLATION_M"]


def test_the_python_rotation_tolerance_is_the_cores():
    from diffwam_exec import checks

    assert checks.ROTATION_TOLERANCE == core.ROTATION_TOLERANCE == ROTATION_TOLERANCE


def _ctype(declaration: str, is_return: bool):
    """The ctypes type of one C type: every pointer crosses as a raw address (c_void_p)."""
    tokens = re.sub(r"\bconst\b", " ", declaration).replace("*", " * ").split()
    if "*" in tokens:
        return c_char_p if is_return and tokens[0] == "char" else c_void_p
    base = tokens[0] if is_return else " ".join(tokens[:-1])  # a parameter ends with its name
    known = {"int": c_int, "size_t": c_size_t, "double": c_double, "uint32_t": c_uint32, "void": None}
    assert base in known, f"no ctypes mapping for C type {base!r} ({declaration}): extend _ctype"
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

# ---- The structs of the header, mirrored ---------------------------------------------------------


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


def test_structs_mirror_the_header():
    """Field names and order of the mirrored structs are the header's (sizes follow from them)."""
    for struct in (ContinuityTolerance, TrackingModel, QpSettings, QpInfo, TransitionSettings, TransitionInfo,
                   MavlinkIds):
        c_name = "dwm_" + re.sub(r"(?<!^)([A-Z])", r"_\1", struct.__name__).lower()
        fields = struct_fields(HEADER_TEXT, c_name)
        mirrored = [name for name, _ in struct._fields_]
        if struct is TrackingModel:
            mirrored = ["error_dynamics", "jerk_noise_psd"]  # double[3][9] flattened here
        assert fields == mirrored, c_name


# ---- Calling with the contract checked -----------------------------------------------------------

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


# ---- Strategies ---------------------------------------------------------------------------------

seeds = st.integers(0, 2**32 - 1)
SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-6, 1e-12, 1e-300, 5e-324, -5e-324, 1e7, -1e7, np.nextafter(1e7, np.inf),
           1e8, 1e100, 1e300, 1.7976931348623157e308, -1.7976931348623157e308, math.inf, -math.inf, math.nan,
           -math.nan, np.frombuffer(bytes.fromhex("0100000000f07f7f")[::-1], np.float64)[0].item()]
specials = st.sampled_from(SPECIAL)
any_double = st.one_of(specials, st.floats(), st.floats(-10.0, 10.0))


def null_or(draw, value):
    """``value``, or NULL one time in 16 (or never, with nulls.allowed off for this example)."""
    return None if nulls.allowed and draw(st.integers(0, 15)) == 0 else value


class nulls:
    """Whether null_or may give NULL: off for one example in four (so that calls with many pointer
    arguments also get all of them), drawn at the start of each example by the given_ wrapper."""

    allowed = True


def given_(**strategies):
    """hypothesis.given, with nulls.allowed drawn first for each example."""
    def decorate(test):
        @given(_nulls_allowed=st.integers(0, 3).map(bool), **strategies)
        def wrapper(_nulls_allowed, **kwargs):
            nulls.allowed = _nulls_allowed
            try:
                test(**kwargs)
            finally:
                nulls.allowed = True
        wrapper.__name__ = test.__name__
        wrapper.__doc__ = test.__doc__
        wrapper.__module__ = test.__module__
        return wrapper
    return decorate


def uniform(n: int, low: float, high: float):
    """n values uniform in [low, high] (no special ones)."""
    return seeds.map(lambda seed: np.random.default_rng(seed).uniform(low, high, n))


def raw(n: int):
    """n float64 values from random bytes (any bit pattern: NaNs, subnormals, huge)."""
    return st.binary(min_size=8 * n, max_size=8 * n).map(lambda b: np.frombuffer(b, np.float64).copy())


@st.composite
def doubles(draw, n: int, low: float = -10.0, high: float = 10.0):
    """n values: moderate, then maybe a few special ones, or random bytes."""
    mode = draw(st.sampled_from(["moderate", "moderate", "special", "bytes"]))
    if mode == "bytes":
        return draw(raw(n))
    values = np.random.default_rng(draw(seeds)).uniform(low, high, n)
    if mode == "special" and n:
        for _ in range(draw(st.integers(1, 3))):
            values[draw(st.integers(0, n - 1))] = draw(any_double)
    return values


def random_rotations(rng, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


POSE_DAMAGE = ["value", "scale", "shear", "reflect", "bottom", "translation", "zero", "transpose"]


def damage_pose(T: np.ndarray, how: str, rng, value: float) -> None:
    """Breaks one (4, 4) pose in place, one way a caller might."""
    i, j = int(rng.integers(3)), int(rng.integers(3))
    small = float(rng.choice([3e-7, 1.5e-6, 1e-4, 0.3]))  # around the tolerance and far beyond
    if how == "value":
        T[int(rng.integers(4)), int(rng.integers(4))] = value
    elif how == "scale":
        T[:3, :3] *= 1.0 + small
    elif how == "shear":
        T[i, j] += small
    elif how == "reflect":
        T[:3, j] *= -1.0
    elif how == "bottom":
        T[3, int(rng.integers(4))] += small
    elif how == "translation":
        beyond = [np.nextafter(MAX_TRANSLATION, np.inf), 1.5e7, 1e300]
        T[i, 3] = float(rng.choice([1.0, -1.0])) * float(rng.choice(beyond))
    elif how == "zero":
        T[:] = 0.0
    else:
        T[:] = T.T.copy()


@st.composite
def pose_arrays(draw, n: int, first_identity: bool = False, valid: bool = False):
    """n poses, (n*16,) row-major: valid ones, valid ones with some broken, or random bytes."""
    mode = "valid" if valid else draw(st.sampled_from(["valid", "valid", "broken", "broken", "bytes"]))
    if mode == "bytes":
        return draw(raw(16 * n))
    rng = np.random.default_rng(draw(seeds))
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = random_rotations(rng, n)
    scale = draw(st.sampled_from([0.0, 1.0, 100.0, 1e4, 0.999 * MAX_TRANSLATION]))
    T[:, :3, 3] = rng.uniform(-scale, scale, (n, 3))
    T[:, 3, 3] = 1.0
    if first_identity and n and draw(st.integers(0, 7)):
        T[0] = np.eye(4)
    if mode == "broken" and n:
        for _ in range(draw(st.integers(1, 2))):
            damage_pose(T[draw(st.integers(0, n - 1))], draw(st.sampled_from(POSE_DAMAGE)), rng, draw(any_double))
    return T.reshape(-1).copy()


TIME_DAMAGE = ["repeat", "back", "value", "swap"]


@st.composite
def time_arrays(draw, n: int, start=None, min_step: float = 1e-9):
    """n times: strictly increasing (steps log-uniform from min_step to 10 s), maybe broken, or bytes."""
    mode = draw(st.sampled_from(["valid", "valid", "valid", "broken", "bytes"]))
    if mode == "bytes":
        return draw(raw(n))
    rng = np.random.default_rng(draw(seeds))
    if start is None:
        start = draw(st.one_of(st.sampled_from([0.0, 1.0, -5.0, 1e6, 1.7e9]), st.floats(-1e4, 1e4)))
    steps = 10.0 ** rng.uniform(math.log10(min_step), 1.0, max(n - 1, 0))
    t = start + np.concatenate([[0.0], np.cumsum(steps)])[:n]
    if mode == "broken" and n:
        k = draw(st.integers(0, n - 1))
        how = draw(st.sampled_from(TIME_DAMAGE))
        if how == "repeat" and k:
            t[k] = t[k - 1]
        elif how == "back" and k:
            t[k] = t[k - 1] - steps[k - 1]
        elif how == "swap" and k:
            t[k - 1], t[k] = t[k], t[k - 1]
        else:
            t[k] = draw(any_double)
    return t


@st.composite
def reference_specs(draw, n: int | None = None, valid: bool = False):
    """(knots, coefficients) for dwm_reference_create, n segments (1 to 4 if not given); with
    valid=True always accepted."""
    if n is None:
        n = draw(st.integers(1, 4))
    if valid:
        rng = np.random.default_rng(draw(seeds))
        steps = rng.uniform(0.05, 3.0, n)
        knots = draw(st.sampled_from([0.0, 10.0, 1.7e9])) + np.concatenate([[0.0], np.cumsum(steps)])
        scale = np.array([3.0, 1.0, 0.3, 0.1, 0.03, 0.01, 0.003, 0.001])
        coefficients = rng.normal(size=(n, 4, 8)) * scale * draw(st.sampled_from([0.0, 0.1, 1.0, 10.0]))
        return knots, coefficients.reshape(-1)
    knots = draw(time_arrays(n + 1))
    mode = draw(st.sampled_from(["moderate", "moderate", "large", "special", "bytes"]))
    if mode == "bytes":
        return knots, draw(raw(32 * n))
    rng = np.random.default_rng(draw(seeds))
    magnitude = draw(st.sampled_from([1.0, 1e3, 1e100, 1e300])) if mode == "large" else 1.0
    coefficients = rng.normal(size=32 * n) * magnitude
    if mode == "special":
        coefficients[draw(st.integers(0, 32 * n - 1))] = draw(any_double)
    return knots, coefficients


def make_reference(handles: Handles, spec):
    """A reference handle from (knots, coefficients) through dwm_reference_create, or None."""
    knots, coefficients = spec
    handle = handle_out()
    status = call("dwm_reference_create", addr(knots), len(knots) - 1, addr(coefficients), addr(handle),
                  outputs=[handle])
    return handles.keep(adopt(status, handle, "dwm_reference_destroy"))


def span_of(reference) -> tuple[float, float]:
    start, expiry = c_double(), c_double()
    assert call("dwm_reference_span", reference, addr(start), addr(expiry), outputs=[start, expiry]) == OK
    return start.value, expiry.value


@st.composite
def times_around(draw, start: float, expiry: float):
    """A time inside [start, expiry], at or just past either end, far outside, or special."""
    kind = draw(st.sampled_from(["inside", "inside", "inside", "start", "expiry", "before", "after", "far", "any"]))
    if kind == "inside":
        return min(start + draw(st.floats(0.0, 1.0)) * (expiry - start), expiry)
    if kind == "any":
        return draw(any_double)
    return {
        "start": start,
        "expiry": expiry,
        "before": float(np.nextafter(start, -np.inf)),
        "after": float(np.nextafter(expiry, np.inf)),
        "far": expiry + 1e6,
    }[kind]


@st.composite
def slices(draw, start: float, expiry: float):
    """(from, to): mostly from < to inside the span."""
    a, b = draw(times_around(start, expiry)), draw(times_around(start, expiry))
    return (min(a, b), max(a, b)) if draw(st.integers(0, 3)) else (a, b)


def sizes(small_max: int):
    """A count: small (buffers that size), zero, or huge (beyond any documented limit)."""
    return st.one_of(st.integers(1, small_max), st.just(0), st.sampled_from(HUGE_COUNTS))


def buffer_count(n: int, limit: int) -> int:
    """How many items to allocate for a claimed count n: n itself when it could be accepted,
    one when n is beyond the documented limit (the call must refuse before reading)."""
    return n if n <= limit else 1


# ---- The registry of targets --------------------------------------------------------------------

TARGETS: dict[str, list[str]] = {}


def fuzzes(*names: str):
    def register(test):
        for name in names:
            TARGETS.setdefault(name, []).append(test.__name__)
        return test

    return register


def test_every_c_function_has_a_fuzz_target():
    missing = sorted(set(DECLARATIONS) - set(TARGETS))
    assert not missing, f"C ABI functions without a fuzz target in {Path(__file__).name}: {missing}"
    unknown = sorted(set(TARGETS) - set(DECLARATIONS))
    assert not unknown, f"fuzz targets for functions the header does not declare: {unknown}"


def test_header_statuses_are_named_by_the_core():
    for value, name in STATUS_NAMES.items():
        assert C["dwm_status_name"](value).decode() == name


# ---- Version, status and the no-ops -------------------------------------------------------------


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


# ---- SO(3) / SE(3) ------------------------------------------------------------------------------


@fuzzes("dwm_se3_check")
@fuzz
@given_(data=st.data(), n=sizes(6), tolerance=st.one_of(st.just(ROTATION_TOLERANCE), st.just(0.1), any_double))
def test_fuzz_se3_check(data, n, tolerance):
    T = null_or(data.draw, data.draw(pose_arrays(buffer_count(n, 2**24))))
    status = call("dwm_se3_check", addr(T), n, tolerance)
    if T is not None and not 1 <= n <= 2**24:
        assert status == STATUS["DWM_E_INVALID_SIZE"]
    if not (0.0 < tolerance <= 0.1):
        assert status != OK


@fuzzes("dwm_se3_compose", "dwm_se3_inverse", "dwm_se3_interpolate", "dwm_se3_yaw_ned")
@fuzz
@given_(data=st.data(), alpha=st.one_of(st.floats(0.0, 1.0), any_double))
def test_fuzz_se3_pose_operations(data, alpha):
    a = null_or(data.draw, data.draw(pose_arrays(1)))
    b = null_or(data.draw, data.draw(pose_arrays(1)))
    composed = null_or(data.draw, out(16))
    status = call("dwm_se3_compose", addr(a), addr(b), addr(composed), outputs=present(composed))
    if status == OK:  # "out may alias an input": the same result written over a
        aliased = a.copy()
        assert call("dwm_se3_compose", addr(aliased), addr(b), addr(aliased), outputs=[aliased]) == OK
        np.testing.assert_array_equal(aliased, composed)
    inverse = null_or(data.draw, out(16))
    call("dwm_se3_inverse", addr(a), addr(inverse), outputs=present(inverse))
    interpolated = null_or(data.draw, out(16))
    status = call("dwm_se3_interpolate", addr(a), addr(b), alpha, addr(interpolated), outputs=present(interpolated))
    if status == OK:
        assert 0.0 <= alpha <= 1.0
    yaw = null_or(data.draw, c_double(SENTINEL))
    status = call("dwm_se3_yaw_ned", addr(a), addr(yaw), outputs=present(yaw))
    if status == OK:
        assert -math.pi < yaw.value <= math.pi


@fuzzes("dwm_so3_from_quaternion", "dwm_so3_to_quaternion")
@fuzz
@given_(data=st.data(), scale=st.sampled_from([1.0, 1e-13, 1e-200, 1e200, 1e300]))
def test_fuzz_so3_quaternions(data, scale):
    q = data.draw(st.one_of(doubles(4, -1.0, 1.0), raw(4)))
    q = null_or(data.draw, q * scale)
    R = null_or(data.draw, out(9))
    status = call("dwm_so3_from_quaternion", addr(q), addr(R), outputs=present(R))
    if status == OK:
        assert C["dwm_se3_check"](addr(_pose(R)), 1, 1e-9) == OK
    rotations = pose_arrays(1).map(lambda T: T.reshape(4, 4)[:3, :3].ravel().copy())
    R_in = null_or(data.draw, data.draw(st.one_of(rotations, raw(9))))
    q_out = null_or(data.draw, out(4))
    status = call("dwm_so3_to_quaternion", addr(R_in), addr(q_out), outputs=present(q_out))
    if status == OK:
        assert q_out[0] >= 0.0 and abs(np.linalg.norm(q_out) - 1.0) < 1e-9


def _pose(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    return T.reshape(-1).copy()


# ---- Pose history -------------------------------------------------------------------------------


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


# ---- Lifting ------------------------------------------------------------------------------------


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


# ---- References ---------------------------------------------------------------------------------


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


@st.composite
def references(draw, handles: Handles, valid_only: bool = False):
    """A reference handle (NULL one time in 16, never NULL with valid_only)."""
    spec = draw(reference_specs(valid=True)) if valid_only or draw(st.integers(0, 3)) else draw(reference_specs())
    reference = make_reference(handles, spec)
    if reference is None:
        reference = make_reference(handles, draw(reference_specs(valid=True)))
    return reference if valid_only else null_or(draw, reference)


def _reference_and_time(data, handles):
    """A valid reference, its span, the handle to pass (NULL one time in 16) and a time around it."""
    reference = data.draw(references(handles, valid_only=True))
    start, expiry = span_of(reference)
    return reference, start, expiry, null_or(data.draw, reference), data.draw(times_around(start, expiry))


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


def _check_new_reference(reference) -> None:
    """A reference an OK call made: finite span, samples at both ends finite or (coefficients of
    extreme magnitude, made from such a reference) refused as DWM_E_OVERFLOW."""
    start, expiry = span_of(reference)
    assert math.isfinite(start) and math.isfinite(expiry) and start < expiry
    for t in (start, expiry):
        sample = out(14)
        assert call("dwm_reference_evaluate", reference, t, addr(sample), outputs=[sample]) in (OK, OVERFLOW)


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


# ---- State propagation --------------------------------------------------------------------------


@st.composite
def tracking_models(draw):
    """A model from dwm_tracking_model_second_order's domain, or random numbers."""
    model = TrackingModel()
    if draw(st.integers(0, 3)):
        parameters = [draw(uniform(3, 0.01, 10.0)) for _ in range(4)]
        status = call("dwm_tracking_model_second_order", *map(addr, parameters), addr(model), outputs=[model])
        if status == OK:
            return model
    model.error_dynamics[:] = draw(doubles(27, -20.0, 20.0)).tolist()
    model.jerk_noise_psd[:] = draw(doubles(3, 0.0, 10.0)).tolist()
    return model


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


# ---- Dense QP and the transition ----------------------------------------------------------------


@st.composite
def qp_problems(draw):
    """(n, P, q, m_eq, A_eq, b_eq, m_in, A_in, l_in, u_in), buffers exactly the sizes given."""
    huge = draw(st.integers(0, 9)) == 0
    if huge:  # one size beyond the limits: refused before any buffer is read
        n, m_eq, m_in = draw(st.sampled_from([(4097, 0, 0), (2**64 - 1, 0, 0), (2, 4097, 0), (2, 0, 65537),
                                               (2, 2**64 - 1, 2**64 - 1), (0, 1, 1)]))
        k_n, k_eq, k_in = (min(v, 2) for v in (n, m_eq, m_in))
    else:
        n, m_eq, m_in = draw(st.integers(1, 5)), draw(st.integers(0, 3)), draw(st.integers(0, 4))
        k_n, k_eq, k_in = n, m_eq, m_in
    rng = np.random.default_rng(draw(seeds))
    kind = draw(st.sampled_from(["convex", "convex", "convex", "indefinite", "random"]))
    if kind == "random":
        P = draw(doubles(k_n * k_n))
    else:
        M = rng.normal(size=(k_n, k_n))
        P = M @ M.T + (1e-3 * np.eye(k_n) if kind == "convex" else -np.eye(k_n))
        P = P.ravel().copy()
    q = draw(doubles(k_n))
    A_eq, b_eq = draw(doubles(k_eq * k_n)), draw(doubles(k_eq))
    A_in = draw(doubles(k_in * k_n))
    centre, width = rng.normal(size=k_in), rng.uniform(-0.5, 3.0, k_in)  # some l > u
    l_in, u_in = centre - width, centre + width
    for bound in (l_in, u_in):
        if k_in and draw(st.booleans()):
            bound[draw(st.integers(0, k_in - 1))] = draw(st.sampled_from([-math.inf, math.inf, math.nan, 1e300]))
    return n, P, q, m_eq, A_eq, b_eq, m_in, A_in, l_in, u_in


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


@st.composite
def transition_settings(draw):
    """Settings in their domain, or (one time in three) with one field outside it."""
    limit_sets = st.one_of(st.just([1.0, 1.0, 1.0, 1.0]), st.just([5.0, 5.0, 3.0, 2.0]), uniform(4, 0.01, 50.0))
    settings_ = TransitionSettings(
        (c_double * 4)(*draw(limit_sets)), (c_double * 4)(*draw(limit_sets)), (c_double * 4)(*draw(limit_sets)),
        draw(st.sampled_from([1.0, 1e-3, 1e3])),
        draw(st.sampled_from([2, 3, 5, 20, 20, 1000])),
        draw(st.sampled_from([0, 1, 1, -1])),  # any non-zero asks for acceleration continuity
        QpSettings(draw(st.sampled_from([500, 500, 3])), draw(st.sampled_from([1e-9, 1e-6]))),
    )
    if draw(st.integers(0, 2)) == 0:
        field = draw(st.sampled_from(["max_velocity", "max_acceleration", "max_jerk", "tracking_weight",
                                      "bound_samples", "max_iterations", "feasibility_tolerance"]))
        if field.startswith("max_") and field != "max_iterations":
            getattr(settings_, field)[draw(st.integers(0, 3))] = draw(st.one_of(specials, any_double))
        elif field == "tracking_weight":
            settings_.tracking_weight = draw(st.one_of(specials, any_double))
        elif field == "bound_samples":
            settings_.bound_samples = draw(st.sampled_from([-1, 0, 1, 1001, -(2**31), 2**31 - 1]))
        elif field == "max_iterations":
            settings_.qp.max_iterations = draw(st.sampled_from([0, -1, -(2**31), 1]))
        else:
            settings_.qp.feasibility_tolerance = draw(st.one_of(specials, any_double))
    return settings_


@st.composite
def transition_case(draw, handles: Handles):
    """committed, proposal, t_h, duration, settings: mostly ones whose times are in range."""
    committed = draw(references(handles))
    proposal = draw(references(handles))
    c_span = span_of(committed) if committed is not None else (0.0, 1.0)
    t_h = draw(times_around(*c_span))
    duration = draw(st.one_of(st.sampled_from([0.2, 1.0, 1e-70, 0.0, -1.0]), st.floats(0.01, 5.0), any_double))
    if proposal is not None and committed is not None and draw(st.integers(0, 3)) and math.isfinite(t_h):
        p_span = span_of(proposal)  # move the proposal so that t_h + duration is inside it
        moved = handle_out()
        offset = t_h + (duration if math.isfinite(duration) else 0.0) - 0.5 * (p_span[0] + p_span[1])
        status = call("dwm_reference_shift", proposal, offset, addr(moved), outputs=[moved])
        proposal = handles.keep(adopt(status, moved, "dwm_reference_destroy")) or proposal
    return committed, proposal, t_h, duration, null_or(draw, draw(transition_settings()))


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


FLOAT32_MAX = float(np.finfo(np.float32).max)
SENT_FIELDS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12]  # p, v, a, yaw of a sample; jerk and yaw rate are not sent
frame_capacities = st.sampled_from([65, 65, 65, 66, 2**64 - 1, 0, 1, 64])


@st.composite
def mavlink_id_values(draw):
    """Five ids in 0..255, one of them out of range one time in four."""
    ids = draw(st.lists(st.integers(0, 255), min_size=5, max_size=5))
    if draw(st.integers(0, 3)) == 0:
        ids[draw(st.integers(0, 4))] = draw(st.sampled_from([-1, 256, -(2**31), 2**31 - 1]))
    return ids


def _frame_buffer(capacity: int):
    """Exactly as many bytes as the capacity claims (at most 66: the frame is 65)."""
    buffer = (c_ubyte * max(1, min(capacity, 66)))()
    ctypes.memset(buffer, 0xAB, ctypes.sizeof(buffer))
    return buffer


def _parsed(frame: bytes):
    """pymavlink's reading of a frame (checksum included): the independent decoder."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    messages = mavlink.MAVLink(None).parse_buffer(frame)
    assert messages and len(messages) == 1, frame.hex()
    return messages[0]


@fuzzes("dwm_mavlink_setpoint_frame", "dwm_reference_setpoint_frame")
@fuzz
@given_(data=st.data(), capacity=frame_capacities, ids=mavlink_id_values(),
        time_boot_ms=st.integers(0, 2**32 - 1))
def test_fuzz_setpoint_frame(data, capacity, ids, time_boot_ms):
    kind = data.draw(st.sampled_from(["valid", "valid", "any"]))
    sample_values = [data.draw(st.floats(-1e4, 1e4) if kind == "valid" else any_double) for _ in range(14)]
    sample = null_or(data.draw, np.array(sample_values))
    mavlink_ids = null_or(data.draw, MavlinkIds(*ids))
    frame = null_or(data.draw, _frame_buffer(capacity))
    length = null_or(data.draw, c_size_t(12345))
    status = call("dwm_mavlink_setpoint_frame", addr(sample), time_boot_ms, addr(mavlink_ids), addr(frame), capacity,
                  addr(length), outputs=present(frame, length))
    valid = (all(x is not None for x in (sample, mavlink_ids, frame, length)) and capacity >= 65 and all(0 <= i <= 255 for i in ids)
             and all(math.isfinite(sample[i]) and abs(sample[i]) <= FLOAT32_MAX for i in SENT_FIELDS))
    assert (status == OK) == valid, STATUS_NAMES[status]
    if status == OK:
        message = _parsed(bytes(frame)[:length.value])
        assert (message.get_seq(), message.get_srcSystem(), message.get_srcComponent()) == tuple(ids[:3])
        assert (message.target_system, message.target_component) == tuple(ids[3:])
        assert (message.time_boot_ms, message.type_mask, message.coordinate_frame) == (time_boot_ms, 2048, 1)
        sent = [message.x, message.y, message.z, message.vx, message.vy, message.vz, message.afx, message.afy,
                message.afz, message.yaw]
        np.testing.assert_array_equal(np.float32(sent), np.float32(sample[SENT_FIELDS]))
        assert message.yaw_rate == 0.0
    with Handles() as handles:
        reference, start, expiry, target, t = _reference_and_time(data, handles)
        reference_sample = null_or(data.draw, out(14))
        frame_2 = null_or(data.draw, _frame_buffer(capacity))
        length_2 = null_or(data.draw, c_size_t(12345))
        status = call("dwm_reference_setpoint_frame", target, t, time_boot_ms, addr(mavlink_ids),
                      addr(reference_sample), addr(frame_2), capacity, addr(length_2),
                      outputs=present(reference_sample, frame_2, length_2))
        if status != OK:
            return
        assert start <= t <= expiry
        expected = out(14)
        assert call("dwm_reference_evaluate", reference, t, addr(expected), outputs=[expected]) == OK
        np.testing.assert_array_equal(reference_sample, expected)
        expected_frame, expected_length = _frame_buffer(capacity), c_size_t()
        assert call("dwm_mavlink_setpoint_frame", addr(expected), time_boot_ms, addr(mavlink_ids),
                    addr(expected_frame), capacity, addr(expected_length),
                    outputs=[expected_frame, expected_length]) == OK
        assert bytes(frame_2)[:length_2.value] == bytes(expected_frame)[:expected_length.value]


# ---- Found by the targets above, fixed: minimal reproductions ------------------------------------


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


# ---- The same through diffwam_exec.core's wrappers --------------------------------------------------------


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


# ---- Leaks --------------------------------------------------------------------------------------


def _leak_report(leak_check) -> tuple[bool, str]:
    """(whether LeakSanitizer completed its check, what it wrote to fd 2).

    The check runs in a forked child: should LeakSanitizer die (it stops every thread with
    ptrace-like tracing, which a sandbox can refuse, and then exits the whole process), the child
    dies, not this run, and its message is kept in a file instead of vanishing with the redirected
    fd 2 (a CI run once ended mid-file with exit 1 and no report). The child has only this thread;
    the file starts no threads of its own, so nothing the core allocated is referenced only from
    another thread's stack."""
    import sys
    import tempfile

    with tempfile.TemporaryFile() as report:
        sys.stdout.flush()
        sys.stderr.flush()
        child = os.fork()
        if child == 0:  # the child: check, then leave without running any Python clean-up
            try:
                os.dup2(report.fileno(), 2)
                leaks = leak_check()
                os._exit(100 + (1 if leaks else 0))
            finally:
                os._exit(99)
        _, status = os.waitpid(child, 0)
        report.seek(0)
        text = report.read().decode("utf-8", "replace")
    completed = os.WIFEXITED(status) and os.WEXITSTATUS(status) in (100, 101)
    if not completed:
        text += f"\n(the checking child ended with wait status {status:#x})"
    return completed, text


def test_zz_after_the_targets(request):
    """Runs last in this module (pytest keeps file order): every C function was called (when all
    the targets ran), nothing this file made is left, and under AddressSanitizer LeakSanitizer
    finds nothing unreachable that the core allocated.

    Python itself keeps a few objects LeakSanitizer cannot see referenced (its reports of them
    name only CPython frames: the interpreter is built without frame pointers, so a stack stops at
    its first CPython frame); a leak of the core's names a dwm_ or diffwam:: frame or the library.
    PYTHONMALLOC=malloc (tools/run-tests sets it) so that Python's objects are scanned at all."""
    assert not LIVE_HANDLES, f"{len(LIVE_HANDLES)} handles were not destroyed"
    selected = {item.name for item in request.session.items}
    if all(test in selected for tests in TARGETS.values() for test in tests):
        uncalled = sorted(name for name, function in C.items() if not function.calls)
        assert not uncalled, f"never called by their fuzz targets: {uncalled}"
    if os.environ.get("DIFFWAM_FUZZ_STATISTICS"):  # how often each call got each status
        for name, counts in STATISTICS.items():
            print(name, {STATUS_NAMES[status]: count for status, count in sorted(counts.items(), reverse=True)})
    try:
        leak_check = ctypes.CDLL(None).__lsan_do_recoverable_leak_check
    except AttributeError:
        pytest.skip("not running under LeakSanitizer")
    leak_check.restype = c_int
    completed, report = _leak_report(leak_check)
    if not completed:
        # The sanitizer could not run its check here (a sandbox refusing its thread tracing, most
        # often); ctest's run of the sanitized core still checks the C++ side for leaks at exit.
        pytest.skip("LeakSanitizer could not complete its check:\n" + report[-4000:])
    blocks = re.split(r"\n(?=(?:Direct|Indirect) leak of )", report)
    ours = [block for block in blocks if re.search(r"leak of .*allocated from", block)
            and re.search(r"\bdwm_\w+|diffwam::|libdiffwam_core", block)]
    assert not ours, "LeakSanitizer: the core leaked:\n" + "\n".join(ours)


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
