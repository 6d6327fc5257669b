"""The core's dense QP against OSQP on identical problems, and the transition QP's contract."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from diffwam_exec import core
from diffwam_exec.errors import InfeasibleError, InvalidSizeError, NonFiniteError, NotConvexError

# Tight optimality tolerances; OSQP's default infeasibility tolerances (tighter ones make its
# certificate take longer than any sensible iteration limit).
OSQP_TIGHT = dict(eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=200000, verbose=False)


def osqp_solve(P, q, A_eq, b_eq, A_in, l_in, u_in):
    A = sp.csc_matrix(np.vstack([A_eq, A_in]))
    solver = osqp.OSQP()
    solver.setup(sp.csc_matrix(np.triu(P)), q, A, np.concatenate([b_eq, l_in]), np.concatenate([b_eq, u_in]),
                 **OSQP_TIGHT)
    return solver.solve(raise_error=False)


def violation(x, A_eq, b_eq, A_in, l_in, u_in):
    worst = np.abs(A_eq @ x - b_eq).max(initial=0.0)
    Ax = A_in @ x
    return max(worst, (l_in - Ax).max(initial=0.0), (Ax - u_in).max(initial=0.0))


def random_problem(rng: np.random.Generator, feasible: bool = True):
    n = int(rng.integers(2, 13))
    m_eq = int(rng.integers(0, max(1, n // 2)))
    m_in = int(rng.integers(0, 3 * n))
    L = rng.normal(size=(n, n))
    P = L @ L.T + rng.uniform(1e-2, 1.0) * np.eye(n)
    q = rng.normal(size=n) * rng.uniform(0.1, 10)
    x0 = rng.normal(size=n)
    A_eq = rng.normal(size=(m_eq, n))
    b_eq = A_eq @ x0
    A_in = rng.normal(size=(m_in, n))
    centre = A_in @ x0
    l_in = centre - rng.uniform(0.0, 1.0, m_in)
    u_in = centre + rng.uniform(0.0, 1.0, m_in)
    one_sided = rng.random(m_in) < 0.3  # some rows bounded on one side only
    u_in[one_sided] = np.inf
    if not feasible:
        # Two rows that contradict each other: a x >= c + 1 and a x <= c.
        a = rng.normal(size=n)
        c = a @ x0
        A_in = np.vstack([A_in, a, a])
        l_in = np.concatenate([l_in, [c + 1.0, -np.inf]])
        u_in = np.concatenate([u_in, [np.inf, c]])
    return P, q, A_eq, b_eq, A_in, l_in, u_in


def slsqp_objective(P, q, A_eq, b_eq, A_in, l_in, u_in) -> float:
    """scipy's SLSQP, the second opinion where OSQP stalls (it does on a few degenerate instances)."""
    from scipy.optimize import LinearConstraint, minimize

    constraints = [LinearConstraint(A_in, l_in, u_in)] if A_in.shape[0] else []
    if A_eq.shape[0]:
        constraints.append(LinearConstraint(A_eq, b_eq, b_eq))
    result = minimize(lambda z: 0.5 * z @ P @ z + q @ z, np.zeros(q.shape[0]), jac=lambda z: P @ z + q,
                      constraints=constraints, method="SLSQP", options=dict(ftol=1e-15, maxiter=2000))
    assert result.success, result.message
    assert violation(result.x, A_eq, b_eq, A_in, l_in, u_in) <= 1e-8
    return float(result.fun)


@settings(max_examples=500, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_matches_osqp_on_random_feasible_problems(seed):
    P, q, A_eq, b_eq, A_in, l_in, u_in = random_problem(np.random.default_rng(seed))
    x, info = core.qp_solve(P, q, A_eq, b_eq, A_in, l_in, u_in)
    reference = osqp_solve(P, q, A_eq, b_eq, A_in, l_in, u_in)
    scale = 1.0 + np.abs(np.concatenate([b_eq, l_in[np.isfinite(l_in)], u_in[np.isfinite(u_in)]])).max(initial=0.0)
    if reference.info.status == "solved":
        expected = reference.info.obj_val
        assert violation(reference.x, A_eq, b_eq, A_in, l_in, u_in) <= 1e-6 * scale
    else:  # e.g. "maximum iterations reached" on a degenerate vertex
        expected = slsqp_objective(P, q, A_eq, b_eq, A_in, l_in, u_in)
    objective = 0.5 * x @ P @ x + q @ x
    assert info.objective == pytest.approx(objective, rel=1e-12, abs=1e-12)
    assert objective == pytest.approx(expected, rel=1e-6, abs=1e-6)
    assert violation(x, A_eq, b_eq, A_in, l_in, u_in) <= 1e-6 * scale
    assert info.max_violation <= 1e-8 * scale  # ours holds its constraints to rounding


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_infeasible_problems_are_detected_by_both(seed):
    P, q, A_eq, b_eq, A_in, l_in, u_in = random_problem(np.random.default_rng(seed), feasible=False)
    with pytest.raises(InfeasibleError) as raised:
        core.qp_solve(P, q, A_eq, b_eq, A_in, l_in, u_in)
    assert raised.value.info.status == "infeasible"
    assert raised.value.info.max_violation > 0.0  # the residual that could not be removed
    assert osqp_solve(P, q, A_eq, b_eq, A_in, l_in, u_in).info.status == "primal infeasible"


def test_contradictory_equalities_and_bad_problems():
    P = np.eye(2)
    with pytest.raises(InfeasibleError):
        core.qp_solve(P, np.zeros(2), [[1.0, 1.0], [2.0, 2.0]], [1.0, 3.0])
    x, _ = core.qp_solve(P, np.zeros(2), [[1.0, 1.0], [2.0, 2.0]], [1.0, 2.0])  # redundant but consistent
    np.testing.assert_allclose(x, [0.5, 0.5], atol=1e-15)
    with pytest.raises(NotConvexError):
        core.qp_solve(np.diag([1.0, -1.0]), np.zeros(2))
    with pytest.raises(NonFiniteError):
        core.qp_solve(np.eye(2), [np.nan, 0.0])
    with pytest.raises(InvalidSizeError):
        core.qp_solve(np.eye(2), np.zeros(3))


def test_known_solution():
    # min (x - 3)^2 + (y - 1)^2 s.t. x + y = 2, x <= 1.5: the projection onto the line is (2, 0),
    # clipped by the bound to (1.5, 0.5).
    x, info = core.qp_solve(2 * np.eye(2), [-6.0, -2.0], [[1.0, 1.0]], [2.0], [[1.0, 0.0]], [-np.inf], [1.5])
    np.testing.assert_allclose(x, [1.5, 0.5], atol=1e-14)
    assert info.status == "solved"


def test_a_looser_feasibility_tolerance_still_solves():
    # Found by review: the final check used a fixed 1e-7, so tolerances above it reported
    # "not converged" for a solution inside the tolerance asked for.
    x, info = core.qp_solve(np.eye(1), [-0.99999], A_in=[[1.0]], l_in=[-np.inf], u_in=[0.99998],
                            feasibility_tolerance=1e-4)
    assert info.status == "solved" and x[0] == pytest.approx(0.99999, abs=2e-5)


def test_not_convex_reports_the_residual_at_its_iterate():
    with pytest.raises(NotConvexError) as raised:
        core.qp_solve(-np.eye(1), [0.0], A_eq=[[1.0]], b_eq=[5.0])
    assert raised.value.info.max_violation == pytest.approx(5.0)


def test_the_transition_defaults_have_one_home_in_the_core():
    """dwm_transition_default_settings is where the defaults live; the wrappers and the handoff
    configuration take theirs from it instead of restating them."""
    from diffwam_exec.planning.handoff_config import HandoffConfig

    defaults = core.TRANSITION_DEFAULTS
    assert (defaults.tracking_weight, defaults.bound_samples, defaults.continuous_acceleration,
            defaults.max_iterations, defaults.feasibility_tolerance) == (1.0, 20, True, 500, 1e-9)  # as c_api.h states
    config = HandoffConfig()
    assert (config.tracking_weight, config.bound_samples, config.continuous_acceleration) == (
        defaults.tracking_weight, defaults.bound_samples, defaults.continuous_acceleration)
    settings = core.transition_settings(np.ones(4), np.ones(4), np.ones(4))
    assert (settings.tracking_weight, settings.bound_samples, settings.continuous_acceleration) == (1.0, 20, 1)
    assert (settings.qp.max_iterations, settings.qp.feasibility_tolerance) == (500, 1e-9)
    chosen = core.transition_settings(np.ones(4), np.ones(4), np.ones(4), tracking_weight=2.5, max_iterations=7)
    assert (chosen.tracking_weight, chosen.bound_samples, chosen.qp.max_iterations) == (2.5, 20, 7)
