"""The ctypes wrapper of ``include/diffwam/c_api.h``: the only module that calls the core.

Each C symbol's signature is declared once, below. Every wrapper converts its array arguments to
contiguous float64 (a no-op for arrays that already are), checks their shapes, passes raw data
pointers (``numpy.ctypeslib.ndpointer`` costs several times more per array: docs/BENCHMARKS.md,
"ctypes boundary and lifting") and turns a non-zero status into the typed exception of ``errors.py``
carrying the core's message. Outputs are fresh arrays owned by the caller, with two exceptions
for the hot paths, each documented where it applies: ``ProposalLifter.lift`` returns three views
of one fresh block (the caller owns the block; the views share it), and
``SetpointFrameEncoder.sample`` is the encoder's own buffer, overwritten by its next call.

Poses are (4, 4) arrays ``T_a_b`` (row-major, x_a = R x_b + p); batches are (n, 4, 4).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from ctypes import POINTER, c_char, c_char_p, c_double, c_int, c_size_t, c_ubyte, c_uint32, c_void_p

import numpy as np

from diffwam_exec.checks import ROTATION_TOLERANCE  # noqa: F401  (the core's default, re-exported)
from diffwam_exec.core._library import load_library
from diffwam_exec.errors import (
    ERROR_BY_STATUS,
    CoreError,
    InvalidArgumentError,
    InvalidSizeError,
)


MAX_TRANSLATION_M = 1e7
"""Largest translation component (m) the core accepts in a pose (``DWM_MAX_TRANSLATION_M``)."""

EXPECTED_ABI_VERSION = 6

_lib = load_library()

_P = c_void_p  # every array crosses as a raw data pointer


def _declare(name: str, restype, *argtypes):
    function = getattr(_lib, name)
    function.restype = restype
    function.argtypes = list(argtypes)
    return function


_last_error = _declare("dwm_last_error", c_char_p)
_status_name = _declare("dwm_status_name", c_char_p, c_int)
_abi_version = _declare("dwm_abi_version", c_int)
_version = _declare("dwm_version", c_char_p)
_noop = _declare("dwm_noop", c_int)
_noop3 = _declare("dwm_noop3", c_int, _P, _P, _P)
_se3_check = _declare("dwm_se3_check", c_int, _P, c_size_t, c_double)
_se3_compose = _declare("dwm_se3_compose", c_int, _P, _P, _P)
_se3_inverse = _declare("dwm_se3_inverse", c_int, _P, _P)
_se3_interpolate = _declare("dwm_se3_interpolate", c_int, _P, _P, c_double, _P)
_so3_from_quaternion = _declare("dwm_so3_from_quaternion", c_int, _P, _P)
_so3_to_quaternion = _declare("dwm_so3_to_quaternion", c_int, _P, _P)
_se3_yaw_ned = _declare("dwm_se3_yaw_ned", c_int, _P, POINTER(c_double))
_history_create = _declare("dwm_pose_history_create", c_int, c_size_t, c_double, POINTER(c_void_p))
_history_destroy = _declare("dwm_pose_history_destroy", None, c_void_p)
_history_push = _declare("dwm_pose_history_push", c_int, c_void_p, _P, _P, c_size_t)
_history_at = _declare("dwm_pose_history_at", c_int, c_void_p, c_double, _P)
_history_size = _declare("dwm_pose_history_size", c_int, c_void_p, POINTER(c_size_t))
_history_span = _declare("dwm_pose_history_span", c_int, c_void_p, POINTER(c_double), POINTER(c_double))
_history_clear = _declare("dwm_pose_history_clear", c_int, c_void_p)
_lift_proposal = _declare("dwm_lift_proposal", c_int, _P, _P, _P, c_size_t, _P, _P, _P)
_lifter_create = _declare("dwm_lifter_create", c_int, _P, POINTER(c_void_p))
_lifter_destroy = _declare("dwm_lifter_destroy", None, c_void_p)
_lifter_lift = _declare("dwm_lifter_lift", c_int, c_void_p, _P, _P, c_size_t, _P)


class _ContinuityTolerance(ctypes.Structure):
    _fields_ = [(name, c_double) for name in
                ("position_m", "velocity_m_s", "acceleration_m_s2", "yaw_rad", "yaw_rate_rad_s")]


class _TrackingModel(ctypes.Structure):
    _fields_ = [("error_dynamics", c_double * 27), ("jerk_noise_psd", c_double * 3)]


_HANDLE_OUT = POINTER(c_void_p)
_reference_create = _declare("dwm_reference_create", c_int, _P, c_size_t, _P, _HANDLE_OUT)
_reference_create_cubic_spline = _declare("dwm_reference_create_cubic_spline", c_int, _P, _P, _P, c_size_t, _HANDLE_OUT)
_reference_destroy = _declare("dwm_reference_destroy", None, c_void_p)
_reference_span = _declare("dwm_reference_span", c_int, c_void_p, POINTER(c_double), POINTER(c_double))
_reference_segment_count = _declare("dwm_reference_segment_count", c_int, c_void_p, POINTER(c_size_t))
_reference_coefficients = _declare("dwm_reference_coefficients", c_int, c_void_p, _P, c_size_t, _P, c_size_t)
_reference_evaluate = _declare("dwm_reference_evaluate", c_int, c_void_p, c_double, _P)
_reference_evaluate_many = _declare("dwm_reference_evaluate_many", c_int, c_void_p, _P, c_size_t, _P)
_reference_retime = _declare("dwm_reference_retime", c_int, c_void_p, c_double, _HANDLE_OUT)
_reference_concatenate = _declare(
    "dwm_reference_concatenate", c_int, c_void_p, c_void_p, POINTER(_ContinuityTolerance), _HANDLE_OUT
)
_tracking_model_second_order = _declare(
    "dwm_tracking_model_second_order", c_int, _P, _P, _P, _P, POINTER(_TrackingModel)
)
_propagate_state = _declare(
    "dwm_propagate_state", c_int, c_void_p, POINTER(_TrackingModel), c_double, _P, _P, c_double, _P, _P
)

class _QpSettings(ctypes.Structure):
    _fields_ = [("max_iterations", c_int), ("feasibility_tolerance", c_double)]


class _QpInfo(ctypes.Structure):
    _fields_ = [("status", c_int), ("iterations", c_int), ("objective", c_double), ("max_violation", c_double)]


class _TransitionSettings(ctypes.Structure):
    _fields_ = [("max_velocity", c_double * 4), ("max_acceleration", c_double * 4), ("max_jerk", c_double * 4),
                ("tracking_weight", c_double), ("bound_samples", c_int), ("continuous_acceleration", c_int),
                ("qp", _QpSettings)]


class _TransitionInfo(ctypes.Structure):
    _fields_ = [("status", c_int), ("failed_axis", c_int), ("acceleration_continuous", c_int), ("iterations", c_int),
                ("objective", c_double), ("max_violation", c_double)]


_reference_shift = _declare("dwm_reference_shift", c_int, c_void_p, c_double, _HANDLE_OUT)
_reference_slice = _declare("dwm_reference_slice", c_int, c_void_p, c_double, c_double, _HANDLE_OUT)
_reference_axis_derivatives = _declare("dwm_reference_axis_derivatives", c_int, c_void_p, c_double, c_int, _P)
_reference_axis_derivatives_many = _declare("dwm_reference_axis_derivatives_many", c_int, c_void_p, _P, c_size_t, c_int, _P)
_reference_extrema = _declare("dwm_reference_extrema", c_int, c_void_p, _P, _P)
_qp_solve = _declare("dwm_qp_solve", c_int, c_size_t, _P, _P, c_size_t, _P, _P, c_size_t, _P, _P, _P,
                     POINTER(_QpSettings), _P, POINTER(_QpInfo))
_transition_qp = _declare("dwm_transition_qp", c_int, c_void_p, c_void_p, c_double, c_double,
                          POINTER(_TransitionSettings), c_int, _P, _P, POINTER(c_size_t), _P, _P, _P, _P, _P)
_transition_plan = _declare("dwm_transition_plan", c_int, c_void_p, c_void_p, c_double, c_double,
                            POINTER(_TransitionSettings), POINTER(_TransitionInfo), _HANDLE_OUT)
_transition_default_settings = _declare("dwm_transition_default_settings", c_int, POINTER(_TransitionSettings))


class _MavlinkIds(ctypes.Structure):
    _fields_ = [(name, c_int) for name in ("seq", "system_id", "component_id", "target_system", "target_component")]


_mavlink_setpoint_frame = _declare("dwm_mavlink_setpoint_frame", c_int, _P, c_uint32, POINTER(_MavlinkIds), _P,
                                   c_size_t, POINTER(c_size_t))
_reference_setpoint_frame = _declare("dwm_reference_setpoint_frame", c_int, c_void_p, c_double, c_uint32,
                                     POINTER(_MavlinkIds), _P, _P, c_size_t, POINTER(c_size_t))

QP_STATUS_NAMES = {-1: "not_run", 0: "solved", 1: "infeasible", 2: "max_iterations", 3: "not_convex"}
TRANSITION_COEFFICIENTS = 8

REFERENCE_AXES = 4
"""Axes of a reference polynomial: north, east, down (m, NED) and unwrapped yaw (rad)."""
COEFFICIENTS = 8
"""Coefficients per axis and segment, ascending powers of (t - segment start); degree <= 7."""
SAMPLE_SIZE = 14
"""An evaluated sample: p[0:3] v[3:6] a[6:9] j[9:12] (NED), yaw [12] (wrapped), yaw rate [13]."""

if _abi_version() != EXPECTED_ABI_VERSION:
    raise ImportError(
        f"diffwam core ABI version {_abi_version()} does not match the Python package's "
        f"{EXPECTED_ABI_VERSION}: rebuild the core and the package from the same source"
    )

_float64 = np.dtype(np.float64)
_POSE = (4, 4)
_STATE = (9,)
_COVARIANCE = (9, 9)
_ndarray = np.ndarray
_ascontiguous = np.ascontiguousarray


def _float64_array(value, name: str) -> np.ndarray:
    """``value`` as a C-contiguous float64 array: no copy when it already is one; integer and
    float inputs are converted; anything else (complex, bool, object, text) is an error rather
    than a silent cast."""
    if type(value) is _ndarray and value.dtype is _float64:
        return value if value.flags.c_contiguous else _ascontiguous(value)
    array = np.asarray(value)
    if array.dtype.kind not in "fiu":
        raise InvalidArgumentError(f"{name}: expected real numbers, got an array of dtype {array.dtype}")
    return _ascontiguous(array, dtype=_float64)


def _data_pointer_offset() -> int | None:
    """Offset of the data pointer inside a numpy array object, if reading it there is verified.

    ``numpy.ndarray.ctypes.data`` costs about a microsecond per array (measured in
    docs/BENCHMARKS.md) and ``ctypes.c_char.from_buffer`` works only for writable arrays. numpy's
    C ABI places the data pointer right after the object header (``PyArrayObject_fields.data``,
    what ``PyArray_DATA`` reads); reading it there is several times cheaper, for any array. It is used only if it agrees with
    numpy's own answer on probe arrays here, at import.
    """
    offset = object.__basicsize__
    probes = [np.zeros((4, 4)), np.zeros((39, 4, 4))[3:], np.zeros(5)[::2], np.arange(3.0)]
    probes[-1].setflags(write=False)
    for probe in probes:
        if c_void_p.from_address(id(probe) + offset).value != probe.ctypes.data:
            return None
    return offset


_POINTER_OFFSET = _data_pointer_offset()
_pointer_at = c_void_p.from_address
_id = id
_addressof = ctypes.addressof
_from_buffer = c_char.from_buffer

if _POINTER_OFFSET is not None:

    def _address(array: np.ndarray) -> c_void_p:
        """Data pointer of a C-contiguous float64 array (see ``_data_pointer_offset``), as the
        c_void_p ctypes passes without converting it again."""
        return _pointer_at(_id(array) + _POINTER_OFFSET)

else:  # pragma: no cover - a numpy whose array layout differs

    def _address(array: np.ndarray) -> int:
        """Data pointer of a C-contiguous float64 array."""
        if array.flags.writeable:
            return _addressof(_from_buffer(array))
        return array.ctypes.data


def _raise_for(status: int) -> None:
    message = _last_error().decode("utf-8", "replace")
    error_type = ERROR_BY_STATUS.get(status, CoreError)
    raise error_type(message, status)


def _as_f64(value, shape: tuple, name: str) -> np.ndarray:
    array = _float64_array(value, name)
    if array.shape != shape:
        raise InvalidSizeError(f"{name}: expected shape {shape}, got {array.shape}")
    return array


def _as_pose_batch(value, name: str, n: int | None = None) -> np.ndarray:
    array = _float64_array(value, name)
    if array.ndim != 3 or array.shape[1:] != (4, 4) or (n is not None and array.shape[0] != n):
        expected = f"({n if n is not None else 'n'}, 4, 4)"
        raise InvalidSizeError(f"{name}: expected shape {expected}, got {array.shape}")
    if array.shape[0] == 0:
        raise InvalidSizeError(f"{name}: no poses")
    return array


def abi_version() -> int:
    return _abi_version()


def version() -> str:
    return _version().decode()


def status_name(status: int) -> str:
    return _status_name(status).decode()


def noop() -> int:
    """The bare foreign call, for benchmarks."""
    return _noop()


def noop3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """Three pose arrays through the full wrapper path (conversion, shape checks, pointers, status)
    with nothing done in C, for benchmarks of the wrapper's own overhead."""
    a = _as_f64(a, (4, 4), "a")
    b = _as_f64(b, (4, 4), "b")
    out = _as_f64(out, (4, 4), "out")
    status = _noop3(_address(a), _address(b), _address(out))
    if status:
        _raise_for(status)


def se3_check(T, tolerance: float = ROTATION_TOLERANCE) -> None:
    """Raise unless ``T`` ((4, 4) or (n, 4, 4)) holds valid poses: finite, orthonormal rotation
    within ``tolerance`` with det +1, bottom row (0, 0, 0, 1)."""
    array = _float64_array(T, "T")
    batch = array.reshape(1, 4, 4) if array.shape == (4, 4) else _as_pose_batch(array, "T")
    status = _se3_check(_address(batch), batch.shape[0], tolerance)
    if status:
        _raise_for(status)


def se3_compose(T_a_b, T_b_c) -> np.ndarray:
    """``T_a_c = T_a_b @ T_b_c``, both inputs checked as poses."""
    a = _as_f64(T_a_b, (4, 4), "T_a_b")
    b = _as_f64(T_b_c, (4, 4), "T_b_c")
    out = np.empty((4, 4))
    status = _se3_compose(_address(a), _address(b), _address(out))
    if status:
        _raise_for(status)
    return out


def se3_inverse(T_a_b) -> np.ndarray:
    """``T_b_a = (R^T, -R^T p)``."""
    a = _as_f64(T_a_b, (4, 4), "T_a_b")
    out = np.empty((4, 4))
    status = _se3_inverse(_address(a), _address(out))
    if status:
        _raise_for(status)
    return out


def se3_interpolate(T0, T1, alpha: float) -> np.ndarray:
    """Slerp of the rotations (shorter arc), linear in translation; ``alpha`` in [0, 1]."""
    a = _as_f64(T0, (4, 4), "T0")
    b = _as_f64(T1, (4, 4), "T1")
    out = np.empty((4, 4))
    status = _se3_interpolate(_address(a), _address(b), alpha, _address(out))
    if status:
        _raise_for(status)
    return out


def so3_from_quaternion(q_wxyz) -> np.ndarray:
    """(3, 3) rotation from a Hamilton quaternion (w, x, y, z), normalised first."""
    q = _as_f64(q_wxyz, (4,), "q_wxyz")
    out = np.empty((3, 3))
    status = _so3_from_quaternion(_address(q), _address(out))
    if status:
        _raise_for(status)
    return out


def so3_to_quaternion(R) -> np.ndarray:
    """Unit Hamilton quaternion (w, x, y, z) with w >= 0 from a checked rotation matrix."""
    r = _as_f64(R, (3, 3), "R")
    out = np.empty(4)
    status = _so3_to_quaternion(_address(r), _address(out))
    if status:
        _raise_for(status)
    return out


def se3_yaw_ned(T_w_b) -> float:
    """Yaw (rad, (-pi, pi]) of a body FRD pose in world NED: atan2(R[1, 0], R[0, 0])."""
    a = _as_f64(T_w_b, (4, 4), "T_w_b")
    yaw = c_double()
    status = _se3_yaw_ned(_address(a), ctypes.byref(yaw))
    if status:
        _raise_for(status)
    return yaw.value


def lift_proposal_arrays(T_w_b_capture, T_b_c, T_cn_ck) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capture-time lifting (eq:world_transform, eq:body_transform) on raw arrays.

    ``T_w_b_capture`` (4, 4): body pose at the capture time t_n; ``T_b_c`` (4, 4): camera-to-body
    extrinsic; ``T_cn_ck`` (n, 4, 4): the proposal, first pose the identity.
    Returns ``(T_w_ck, T_w_bk, yaw_ned_rad)`` of shapes (n, 4, 4), (n, 4, 4), (n,).
    """
    # The hot path of the executor: conversions and checks inlined (see docs/BENCHMARKS.md).
    wb = _float64_array(T_w_b_capture, "T_w_b_capture")
    bc = _float64_array(T_b_c, "T_b_c")
    proposal = _float64_array(T_cn_ck, "T_cn_ck")
    shape = proposal.shape
    if wb.shape != _POSE or bc.shape != _POSE or len(shape) != 3 or shape[1:] != _POSE or not shape[0]:
        _as_f64(wb, _POSE, "T_w_b_capture")
        _as_f64(bc, _POSE, "T_b_c")
        _as_pose_batch(proposal, "T_cn_ck")
    n = shape[0]
    T_w_ck = np.empty((n, 4, 4))
    T_w_bk = np.empty((n, 4, 4))
    yaw = np.empty(n)
    if _POINTER_OFFSET is not None:  # _address inlined: the seven arguments are most of the cost
        status = _lift_proposal(
            _pointer_at(_id(wb) + _POINTER_OFFSET), _pointer_at(_id(bc) + _POINTER_OFFSET),
            _pointer_at(_id(proposal) + _POINTER_OFFSET), n,
            _pointer_at(_id(T_w_ck) + _POINTER_OFFSET), _pointer_at(_id(T_w_bk) + _POINTER_OFFSET),
            _pointer_at(_id(yaw) + _POINTER_OFFSET),
        )
    else:
        status = _lift_proposal(
            _address(wb), _address(bc), _address(proposal), n, _address(T_w_ck), _address(T_w_bk), _address(yaw)
        )
    if status:
        _raise_for(status)
    return T_w_ck, T_w_bk, yaw


class ProposalLifter:
    """Capture-time lifting for one camera mounting: ``T_b_c`` (4, 4) is validated and inverted
    once, as befits a calibration that is fixed for a flight."""

    __slots__ = ("_handle", "__weakref__")

    def __init__(self, T_b_c) -> None:
        extrinsic = _as_f64(T_b_c, _POSE, "T_b_c")
        self._handle = c_void_p()
        status = _lifter_create(_address(extrinsic), ctypes.byref(self._handle))
        if status:
            _raise_for(status)

    def __del__(self) -> None:
        handle = getattr(self, "_handle", None)
        if handle:
            _lifter_destroy(handle)

    def lift_block(self, T_w_b_capture, T_cn_ck) -> np.ndarray:
        """The lifted proposal as one (33 n,) block: n poses W_T_Ck (n*16 values), then n poses
        W_T_Bk, then n yaws; ``lift`` splits it. The executor's hot path."""
        wb = _float64_array(T_w_b_capture, "T_w_b_capture")
        proposal = _float64_array(T_cn_ck, "T_cn_ck")
        shape = proposal.shape
        if wb.shape != _POSE or len(shape) != 3 or shape[1:] != _POSE or not shape[0]:
            _as_f64(wb, _POSE, "T_w_b_capture")
            _as_pose_batch(proposal, "T_cn_ck")
        n = shape[0]
        block = np.empty(33 * n)
        if _POINTER_OFFSET is not None:  # _address inlined: the pointers are much of this call's cost
            status = _lifter_lift(self._handle, _pointer_at(_id(wb) + _POINTER_OFFSET),
                                  _pointer_at(_id(proposal) + _POINTER_OFFSET), n,
                                  _pointer_at(_id(block) + _POINTER_OFFSET))
        else:
            status = _lifter_lift(self._handle, _address(wb), _address(proposal), n, _address(block))
        if status:
            _raise_for(status)
        return block

    def lift(self, T_w_b_capture, T_cn_ck) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(T_w_ck, T_w_bk, yaw_ned_rad)`` as ``lift_proposal_arrays`` returns them: views of one
        block made fresh by this call (one allocation on the hot path), so they share memory with
        each other and with nothing else: writing one never changes another call's result, but a
        caller that writes into one and keeps the others should copy first."""
        block = self.lift_block(T_w_b_capture, T_cn_ck)
        n = block.shape[0] // 33
        return block[: 16 * n].reshape(n, 4, 4), block[16 * n : 32 * n].reshape(n, 4, 4), block[32 * n :]


class PoseHistory:
    """Timestamped world-frame body poses ``W_T_B(t)``; ``at(t)`` interpolates between the
    bracketing samples (slerp + linear).

    ``capacity``: samples kept, the oldest dropped when full (default 4096: 80 s at 50 Hz).
    ``tolerance_s``: how far a query may lie outside [oldest, newest] and still be answered, with
    the end sample (never an extrapolation); farther is an ``OutOfRangeError``.
    Not thread-safe: use one history from one thread at a time.
    """

    def __init__(self, capacity: int = 4096, tolerance_s: float = 0.02) -> None:
        self._handle = c_void_p()
        if not isinstance(capacity, (int, np.integer)) or capacity < 0:
            raise InvalidSizeError(f"pose history capacity must be a non-negative int, got {capacity!r}")
        status = _history_create(capacity, tolerance_s, ctypes.byref(self._handle))
        if status:
            _raise_for(status)
        self.capacity = int(capacity)
        self.tolerance_s = float(tolerance_s)

    def __del__(self) -> None:
        self.close()

    def close(self) -> None:
        """Free the core's object now (also done when garbage-collected)."""
        handle = getattr(self, "_handle", None)
        if handle:
            _history_destroy(handle)
            self._handle = c_void_p()

    def _live_handle(self) -> c_void_p:
        if not self._handle:
            raise CoreError("pose history is closed")
        return self._handle

    def push(self, t_s: float, T_w_b) -> None:
        """Append one sample; ``t_s`` must be later than the newest sample."""
        pose = _as_f64(T_w_b, (4, 4), "T_w_b")
        self.push_many(np.array([t_s], dtype=_float64), pose[np.newaxis])

    def push_many(self, t_s, T_w_b) -> None:
        """Append n samples at once: ``t_s`` (n,) strictly increasing, ``T_w_b`` (n, 4, 4).
        All or nothing: on any error the history is unchanged."""
        times = _float64_array(t_s, "t_s")
        if times.ndim != 1 or times.shape[0] == 0:
            raise InvalidSizeError(f"t_s: expected shape (n,) with n >= 1, got {times.shape}")
        poses = _as_pose_batch(T_w_b, "T_w_b", times.shape[0])
        status = _history_push(self._live_handle(), _address(times), _address(poses), times.shape[0])
        if status:
            _raise_for(status)

    def at(self, t_s: float) -> np.ndarray:
        """``W_T_B(t_s)`` as a (4, 4) array."""
        out = np.empty((4, 4))
        status = _history_at(self._live_handle(), t_s, _address(out))
        if status:
            _raise_for(status)
        return out

    def __len__(self) -> int:
        n = c_size_t()
        status = _history_size(self._live_handle(), ctypes.byref(n))
        if status:
            _raise_for(status)
        return n.value

    def span(self) -> tuple[float, float]:
        """(oldest, newest) sample times in seconds; ``EmptyError`` when empty."""
        oldest, newest = c_double(), c_double()
        status = _history_span(self._live_handle(), ctypes.byref(oldest), ctypes.byref(newest))
        if status:
            _raise_for(status)
        return oldest.value, newest.value

    def clear(self) -> None:
        status = _history_clear(self._live_handle())
        if status:
            _raise_for(status)


class Reference:
    """A reference trajectory held by the core: piecewise polynomials in absolute time (s,
    executor clock) for north, east, down (m, NED) and unwrapped yaw (rad), defined on
    [``start_s``, ``expiry_s``] only. Immutable; methods that change it return a new one.
    """

    __slots__ = ("_handle", "start_s", "expiry_s", "__weakref__")

    def __init__(self, *_args, **_kwargs) -> None:
        # A public constructor taking a handle let two References own one, which the second
        # destructor then freed again. Only _adopt takes a handle, one the core just made.
        raise TypeError("Reference is made by Reference.cubic_spline, Reference.from_polynomials or the "
                        "methods that return a new one, not constructed directly")

    @classmethod
    def _adopt(cls, handle: c_void_p) -> Reference:
        """Takes ownership of ``handle``, which the core has just created and nothing else holds."""
        self = object.__new__(cls)
        self._handle = handle  # owned from here: freed by __del__ even if the span query fails
        start, expiry = c_double(), c_double()
        status = _reference_span(handle, ctypes.byref(start), ctypes.byref(expiry))
        if status:
            _raise_for(status)
        self.start_s = start.value
        self.expiry_s = expiry.value
        return self

    @classmethod
    def _made_by(cls, create, *args) -> Reference:
        handle = c_void_p()
        status = create(*args, ctypes.byref(handle))
        if status:
            _raise_for(status)
        return cls._adopt(handle)

    def __copy__(self) -> Reference:
        return self  # immutable: a copy may share it; a second owner of the handle may not exist

    def __deepcopy__(self, memo) -> Reference:
        return self

    def __reduce__(self):
        raise TypeError("a Reference holds a core handle and cannot be pickled; send reference.polynomials() "
                        "and rebuild it with Reference.from_polynomials")

    @classmethod
    def cubic_spline(cls, t_s, p_ned, yaw_rad) -> Reference:
        """C2 cubic spline with not-a-knot ends through ``t_s`` (n,) strictly increasing,
        ``p_ned`` (n, 3) metres and ``yaw_rad`` (n,) (unwrapped across +-pi by the core)."""
        times = _float64_array(t_s, "t_s")
        if times.ndim != 1 or times.shape[0] < 2:
            raise InvalidSizeError(f"t_s: expected shape (n,) with n >= 2, got {times.shape}")
        n = times.shape[0]
        positions = _as_f64(p_ned, (n, 3), "p_ned")
        yaw = _as_f64(yaw_rad, (n,), "yaw_rad")
        return cls._made_by(_reference_create_cubic_spline, _address(times), _address(positions), _address(yaw), n)

    @classmethod
    def from_polynomials(cls, knots_s, coefficients) -> Reference:
        """``knots_s`` (m + 1,) strictly increasing; ``coefficients`` (m, 4, k) with k <= 8
        ascending powers of (t - knots_s[i]) for north, east, down, yaw."""
        knots = _float64_array(knots_s, "knots_s")
        values = _float64_array(coefficients, "coefficients")
        if knots.ndim != 1 or knots.shape[0] < 2:
            raise InvalidSizeError(f"knots_s: expected shape (m + 1,) with m >= 1, got {knots.shape}")
        m = knots.shape[0] - 1
        if values.ndim != 3 or values.shape[:2] != (m, REFERENCE_AXES) or not 1 <= values.shape[2] <= COEFFICIENTS:
            raise InvalidSizeError(
                f"coefficients: expected shape ({m}, {REFERENCE_AXES}, k <= {COEFFICIENTS}), got {values.shape}"
            )
        padded = np.zeros((m, REFERENCE_AXES, COEFFICIENTS))
        padded[:, :, : values.shape[2]] = values
        return cls._made_by(_reference_create, _address(knots), m, _address(padded))

    def __del__(self) -> None:
        handle = getattr(self, "_handle", None)
        if handle:
            _reference_destroy(handle)

    @property
    def segment_count(self) -> int:
        n = c_size_t()
        status = _reference_segment_count(self._handle, ctypes.byref(n))
        if status:
            _raise_for(status)
        return n.value

    def polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """(knots_s (m + 1,), coefficients (m, 4, 8)) as ``from_polynomials`` takes them."""
        m = self.segment_count
        knots = np.empty(m + 1)
        coefficients = np.empty((m, REFERENCE_AXES, COEFFICIENTS))
        status = _reference_coefficients(self._handle, _address(knots), m + 1, _address(coefficients), coefficients.size)
        if status:
            _raise_for(status)
        return knots, coefficients

    def evaluate(self, t_s: float) -> np.ndarray:
        """One sample (14,) at ``t_s``: see ``SAMPLE_SIZE`` for the layout."""
        sample = np.empty(SAMPLE_SIZE)
        status = _reference_evaluate(self._handle, t_s, _address(sample))
        if status:
            _raise_for(status)
        return sample

    def evaluate_many(self, t_s) -> np.ndarray:
        """Samples (n, 14) at the times ``t_s`` (n,); all checked before any is computed."""
        times = _float64_array(t_s, "t_s")
        if times.ndim != 1:
            raise InvalidSizeError(f"t_s: expected shape (n,), got {times.shape}")
        samples = np.empty((times.shape[0], SAMPLE_SIZE))
        status = _reference_evaluate_many(self._handle, _address(times), times.shape[0], _address(samples))
        if status:
            _raise_for(status)
        return samples

    def shifted(self, dt_s: float) -> Reference:
        """The same motion ``dt_s`` seconds later."""
        return Reference._made_by(_reference_shift, self._handle, dt_s)

    def sliced(self, from_s: float, to_s: float) -> Reference:
        """The part on [``from_s``, ``to_s``] as a reference of its own."""
        return Reference._made_by(_reference_slice, self._handle, from_s, to_s)

    def axis_derivatives(self, t_s: float, axis: int) -> np.ndarray:
        """(4,): value (yaw unwrapped), first, second and third derivative of axis 0..3 at t_s."""
        out = np.empty(4)
        status = _reference_axis_derivatives(self._handle, t_s, axis, _address(out))
        if status:
            _raise_for(status)
        return out

    def axis_derivatives_many(self, t_s, axis: int) -> np.ndarray:
        """(n, 4): ``axis_derivatives`` at each of the times ``t_s`` (n,)."""
        times = _float64_array(t_s, "t_s")
        if times.ndim != 1:
            raise InvalidSizeError(f"t_s: expected shape (n,), got {times.shape}")
        out = np.empty((times.shape[0], 4))
        status = _reference_axis_derivatives_many(self._handle, _address(times), times.shape[0], axis, _address(out))
        if status:
            _raise_for(status)
        return out

    def extrema(self) -> tuple[np.ndarray, float, float]:
        """Exact extremes over the span: peaks (3, 4), the largest |v|, |a|, |j| (rows) of north,
        east, down and yaw (columns), found at each polynomial piece's ends and the real roots of
        the next derivative; and the smallest and largest NED down (m)."""
        peaks = np.empty(12)
        down = np.empty(2)
        status = _reference_extrema(self._handle, _address(peaks), _address(down))
        if status:
            _raise_for(status)
        return peaks.reshape(3, 4), float(down[0]), float(down[1])

    def retimed(self, speed_factor: float) -> Reference:
        """The same path ``speed_factor`` times faster (> 0), from the same start time."""
        return Reference._made_by(_reference_retime, self._handle, speed_factor)

    @staticmethod
    def concatenate(first: Reference, second: Reference, position_m: float, velocity_m_s: float,
                    acceleration_m_s2: float, yaw_rad: float, yaw_rate_rad_s: float) -> Reference:
        """``first`` then ``second``; a jump at the join beyond the tolerances raises
        ``DiscontinuityError`` naming the derivative and its size."""
        tolerance = _ContinuityTolerance(position_m, velocity_m_s, acceleration_m_s2, yaw_rad, yaw_rate_rad_s)
        return Reference._made_by(_reference_concatenate, first._handle, second._handle, ctypes.byref(tolerance))


def tracking_model_second_order(omega_rad_s, zeta, accel_lag_s, jerk_noise_psd) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis error dynamics A (3, 3, 3) and jerk PSD (3,) of the default tracking model."""
    arrays = [_as_f64(np.broadcast_to(np.asarray(v, dtype=_float64), (3,)), (3,), name) for v, name in
              ((omega_rad_s, "omega_rad_s"), (zeta, "zeta"), (accel_lag_s, "accel_lag_s"), (jerk_noise_psd, "jerk_noise_psd"))]
    model = _TrackingModel()
    status = _tracking_model_second_order(*(_address(a) for a in arrays), ctypes.byref(model))
    if status:
        _raise_for(status)
    return np.array(model.error_dynamics).reshape(3, 3, 3), np.array(model.jerk_noise_psd)


def propagate_state(committed: Reference, error_dynamics, jerk_noise_psd, t_s: float, s, P,
                    horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi (eq:prospective_state): the state (9,) and covariance (9, 9) at ``t_s + horizon_s``."""
    A = _as_f64(error_dynamics, (3, 3, 3), "error_dynamics")
    q = _as_f64(jerk_noise_psd, (3,), "jerk_noise_psd")
    model = _TrackingModel((c_double * 27)(*A.ravel()), (c_double * 3)(*q))
    state = _as_f64(s, _STATE, "s")
    covariance = _as_f64(P, _COVARIANCE, "P")
    s_out = np.empty(9)
    P_out = np.empty((9, 9))
    status = _propagate_state(committed._handle, ctypes.byref(model), t_s, _address(state), _address(covariance),
                              horizon_s, _address(s_out), _address(P_out))
    if status:
        _raise_for(status)
    return s_out, P_out


@dataclass(frozen=True)
class TransitionDefaults:
    """The core's defaults of the transition and its QPs (``dwm_transition_default_settings``),
    their one home: tracking weight (1/s^6), bound samples per axis, acceleration continuity, QP
    iteration limit and relative feasibility tolerance."""

    tracking_weight: float
    bound_samples: int
    continuous_acceleration: bool
    max_iterations: int
    feasibility_tolerance: float


def _read_transition_defaults() -> TransitionDefaults:
    settings = _TransitionSettings()
    status = _transition_default_settings(ctypes.byref(settings))
    if status:
        _raise_for(status)
    return TransitionDefaults(settings.tracking_weight, settings.bound_samples, bool(settings.continuous_acceleration),
                              settings.qp.max_iterations, settings.qp.feasibility_tolerance)


TRANSITION_DEFAULTS = _read_transition_defaults()


def _qp_settings(max_iterations: int | None, feasibility_tolerance: float | None) -> _QpSettings:
    return _QpSettings(TRANSITION_DEFAULTS.max_iterations if max_iterations is None else max_iterations,
                       TRANSITION_DEFAULTS.feasibility_tolerance if feasibility_tolerance is None else feasibility_tolerance)


def qp_solve(P, q, A_eq=None, b_eq=None, A_in=None, l_in=None, u_in=None, *, max_iterations: int | None = None,
             feasibility_tolerance: float | None = None) -> tuple[np.ndarray, dict]:
    """The core's dense QP: min 1/2 x'Px + q'x s.t. A_eq x = b_eq, l_in <= A_in x <= u_in.

    Returns (x, info) with info = {status, iterations, objective, max_violation}. An infeasible,
    non-converged or non-convex problem raises InfeasibleError / NotConvergedError /
    NotConvexError whose ``info`` and ``x`` attributes hold the last iterate's residuals.
    """
    P_ = _float64_array(P, "P")
    n = P_.shape[0] if P_.ndim == 2 else 0
    P_ = _as_f64(P_, (n, n), "P")
    q_ = _as_f64(q, (n,), "q")
    A_eq_ = _as_f64(np.zeros((0, n)) if A_eq is None else A_eq, (np.shape(A_eq)[0] if A_eq is not None else 0, n), "A_eq")
    m_eq = A_eq_.shape[0]
    b_eq_ = _as_f64(np.zeros(0) if b_eq is None else b_eq, (m_eq,), "b_eq")
    A_in_ = _as_f64(np.zeros((0, n)) if A_in is None else A_in, (np.shape(A_in)[0] if A_in is not None else 0, n), "A_in")
    m_in = A_in_.shape[0]
    l_ = _as_f64(np.full(m_in, -np.inf) if l_in is None else l_in, (m_in,), "l_in")
    u_ = _as_f64(np.full(m_in, np.inf) if u_in is None else u_in, (m_in,), "u_in")
    x = np.empty(n)
    info = _QpInfo()
    settings = _qp_settings(max_iterations, feasibility_tolerance)
    status = _qp_solve(n, _address(P_), _address(q_), m_eq, _address(A_eq_), _address(b_eq_), m_in, _address(A_in_),
                       _address(l_), _address(u_), ctypes.byref(settings), _address(x), ctypes.byref(info))
    result = {"status": QP_STATUS_NAMES.get(info.status, str(info.status)), "iterations": info.iterations,
              "objective": info.objective, "max_violation": info.max_violation}
    if status:
        try:
            _raise_for(status)
        except CoreError as error:
            error.info, error.x = result, x
            raise
    return x, result


def transition_settings(max_velocity, max_acceleration, max_jerk, tracking_weight: float | None = None,
                        bound_samples: int | None = None, continuous_acceleration: bool | None = None,
                        max_iterations: int | None = None, feasibility_tolerance: float | None = None) -> _TransitionSettings:
    """Limits (4,) each: north, east, down (m/s, m/s^2, m/s^3), yaw (rad/s, ...); any other
    setting left None is the core's default (``TRANSITION_DEFAULTS``)."""
    defaults = TRANSITION_DEFAULTS
    tracking_weight = defaults.tracking_weight if tracking_weight is None else tracking_weight
    bound_samples = defaults.bound_samples if bound_samples is None else bound_samples
    continuous_acceleration = defaults.continuous_acceleration if continuous_acceleration is None else continuous_acceleration
    if not isinstance(bound_samples, (int, np.integer)) or not 2 <= bound_samples <= 1000:
        raise InvalidArgumentError(f"bound_samples must be an int in [2, 1000], got {bound_samples!r}")
    v, a, j = (_as_f64(x, (4,), name) for x, name in
               ((max_velocity, "max_velocity"), (max_acceleration, "max_acceleration"), (max_jerk, "max_jerk")))
    return _TransitionSettings((c_double * 4)(*v), (c_double * 4)(*a), (c_double * 4)(*j), tracking_weight,
                               bound_samples, int(bool(continuous_acceleration)),
                               _qp_settings(max_iterations, feasibility_tolerance))


def transition_qp(committed: Reference, proposal: Reference, t_h: float, duration_s: float,
                  settings: _TransitionSettings, axis: int) -> dict:
    """The QP of one axis of a transition, as the core poses it: P, q, A_eq, b_eq, A_in, l_in, u_in."""
    n = TRANSITION_COEFFICIENTS
    rows = 3 * settings.bound_samples
    P, q = np.empty((n, n)), np.empty(n)
    A_eq, b_eq = np.empty((6, n)), np.empty(6)
    A_in, l_in, u_in = np.empty((rows, n)), np.empty(rows), np.empty(rows)
    m_eq = c_size_t()
    status = _transition_qp(committed._handle, proposal._handle, t_h, duration_s, ctypes.byref(settings), axis,
                            _address(P), _address(q), ctypes.byref(m_eq), _address(A_eq), _address(b_eq),
                            _address(A_in), _address(l_in), _address(u_in))
    if status:
        _raise_for(status)
    m = m_eq.value
    return {"P": P, "q": q, "A_eq": A_eq[:m].copy(), "b_eq": b_eq[:m].copy(), "A_in": A_in, "l_in": l_in, "u_in": u_in}


def plan_transition(committed: Reference, proposal: Reference, t_h: float, duration_s: float,
                    settings: _TransitionSettings) -> tuple[Reference, dict]:
    """The transition segment on [t_h, t_h + duration_s] and its info; a failure raises
    InfeasibleError / NotConvergedError / NotConvexError with ``info`` attached."""
    info = _TransitionInfo()
    handle = c_void_p()
    status = _transition_plan(committed._handle, proposal._handle, t_h, duration_s, ctypes.byref(settings),
                              ctypes.byref(info), ctypes.byref(handle))
    result = {"status": QP_STATUS_NAMES.get(info.status, str(info.status)), "failed_axis": info.failed_axis,
              "acceleration_continuous": bool(info.acceleration_continuous), "iterations": info.iterations,
              "objective": info.objective, "max_violation": info.max_violation}
    if status:
        try:
            _raise_for(status)
        except CoreError as error:
            error.info = result
            raise
    return Reference._adopt(handle), result


MAVLINK_SETPOINT_FRAME_MAX = 65
"""Longest frame ``SetpointFrameEncoder`` writes (``DWM_MAVLINK_SETPOINT_FRAME_MAX``)."""


class SetpointFrameEncoder:
    """Unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED frames (#84: position, velocity,
    acceleration and yaw, type_mask 2048, MAV_FRAME_LOCAL_NED) from ``system_id`` /
    ``component_id``, made by the core into buffers allocated once: the control tick's encoder.

    ``sample`` (``SAMPLE_SIZE``,) holds the last sample encoded and is overwritten by the next
    call: copy what you keep. Values are rounded to float32 as pymavlink does; a value outside
    float32 range is ``InvalidArgumentError``, a NaN ``NonFiniteError``.
    """

    __slots__ = ("sample", "_ids", "_ids_ref", "_sample_address", "_frame", "_frame_address", "_length",
                 "_length_ref")

    def __init__(self, system_id: int, component_id: int) -> None:
        _check_byte(system_id, "system_id")
        _check_byte(component_id, "component_id")
        self._ids = _MavlinkIds(0, system_id, component_id, 0, 0)
        self._ids_ref = ctypes.byref(self._ids)
        self.sample = np.zeros(SAMPLE_SIZE)
        self._sample_address = _address(self.sample)
        self._frame = (c_ubyte * MAVLINK_SETPOINT_FRAME_MAX)()
        self._frame_address = ctypes.addressof(self._frame)
        self._length = c_size_t()
        self._length_ref = ctypes.byref(self._length)

    def reference_frame(self, reference: Reference, t_s: float, time_boot_ms: int, seq: int, target_system: int,
                        target_component: int) -> bytes:
        """The frame of ``reference`` sampled at ``t_s`` (inside its span), stamped
        ``time_boot_ms`` (autopilot boot time, 0 .. 2^32 - 1): one core call; the sample is left in
        ``sample``."""
        self._set_ids(time_boot_ms, seq, target_system, target_component)
        status = _reference_setpoint_frame(reference._handle, t_s, time_boot_ms, self._ids_ref,
                                           self._sample_address, self._frame_address, MAVLINK_SETPOINT_FRAME_MAX,
                                           self._length_ref)
        if status:
            _raise_for(status)
        return ctypes.string_at(self._frame_address, self._length.value)

    def sample_frame(self, sample, time_boot_ms: int, seq: int, target_system: int, target_component: int) -> bytes:
        """The frame of a sample (``SAMPLE_SIZE``,) laid out as ``Reference.evaluate`` returns it."""
        values = _as_f64(sample, (SAMPLE_SIZE,), "sample")
        self._set_ids(time_boot_ms, seq, target_system, target_component)
        status = _mavlink_setpoint_frame(_address(values), time_boot_ms, self._ids_ref, self._frame_address,
                                         MAVLINK_SETPOINT_FRAME_MAX, self._length_ref)
        if status:
            _raise_for(status)
        self.sample[:] = values
        return ctypes.string_at(self._frame_address, self._length.value)

    def _set_ids(self, time_boot_ms: int, seq: int, target_system: int, target_component: int) -> None:
        # ctypes would wrap a too-large int silently; one test for the common case, names on failure.
        if (seq | target_system | target_component) >> 8 or time_boot_ms >> 32 or time_boot_ms < 0:
            _check_byte(seq, "seq")
            _check_byte(target_system, "target_system")
            _check_byte(target_component, "target_component")
            raise InvalidArgumentError(f"time_boot_ms = {time_boot_ms} outside 0 .. 2^32 - 1")
        ids = self._ids
        ids.seq = seq
        ids.target_system = target_system
        ids.target_component = target_component


def _check_byte(value, name: str) -> None:
    if not (isinstance(value, int) and 0 <= value <= 255):
        raise InvalidArgumentError(f"{name} = {value!r} outside 0..255")
