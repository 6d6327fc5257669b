"""The raw ctypes layer: ``include/diffwam/c_api.h`` mirrored one to one, as llama-cpp-python
mirrors ``llama.h``. Every symbol is declared once, with its C prototype beside it, in the
header's order; the structs carry the header's field names; the constants are the header's.
Nothing here checks an argument: the wrappers beside this module do (``se3``, ``pose_history``,
``lifter``, ``reference``, ``propagation``, ``transition``, ``setpoint_frame``), and
tests/python/core/test_abi_layer.py holds this file to the header.

Every array crosses as a raw data pointer (``P``, a ``c_void_p``); a handle is a ``c_void_p``.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, c_char_p, c_double, c_int, c_size_t, c_uint32, c_void_p

from diffwam_exec.core._library import load_library

EXPECTED_ABI_VERSION = 7
"""``DWM_ABI_VERSION`` of the header this layer mirrors."""

# Constants of the header (``#define DWM_...``).
MAX_TRANSLATION_M = 1e7
"""``DWM_MAX_TRANSLATION_M``: the largest translation component (m) the core accepts in a pose."""
REFERENCE_AXES = 4
"""``DWM_REFERENCE_AXES``: north, east, down (m, NED) and unwrapped yaw (rad)."""
MAX_DEGREE = 7
"""``DWM_MAX_DEGREE``."""
COEFFICIENTS = 8
"""``DWM_COEFFICIENTS``: per axis and segment, ascending powers of (t - segment start)."""
SAMPLE_SIZE = 14
"""``DWM_SAMPLE_SIZE``: p[0:3] v[3:6] a[6:9] j[9:12] (NED), yaw [12] (wrapped), yaw rate [13]."""
MAX_BATCH = 1 << 24
"""``DWM_MAX_BATCH``."""
TRANSITION_COEFFICIENTS = 8
"""``DWM_TRANSITION_COEFFICIENTS``."""
MAVLINK_SETPOINT_FRAME_MAX = 65
"""``DWM_MAVLINK_SETPOINT_FRAME_MAX``: the longest frame the setpoint encoder writes."""
QP_NOT_RUN, QP_SOLVED, QP_INFEASIBLE, QP_MAX_ITERATIONS, QP_NOT_CONVEX = -1, 0, 1, 2, 3
"""``DWM_QP_...``: the status of a QP in ``dwm_qp_info`` and ``dwm_transition_info``."""

_lib = load_library()

# The version first, before any other symbol is looked up: a core built from other sources may
# lack some, and then says so here rather than as an undefined symbol.
_lib.dwm_abi_version.restype = c_int
_lib.dwm_abi_version.argtypes = []
if _lib.dwm_abi_version() != EXPECTED_ABI_VERSION:
    raise ImportError(
        f"diffwam core ABI version {_lib.dwm_abi_version()} does not match the Python package's "
        f"{EXPECTED_ABI_VERSION}: rebuild the core and the package from the same source"
    )

P = c_void_p
"""An array argument: the address of its first element."""
HANDLE_OUT = POINTER(c_void_p)
"""Where a create function writes the new handle."""


def _declare(name: str, restype, *argtypes):
    function = getattr(_lib, name)
    function.restype = restype
    function.argtypes = list(argtypes)
    return function


# ---- The structs ---------------------------------------------------------------------------------


class dwm_continuity_tolerance(ctypes.Structure):
    _fields_ = [(name, c_double) for name in
                ("position_m", "velocity_m_s", "acceleration_m_s2", "yaw_rad", "yaw_rate_rad_s")]


class dwm_tracking_model(ctypes.Structure):
    _fields_ = [("error_dynamics", c_double * 27), ("jerk_noise_psd", c_double * 3)]  # double[3][9], flattened


class dwm_qp_settings(ctypes.Structure):
    _fields_ = [("max_iterations", c_int), ("feasibility_tolerance", c_double)]


class dwm_qp_info(ctypes.Structure):
    _fields_ = [("status", c_int), ("iterations", c_int), ("objective", c_double), ("max_violation", c_double)]


class dwm_transition_settings(ctypes.Structure):
    _fields_ = [("max_velocity", c_double * 4), ("max_acceleration", c_double * 4), ("max_jerk", c_double * 4),
                ("tracking_weight", c_double), ("bound_samples", c_int), ("continuous_acceleration", c_int),
                ("qp", dwm_qp_settings)]


class dwm_transition_info(ctypes.Structure):
    _fields_ = [("status", c_int), ("failed_axis", c_int), ("acceleration_continuous", c_int), ("iterations", c_int),
                ("objective", c_double), ("max_violation", c_double)]


class dwm_mavlink_ids(ctypes.Structure):
    _fields_ = [(name, c_int) for name in ("seq", "system_id", "component_id", "target_system", "target_component")]


# ---- The functions, in the header's order ------------------------------------------------------

# const char* dwm_last_error(void);
dwm_last_error = _declare("dwm_last_error", c_char_p)
# const char* dwm_status_name(int status);
dwm_status_name = _declare("dwm_status_name", c_char_p, c_int)
# int dwm_abi_version(void);
dwm_abi_version = _declare("dwm_abi_version", c_int)
# const char* dwm_version(void);
dwm_version = _declare("dwm_version", c_char_p)
# int dwm_noop(void);
dwm_noop = _declare("dwm_noop", c_int)
# int dwm_noop3(const double* a, const double* b, double* out);
dwm_noop3 = _declare("dwm_noop3", c_int, P, P, P)
# int dwm_se3_check(const double* T, size_t n, double tolerance);
dwm_se3_check = _declare("dwm_se3_check", c_int, P, c_size_t, c_double)
# int dwm_se3_compose(const double* T_a_b, const double* T_b_c, double* T_a_c);
dwm_se3_compose = _declare("dwm_se3_compose", c_int, P, P, P)
# int dwm_se3_inverse(const double* T_a_b, double* T_b_a);
dwm_se3_inverse = _declare("dwm_se3_inverse", c_int, P, P)
# int dwm_se3_interpolate(const double* T0, const double* T1, double alpha, double* T_out);
dwm_se3_interpolate = _declare("dwm_se3_interpolate", c_int, P, P, c_double, P)
# int dwm_so3_from_quaternion(const double* q_wxyz, double* R);
dwm_so3_from_quaternion = _declare("dwm_so3_from_quaternion", c_int, P, P)
# int dwm_so3_to_quaternion(const double* R, double* q_wxyz);
dwm_so3_to_quaternion = _declare("dwm_so3_to_quaternion", c_int, P, P)
# int dwm_se3_yaw_ned(const double* T_w_b, double* yaw_rad);
dwm_se3_yaw_ned = _declare("dwm_se3_yaw_ned", c_int, P, POINTER(c_double))
# int dwm_pose_history_create(size_t capacity, double tolerance_s, dwm_pose_history** out);
dwm_pose_history_create = _declare("dwm_pose_history_create", c_int, c_size_t, c_double, POINTER(c_void_p))
# void dwm_pose_history_destroy(dwm_pose_history* history);
dwm_pose_history_destroy = _declare("dwm_pose_history_destroy", None, c_void_p)
# int dwm_pose_history_push(dwm_pose_history* history, const double* t_s, const double* T_w_b, size_t n);
dwm_pose_history_push = _declare("dwm_pose_history_push", c_int, c_void_p, P, P, c_size_t)
# int dwm_pose_history_at(const dwm_pose_history* history, double t_s, double* T_w_b);
dwm_pose_history_at = _declare("dwm_pose_history_at", c_int, c_void_p, c_double, P)
# int dwm_pose_history_size(const dwm_pose_history* history, size_t* n);
dwm_pose_history_size = _declare("dwm_pose_history_size", c_int, c_void_p, POINTER(c_size_t))
# int dwm_pose_history_span(const dwm_pose_history* history, double* t_oldest_s, double* t_newest_s);
dwm_pose_history_span = _declare("dwm_pose_history_span", c_int, c_void_p, POINTER(c_double), POINTER(c_double))
# int dwm_pose_history_clear(dwm_pose_history* history);
dwm_pose_history_clear = _declare("dwm_pose_history_clear", c_int, c_void_p)
# int dwm_lift_proposal(const double* T_w_b_capture, const double* T_b_c, const double* T_cn_ck, size_t n, double*
#     T_w_ck, double* T_w_bk, double* yaw_ned);
dwm_lift_proposal = _declare("dwm_lift_proposal", c_int, P, P, P, c_size_t, P, P, P)
# int dwm_lifter_create(const double* T_b_c, dwm_lifter** out);
dwm_lifter_create = _declare("dwm_lifter_create", c_int, P, POINTER(c_void_p))
# void dwm_lifter_destroy(dwm_lifter* lifter);
dwm_lifter_destroy = _declare("dwm_lifter_destroy", None, c_void_p)
# int dwm_lifter_lift(const dwm_lifter* lifter, const double* T_w_b_capture, const double* T_cn_ck, size_t n,
#     double* out);
dwm_lifter_lift = _declare("dwm_lifter_lift", c_int, c_void_p, P, P, c_size_t, P)
# int dwm_reference_create(const double* knots_s, size_t n_segments, const double* coefficients, dwm_reference** out);
dwm_reference_create = _declare("dwm_reference_create", c_int, P, c_size_t, P, HANDLE_OUT)
# int dwm_reference_create_cubic_spline(const double* t_s, const double* p_ned, const double* yaw_rad, size_t n,
#     dwm_reference** out);
dwm_reference_create_cubic_spline = _declare(
    "dwm_reference_create_cubic_spline", c_int, P, P, P, c_size_t, HANDLE_OUT
)
# void dwm_reference_destroy(dwm_reference* reference);
dwm_reference_destroy = _declare("dwm_reference_destroy", None, c_void_p)
# int dwm_reference_span(const dwm_reference* reference, double* start_s, double* expiry_s);
dwm_reference_span = _declare("dwm_reference_span", c_int, c_void_p, POINTER(c_double), POINTER(c_double))
# int dwm_reference_segment_count(const dwm_reference* reference, size_t* n_segments);
dwm_reference_segment_count = _declare("dwm_reference_segment_count", c_int, c_void_p, POINTER(c_size_t))
# int dwm_reference_coefficients(const dwm_reference* reference, double* knots_s, size_t knots_length, double*
#     coefficients, size_t coefficients_length);
dwm_reference_coefficients = _declare("dwm_reference_coefficients", c_int, c_void_p, P, c_size_t, P, c_size_t)
# int dwm_reference_evaluate(const dwm_reference* reference, double t_s, double* sample);
dwm_reference_evaluate = _declare("dwm_reference_evaluate", c_int, c_void_p, c_double, P)
# int dwm_reference_evaluate_many(const dwm_reference* reference, const double* t_s, size_t n, double* samples);
dwm_reference_evaluate_many = _declare("dwm_reference_evaluate_many", c_int, c_void_p, P, c_size_t, P)
# int dwm_reference_retime(const dwm_reference* reference, double speed_factor, dwm_reference** out);
dwm_reference_retime = _declare("dwm_reference_retime", c_int, c_void_p, c_double, HANDLE_OUT)
# int dwm_reference_concatenate(const dwm_reference* first, const dwm_reference* second, const
#     dwm_continuity_tolerance* tolerance, dwm_reference** out);
dwm_reference_concatenate = _declare(
    "dwm_reference_concatenate", c_int, c_void_p, c_void_p, POINTER(dwm_continuity_tolerance), HANDLE_OUT
)
# int dwm_reference_shift(const dwm_reference* reference, double dt_s, dwm_reference** out);
dwm_reference_shift = _declare("dwm_reference_shift", c_int, c_void_p, c_double, HANDLE_OUT)
# int dwm_reference_slice(const dwm_reference* reference, double from_s, double to_s, dwm_reference** out);
dwm_reference_slice = _declare("dwm_reference_slice", c_int, c_void_p, c_double, c_double, HANDLE_OUT)
# int dwm_reference_axis_derivatives(const dwm_reference* reference, double t_s, int axis, double* out);
dwm_reference_axis_derivatives = _declare("dwm_reference_axis_derivatives", c_int, c_void_p, c_double, c_int, P)
# int dwm_reference_axis_derivatives_many(const dwm_reference* reference, const double* t_s, size_t n, int axis,
#     double* out);
dwm_reference_axis_derivatives_many = _declare(
    "dwm_reference_axis_derivatives_many", c_int, c_void_p, P, c_size_t, c_int, P
)
# int dwm_reference_extrema(const dwm_reference* reference, double* peaks, double* down_range_m);
dwm_reference_extrema = _declare("dwm_reference_extrema", c_int, c_void_p, P, P)
# int dwm_tracking_model_second_order(const double* omega_rad_s, const double* zeta, const double* accel_lag_s,
#     const double* jerk_noise_psd, dwm_tracking_model* out);
dwm_tracking_model_second_order = _declare(
    "dwm_tracking_model_second_order", c_int, P, P, P, P, POINTER(dwm_tracking_model)
)
# int dwm_propagate_state(const dwm_reference* committed, const dwm_tracking_model* model, double t_s, const double*
#     s, const double* P, double horizon_s, double* s_out, double* P_out);
dwm_propagate_state = _declare(
    "dwm_propagate_state", c_int, c_void_p, POINTER(dwm_tracking_model), c_double, P, P, c_double, P, P
)
# int dwm_qp_solve(size_t n, const double* P, const double* q, size_t m_eq, const double* A_eq, const double* b_eq,
#     size_t m_in, const double* A_in, const double* l_in, const double* u_in, const dwm_qp_settings* settings,
#     double* x, dwm_qp_info* info);
dwm_qp_solve = _declare(
    "dwm_qp_solve", c_int, c_size_t, P, P, c_size_t, P, P, c_size_t, P, P, P, POINTER(dwm_qp_settings), P, POINTER(dwm_qp_info)
)
# int dwm_transition_default_settings(dwm_transition_settings* out);
dwm_transition_default_settings = _declare("dwm_transition_default_settings", c_int, POINTER(dwm_transition_settings))
# int dwm_transition_qp(const dwm_reference* committed, const dwm_reference* proposal, double t_h, double
#     duration_s, const dwm_transition_settings* settings, int axis, double* P, double* q, size_t* m_eq, double*
#     A_eq, double* b_eq, double* A_in, double* l_in, double* u_in);
dwm_transition_qp = _declare(
    "dwm_transition_qp", c_int, c_void_p, c_void_p, c_double, c_double, POINTER(dwm_transition_settings), c_int, P, P, POINTER(c_size_t), P, P, P, P, P
)
# int dwm_transition_plan(const dwm_reference* committed, const dwm_reference* proposal, double t_h, double
#     duration_s, const dwm_transition_settings* settings, dwm_transition_info* info, dwm_reference** out);
dwm_transition_plan = _declare(
    "dwm_transition_plan", c_int, c_void_p, c_void_p, c_double, c_double, POINTER(dwm_transition_settings), POINTER(dwm_transition_info), HANDLE_OUT
)
# int dwm_mavlink_setpoint_frame(const double* sample, uint32_t time_boot_ms, const dwm_mavlink_ids* ids, unsigned
#     char* frame, size_t frame_capacity, size_t* frame_length);
dwm_mavlink_setpoint_frame = _declare(
    "dwm_mavlink_setpoint_frame", c_int, P, c_uint32, POINTER(dwm_mavlink_ids), P, c_size_t, POINTER(c_size_t)
)
# int dwm_reference_setpoint_frame(const dwm_reference* reference, double t_s, uint32_t time_boot_ms, const
#     dwm_mavlink_ids* ids, double* sample, unsigned char* frame, size_t frame_capacity, size_t* frame_length);
dwm_reference_setpoint_frame = _declare(
    "dwm_reference_setpoint_frame", c_int, c_void_p, c_double, c_uint32, POINTER(dwm_mavlink_ids), P, P, c_size_t, POINTER(c_size_t)
)
