#include "diffwam/dense_qp.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/QR>

#include "diffwam/error.hpp"

namespace diffwam {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

void check_problem(const QpProblem& p) {
  const Eigen::Index n = p.P.rows();
  auto fail = [](const std::string& message) { throw Error(Status::kInvalidSize, "QP: " + message); };
  if (n < 1 || p.P.cols() != n || p.q.size() != n) fail("P must be n x n and q n long, n >= 1");
  if (p.A_eq.rows() != p.b_eq.size() || (p.A_eq.rows() > 0 && p.A_eq.cols() != n)) fail("A_eq must be m_eq x n");
  if (p.A_in.rows() != p.l_in.size() || p.A_in.rows() != p.u_in.size() ||
      (p.A_in.rows() > 0 && p.A_in.cols() != n)) {
    fail("A_in must be m_in x n with l and u m_in long");
  }
  auto finite = [](const auto& m) { return m.size() == 0 || m.allFinite(); };
  if (!finite(p.P) || !finite(p.q) || !finite(p.A_eq) || !finite(p.b_eq) || !finite(p.A_in)) {
    throw Error(Status::kNonFinite, "QP: NaN or Inf in P, q, A_eq, b_eq or A_in");
  }
  for (Eigen::Index i = 0; i < p.l_in.size(); ++i) {
    if (std::isnan(p.l_in[i]) || std::isnan(p.u_in[i]) || p.l_in[i] == kInf || p.u_in[i] == -kInf) {
      throw Error(Status::kNonFinite, "QP: bound row " + std::to_string(i) + " is NaN or an impossible infinity");
    }
  }
  if ((p.P - p.P.transpose()).cwiseAbs().maxCoeff() > 1e-9 * (1.0 + p.P.cwiseAbs().maxCoeff())) {
    throw Error(Status::kInvalidArgument, "QP: P is not symmetric");
  }
}

}  // namespace

double max_constraint_violation(const QpProblem& p, const Eigen::VectorXd& x) {
  double worst = 0.0;
  if (p.A_eq.rows() > 0) worst = (p.A_eq * x - p.b_eq).cwiseAbs().maxCoeff();
  if (p.A_in.rows() > 0) {
    const Eigen::VectorXd Ax = p.A_in * x;
    for (Eigen::Index i = 0; i < Ax.size(); ++i) {
      worst = std::max({worst, p.l_in[i] - Ax[i], Ax[i] - p.u_in[i]});
    }
  }
  return worst;
}

QpResult solve_dense_qp(const QpProblem& problem, const QpSettings& settings) {
  check_problem(problem);
  const Eigen::Index n = problem.P.rows();
  QpResult result;
  const Eigen::LLT<Eigen::MatrixXd> cholesky(problem.P);
  if (cholesky.info() != Eigen::Success) {
    result.status = QpStatus::kNotConvex;
    result.x = Eigen::VectorXd::Zero(n);
    result.objective = problem.constant;
    result.max_violation = max_constraint_violation(problem, result.x);  // the residual at x = 0
    return result;
  }
  // J = L^-T with P = L L^T, so that P^-1 = J J^T: the method works in the coordinates J^T.
  const Eigen::MatrixXd J = cholesky.matrixU().solve(Eigen::MatrixXd::Identity(n, n));
  const Eigen::MatrixXd P_inverse = J * J.transpose();

  // Every row as one-sided constraints n_i^T x >= b_i (rows of C); l == u rows are equalities.
  // One dense matrix rather than a vector per row: the solver runs many times per handoff.
  const Eigen::Index m_in = problem.A_in.rows();
  Eigen::MatrixXd C(problem.A_eq.rows() + 2 * m_in, n);
  Eigen::VectorXd bound(C.rows());
  std::vector<char> equality;
  Eigen::Index rows = 0;
  auto add_row = [&](const auto& normal, double b, bool is_equality) {
    C.row(rows) = normal;
    bound[rows++] = b;
    equality.push_back(is_equality);
  };
  for (Eigen::Index i = 0; i < problem.A_eq.rows(); ++i) add_row(problem.A_eq.row(i), problem.b_eq[i], true);
  for (Eigen::Index i = 0; i < m_in; ++i) {
    if (problem.l_in[i] == problem.u_in[i]) {
      add_row(problem.A_in.row(i), problem.l_in[i], true);
      continue;
    }
    if (problem.l_in[i] > -kInf) add_row(problem.A_in.row(i), problem.l_in[i], false);
    if (problem.u_in[i] < kInf) add_row(-problem.A_in.row(i), -problem.u_in[i], false);
  }
  C.conservativeResize(rows, n);
  bound.conservativeResize(rows);
  const Eigen::VectorXd row_norm = C.rowwise().norm();
  const std::size_t m = static_cast<std::size_t>(rows);
  std::vector<char> is_active(m, 0);
  auto slack = [&](std::size_t i, const Eigen::VectorXd& x) {
    return C.row(static_cast<Eigen::Index>(i)).dot(x) - bound[static_cast<Eigen::Index>(i)];
  };
  auto tolerance = [&](std::size_t i, double x_norm) {
    return settings.feasibility_tolerance *
           (1.0 + std::abs(bound[static_cast<Eigen::Index>(i)]) + row_norm[static_cast<Eigen::Index>(i)] * x_norm);
  };

  Eigen::VectorXd x = -P_inverse * problem.q;  // the unconstrained minimum
  std::vector<std::size_t> active;             // constraint indices, equalities first
  std::vector<double> dual;                    // their multipliers (>= 0 for inequalities)

  // Primal step z = H n+ and dual step r = N* n+ for adding a constraint of normal n+ (Goldfarb
  // and Idnani's operators), from a QR factorisation of J^T N re-formed at each step: with
  // d = J^T n+ and J^T N = Q1 R, z = J Q2 Q2^T d and r = R^-1 Q1^T d. The problems are small
  // enough that re-forming beats updating, and QR keeps the accuracy that the normal equations
  // N^T P^-1 N would square away on badly scaled problems.
  Eigen::VectorXd z, r;
  Eigen::MatrixXd B;
  auto directions = [&](const Eigen::VectorXd& normal) {
    const Eigen::VectorXd d = J.transpose() * normal;
    const Eigen::Index q = static_cast<Eigen::Index>(active.size());
    if (q == 0) {
      z = J * d;
      r.resize(0);
      return;
    }
    B.resize(n, q);
    for (Eigen::Index k = 0; k < q; ++k) B.col(k) = J.transpose() * C.row(static_cast<Eigen::Index>(active[static_cast<std::size_t>(k)])).transpose();
    const Eigen::HouseholderQR<Eigen::MatrixXd> qr(B);
    const Eigen::VectorXd Qt_d = qr.householderQ().adjoint() * d;
    r = qr.matrixQR().topLeftCorner(q, q).triangularView<Eigen::Upper>().solve(Qt_d.head(q));
    Eigen::VectorXd tail = Eigen::VectorXd::Zero(n);
    tail.tail(n - q) = Qt_d.tail(n - q);
    z = J * (qr.householderQ() * tail);
  };
  auto remove_active = [&](std::size_t position) {
    is_active[active[position]] = 0;
    active.erase(active.begin() + static_cast<std::ptrdiff_t>(position));
    dual.erase(dual.begin() + static_cast<std::ptrdiff_t>(position));
  };
  // A "solution" whose constraints do not hold (rounding beyond repair on a badly conditioned
  // problem) is reported as not converged, never as solved.
  // The check allows what the per-row tolerance allows (largest row), or 1e-7 relative.
  double largest_bound = 0.0;
  for (Eigen::Index i = 0; i < bound.size(); ++i) largest_bound = std::max(largest_bound, std::abs(bound[i]));
  const double largest_norm = row_norm.size() > 0 ? row_norm.maxCoeff() : 0.0;
  auto finish = [&](QpStatus status) {
    result.x = x;
    result.objective = 0.5 * x.dot(problem.P * x) + problem.q.dot(x) + problem.constant;
    result.max_violation = max_constraint_violation(problem, x);
    const double allowed = std::max(1e-7, 10.0 * settings.feasibility_tolerance) *
                           (1.0 + largest_bound + largest_norm * x.norm());
    result.status = status == QpStatus::kSolved && result.max_violation > allowed ? QpStatus::kMaxIterations : status;
    return result;
  };

  // Phase 1: the equalities. When they are independent (the usual case), all at once: in the
  // coordinates y = L^T x the problem is min 1/2 |y|^2 + (J^T q)^T y s.t. B^T y = b_eq with
  // B = J^T A_eq^T = Q1 R, so y = y0 + Q1 R^-T (b_eq - B^T y0) and the multipliers are
  // u = R^-1 Q1^T (y - y0). Otherwise one at a time, skipping redundant ones.
  std::vector<std::size_t> equalities;
  for (std::size_t i = 0; i < m; ++i) {
    if (equality[i]) equalities.push_back(i);
  }
  bool batched = false;
  if (!equalities.empty() && equalities.size() <= static_cast<std::size_t>(n)) {
    const Eigen::Index q = static_cast<Eigen::Index>(equalities.size());
    Eigen::MatrixXd B(n, q);
    Eigen::VectorXd b(q);
    for (Eigen::Index k = 0; k < q; ++k) {
      const Eigen::Index row = static_cast<Eigen::Index>(equalities[static_cast<std::size_t>(k)]);
      B.col(k) = J.transpose() * C.row(row).transpose();
      b[k] = bound[row];
    }
    const Eigen::HouseholderQR<Eigen::MatrixXd> qr(B);
    const auto R = qr.matrixQR().topLeftCorner(q, q).triangularView<Eigen::Upper>();
    const double largest = qr.matrixQR().diagonal().head(q).cwiseAbs().maxCoeff();
    if (qr.matrixQR().diagonal().head(q).cwiseAbs().minCoeff() > 1e-10 * largest) {
      const Eigen::MatrixXd Q1 = qr.householderQ() * Eigen::MatrixXd::Identity(n, q);
      const Eigen::VectorXd y0 = -(J.transpose() * problem.q);
      const Eigen::VectorXd y = y0 + Q1 * R.transpose().solve(b - B.transpose() * y0);
      const Eigen::VectorXd u = R.solve(Q1.transpose() * (y - y0));
      x = J * y;
      for (Eigen::Index k = 0; k < q; ++k) {
        active.push_back(equalities[static_cast<std::size_t>(k)]);
        is_active[equalities[static_cast<std::size_t>(k)]] = 1;
        dual.push_back(u[k]);
      }
      batched = true;
    }
  }
  for (std::size_t i : batched ? std::vector<std::size_t>{} : equalities) {
    const Eigen::VectorXd normal = C.row(static_cast<Eigen::Index>(i)).transpose();
    directions(normal);
    const double curvature = z.dot(normal);
    if (curvature <= 1e-14 * normal.dot(P_inverse * normal)) {
      // Dependent on the equalities already held: redundant if satisfied, else contradictory.
      if (std::abs(slack(i, x)) <= tolerance(i, x.norm())) continue;
      return finish(QpStatus::kInfeasible);
    }
    const double t = -slack(i, x) / curvature;
    x += t * z;
    for (std::size_t k = 0; k < active.size(); ++k) dual[k] -= t * r[static_cast<Eigen::Index>(k)];
    active.push_back(i);
    is_active[i] = 1;
    dual.push_back(t);
  }
  const std::size_t n_equalities = active.size();

  // Phase 2: add the most violated inequality until none is violated.
  while (true) {
    const Eigen::VectorXd slacks = C * x - bound;
    const double x_norm = x.norm();
    std::size_t added = m;
    double most_violated = 0.0;
    for (std::size_t i = 0; i < m; ++i) {
      if (equality[i] || is_active[i]) continue;
      const double s = slacks[static_cast<Eigen::Index>(i)];
      const double scaled = s / (1.0 + row_norm[static_cast<Eigen::Index>(i)]);
      if (s < -tolerance(i, x_norm) && scaled < most_violated) {
        most_violated = scaled;
        added = i;
      }
    }
    if (added == m) return finish(QpStatus::kSolved);

    const Eigen::VectorXd normal = C.row(static_cast<Eigen::Index>(added)).transpose();
    const double normal_curvature = normal.dot(P_inverse * normal);
    double added_dual = 0.0;
    while (true) {
      if (++result.iterations > settings.max_iterations) return finish(QpStatus::kMaxIterations);
      directions(normal);
      // Dual (partial) step: the largest t keeping the active inequalities' multipliers >= 0.
      double t_dual = kInf;
      std::size_t blocking = active.size();
      for (std::size_t k = n_equalities; k < active.size(); ++k) {
        const double rk = r[static_cast<Eigen::Index>(k)];
        if (rk > 1e-14 && dual[k] / rk < t_dual) {
          t_dual = dual[k] / rk;
          blocking = k;
        }
      }
      // Primal (full) step: the t that makes the added constraint hold with equality.
      const double curvature = z.dot(normal);
      const bool primal_direction = curvature > 1e-14 * normal_curvature;
      const double t_primal = primal_direction ? -slack(added, x) / curvature : kInf;
      const double t = std::min(t_dual, t_primal);
      if (t == kInf) return finish(QpStatus::kInfeasible);  // no multiplier can absorb it
      if (primal_direction) x += t * z;
      for (std::size_t k = 0; k < active.size(); ++k) dual[k] -= t * r[static_cast<Eigen::Index>(k)];
      added_dual += t;
      if (t == t_primal) {
        active.push_back(added);
        is_active[added] = 1;
        dual.push_back(added_dual);
        break;
      }
      remove_active(blocking);
    }
  }
}

}  // namespace diffwam
