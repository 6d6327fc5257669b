"""The core's dense QP and the handoff transition (eq:handoff_continuity), with the defaults
whose one home is the core (``TRANSITION_DEFAULTS``)."""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from ctypes import c_double, c_size_t, c_void_p

import numpy as np

from diffwam_exec.core._abi import (
    QP_INFEASIBLE,
    QP_MAX_ITERATIONS,
    QP_NOT_CONVEX,
    QP_NOT_RUN,
    QP_SOLVED,
    TRANSITION_COEFFICIENTS,
    dwm_qp_info,
    dwm_qp_settings,
    dwm_qp_solve,
    dwm_transition_default_settings,
    dwm_transition_info,
    dwm_transition_plan,
    dwm_transition_qp,
    dwm_transition_settings,
)
from diffwam_exec.core._arrays import address, as_f64, float64_array, raise_for
from diffwam_exec.core.reference import Reference
from diffwam_exec.errors import CoreError, InvalidArgumentError


QP_STATUS_NAMES = {QP_NOT_RUN: "not_run", QP_SOLVED: "solved", QP_INFEASIBLE: "infeasible",
                   QP_MAX_ITERATIONS: "max_iterations", QP_NOT_CONVEX: "not_convex"}
"""The ``DWM_QP_...`` statuses by name, as the results report them."""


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
    settings = dwm_transition_settings()
    status = dwm_transition_default_settings(ctypes.byref(settings))
    if status:
        raise_for(status)
    return TransitionDefaults(settings.tracking_weight, settings.bound_samples, bool(settings.continuous_acceleration),
                              settings.qp.max_iterations, settings.qp.feasibility_tolerance)


TRANSITION_DEFAULTS = _read_transition_defaults()


@dataclass(frozen=True)
class QpResult:
    """What the core reports of a QP: ``status`` (a ``QP_STATUS_NAMES`` value), iterations, the
    objective 1/2 x'Px + q'x and the largest absolute constraint violation at x."""

    status: str
    iterations: int
    objective: float
    max_violation: float


@dataclass(frozen=True)
class TransitionResult:
    """What the core reports of a transition: ``status`` of the first axis not solved ("solved"
    when all were), that axis (-1: none), whether every axis joins in acceleration too, and the
    iterations, objective (jerk energy plus the weighted blend distance, summed over the axes)
    and largest constraint violation."""

    status: str
    failed_axis: int
    acceleration_continuous: bool
    iterations: int
    objective: float
    max_violation: float


@dataclass(frozen=True)
class TransitionQp:
    """The QP of one axis exactly as the core poses it: minimise 1/2 x'Px + q'x subject to
    A_eq x = b_eq and l_in <= A_in x <= u_in, x the septic's 8 coefficients."""

    P: np.ndarray
    q: np.ndarray
    A_eq: np.ndarray
    b_eq: np.ndarray
    A_in: np.ndarray
    l_in: np.ndarray
    u_in: np.ndarray


def _qp_settings(max_iterations: int | None, feasibility_tolerance: float | None) -> dwm_qp_settings:
    return dwm_qp_settings(TRANSITION_DEFAULTS.max_iterations if max_iterations is None else max_iterations,
                       TRANSITION_DEFAULTS.feasibility_tolerance if feasibility_tolerance is None else feasibility_tolerance)


def qp_solve(P, q, A_eq=None, b_eq=None, A_in=None, l_in=None, u_in=None, *, max_iterations: int | None = None,
             feasibility_tolerance: float | None = None) -> tuple[np.ndarray, QpResult]:
    """The core's dense QP: min 1/2 x'Px + q'x s.t. A_eq x = b_eq, l_in <= A_in x <= u_in.

    Returns (x, its ``QpResult``). An infeasible,
    non-converged or non-convex problem raises InfeasibleError / NotConvergedError /
    NotConvexError whose ``info`` and ``x`` attributes hold the last iterate's residuals.
    """
    P_ = float64_array(P, "P")
    n = P_.shape[0] if P_.ndim == 2 else 0
    P_ = as_f64(P_, (n, n), "P")
    q_ = as_f64(q, (n,), "q")
    A_eq_ = as_f64(np.zeros((0, n)) if A_eq is None else A_eq, (np.shape(A_eq)[0] if A_eq is not None else 0, n), "A_eq")
    m_eq = A_eq_.shape[0]
    b_eq_ = as_f64(np.zeros(0) if b_eq is None else b_eq, (m_eq,), "b_eq")
    A_in_ = as_f64(np.zeros((0, n)) if A_in is None else A_in, (np.shape(A_in)[0] if A_in is not None else 0, n), "A_in")
    m_in = A_in_.shape[0]
    l_ = as_f64(np.full(m_in, -np.inf) if l_in is None else l_in, (m_in,), "l_in")
    u_ = as_f64(np.full(m_in, np.inf) if u_in is None else u_in, (m_in,), "u_in")
    x = np.empty(n)
    info = dwm_qp_info()
    settings = _qp_settings(max_iterations, feasibility_tolerance)
    status = dwm_qp_solve(n, address(P_), address(q_), m_eq, address(A_eq_), address(b_eq_), m_in, address(A_in_),
                       address(l_), address(u_), ctypes.byref(settings), address(x), ctypes.byref(info))
    result = QpResult(QP_STATUS_NAMES.get(info.status, str(info.status)), info.iterations, info.objective,
                      info.max_violation)
    if status:
        try:
            raise_for(status)
        except CoreError as error:
            error.info, error.x = result, x
            raise
    return x, result


def transition_settings(max_velocity, max_acceleration, max_jerk, tracking_weight: float | None = None,
                        bound_samples: int | None = None, continuous_acceleration: bool | None = None,
                        max_iterations: int | None = None, feasibility_tolerance: float | None = None) -> dwm_transition_settings:
    """Limits (4,) each: north, east, down (m/s, m/s^2, m/s^3), yaw (rad/s, ...); any other
    setting left None is the core's default (``TRANSITION_DEFAULTS``)."""
    defaults = TRANSITION_DEFAULTS
    tracking_weight = defaults.tracking_weight if tracking_weight is None else tracking_weight
    bound_samples = defaults.bound_samples if bound_samples is None else bound_samples
    continuous_acceleration = defaults.continuous_acceleration if continuous_acceleration is None else continuous_acceleration
    if not isinstance(bound_samples, (int, np.integer)) or not 2 <= bound_samples <= 1000:
        raise InvalidArgumentError(f"bound_samples must be an int in [2, 1000], got {bound_samples!r}")
    v, a, j = (as_f64(x, (4,), name) for x, name in
               ((max_velocity, "max_velocity"), (max_acceleration, "max_acceleration"), (max_jerk, "max_jerk")))
    return dwm_transition_settings((c_double * 4)(*v), (c_double * 4)(*a), (c_double * 4)(*j), tracking_weight,
                               bound_samples, int(bool(continuous_acceleration)),
                               _qp_settings(max_iterations, feasibility_tolerance))


def transition_qp(committed: Reference, proposal: Reference, t_h: float, duration_s: float,
                  settings: dwm_transition_settings, axis: int) -> TransitionQp:
    """The QP of one axis of a transition, as the core poses it: P, q, A_eq, b_eq, A_in, l_in, u_in."""
    n = TRANSITION_COEFFICIENTS
    rows = 3 * settings.bound_samples
    P, q = np.empty((n, n)), np.empty(n)
    A_eq, b_eq = np.empty((6, n)), np.empty(6)
    A_in, l_in, u_in = np.empty((rows, n)), np.empty(rows), np.empty(rows)
    m_eq = c_size_t()
    status = dwm_transition_qp(committed._handle, proposal._handle, t_h, duration_s, ctypes.byref(settings), axis,
                            address(P), address(q), ctypes.byref(m_eq), address(A_eq), address(b_eq),
                            address(A_in), address(l_in), address(u_in))
    if status:
        raise_for(status)
    m = m_eq.value
    return TransitionQp(P, q, A_eq[:m].copy(), b_eq[:m].copy(), A_in, l_in, u_in)


def plan_transition(committed: Reference, proposal: Reference, t_h: float, duration_s: float,
                    settings: dwm_transition_settings) -> tuple[Reference, TransitionResult]:
    """The transition segment on [t_h, t_h + duration_s] and its info; a failure raises
    InfeasibleError / NotConvergedError / NotConvexError with ``info`` attached."""
    info = dwm_transition_info()
    handle = c_void_p()
    status = dwm_transition_plan(committed._handle, proposal._handle, t_h, duration_s, ctypes.byref(settings),
                              ctypes.byref(info), ctypes.byref(handle))
    result = TransitionResult(QP_STATUS_NAMES.get(info.status, str(info.status)), info.failed_axis,
                              bool(info.acceleration_continuous), info.iterations, info.objective, info.max_violation)
    if status:
        try:
            raise_for(status)
        except CoreError as error:
            error.info = result
            raise
    return Reference._adopt(handle), result
