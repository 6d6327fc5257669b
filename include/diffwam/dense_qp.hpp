// A small dense convex QP solver on Eigen: Goldfarb and Idnani's dual active-set method.
//
//   minimise 1/2 x^T P x + q^T x   subject to   A_eq x = b_eq,   l <= A_in x <= u
//
// Why dual active-set rather than ADMM: the transition problems are tiny (8 coefficients per axis,
// a few dozen bound rows), so each iteration's dense algebra costs next to nothing, the method
// ends in finitely many steps at the exact solution (equalities hold to rounding, which the 1e-9
// continuity acceptance needs; ADMM converges linearly and needs a polishing step for that),
// it needs no feasible starting point (it starts from the unconstrained minimum), and it proves
// infeasibility exactly when a violated constraint cannot be reached.
#pragma once

#include <Eigen/Core>

namespace diffwam {

struct QpProblem {
  Eigen::MatrixXd P;     // n x n, symmetric positive definite
  Eigen::VectorXd q;     // n
  Eigen::MatrixXd A_eq;  // m_eq x n
  Eigen::VectorXd b_eq;  // m_eq
  Eigen::MatrixXd A_in;  // m_in x n
  Eigen::VectorXd l_in;  // m_in, -inf for none
  Eigen::VectorXd u_in;  // m_in, +inf for none
  double constant = 0.0; // added to the objective (it does not change the solution)
};

enum class QpStatus { kSolved = 0, kInfeasible = 1, kMaxIterations = 2, kNotConvex = 3 };

struct QpSettings {
  int max_iterations = 500;
  double feasibility_tolerance = 1e-9;  // relative to the row's scale (1 + |bound| + |a||x|)
};

struct QpResult {
  QpStatus status = QpStatus::kNotConvex;
  Eigen::VectorXd x;       // the solution (or the last iterate when not solved)
  double objective = 0.0;  // 1/2 x^T P x + q^T x + constant at x
  double max_violation = 0.0;  // largest absolute constraint violation at x
  int iterations = 0;
};

// Checks sizes and finiteness (throws Error) and solves.
QpResult solve_dense_qp(const QpProblem& problem, const QpSettings& settings = QpSettings());

// Largest absolute violation of the problem's constraints at x.
double max_constraint_violation(const QpProblem& problem, const Eigen::VectorXd& x);

}  // namespace diffwam
