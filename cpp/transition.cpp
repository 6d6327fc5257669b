#include "diffwam/transition.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <string>

#include <Eigen/Eigenvalues>

#include "diffwam/error.hpp"

namespace diffwam {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr int kQuadratureNodes = 16;
constexpr int n = kTransitionCoefficients;

struct Quadrature {
  Eigen::VectorXd nodes, weights;  // on [0, 1]
};

// Gauss-Legendre nodes and weights by Golub-Welsch, computed once.
const Quadrature& gauss_legendre() {
  static const Quadrature rule = [] {
    Eigen::MatrixXd J = Eigen::MatrixXd::Zero(kQuadratureNodes, kQuadratureNodes);
    for (int i = 1; i < kQuadratureNodes; ++i) {
      J(i, i - 1) = J(i - 1, i) = i / std::sqrt(4.0 * i * i - 1.0);
    }
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eigen(J);
    Quadrature q;
    q.nodes = (eigen.eigenvalues().array() + 1.0) / 2.0;
    q.weights = eigen.eigenvectors().row(0).transpose().array().square();  // sums to 1 on [0, 1]
    return q;
  }();
  return rule;
}

// The QP's unknowns are coefficients in the shifted Legendre basis L_k(s), k < n, s in [0, 1]:
// its Gram matrices are far better conditioned than the monomials' (the monomial Gram matrix on
// [0, 1] is the Hilbert matrix: condition 1e10 at degree 7), which the active-set steps need.
// d-th derivative with respect to s of L_0..L_{n-1} at s, by the recurrences
//   (k+1) L_{k+1} = (2k+1) u L_k - k L_{k-1},   L_{k+1}^(d) = L_{k-1}^(d) + (2k+1) L_k^(d-1)
// in u = 2s - 1, then d/ds = 2 d/du.
using BasisRow = Eigen::Matrix<double, 1, n>;

BasisRow basis(double s, int d) {
  const double u = 2.0 * s - 1.0;
  double L[4][n] = {};  // L[i][k] = d^i L_k / du^i, i <= 3
  L[0][0] = 1.0;
  L[0][1] = u;
  for (int k = 1; k + 1 < n; ++k) L[0][k + 1] = ((2 * k + 1) * u * L[0][k] - k * L[0][k - 1]) / (k + 1);
  for (int i = 1; i <= d; ++i) {
    for (int k = 0; k + 1 < n; ++k) {
      L[i][k + 1] = (k >= 1 ? L[i][k - 1] : 0.0) + (2 * k + 1) * L[i - 1][k];
    }
  }
  BasisRow row;
  const double scale = static_cast<double>(1 << d);  // d/ds = 2 d/du
  for (int k = 0; k < n; ++k) row[k] = L[d][k] * scale;
  return row;
}

// Monomial coefficients in s of each shifted Legendre polynomial: row k holds L_k's.
const Eigen::MatrixXd& legendre_to_monomial() {
  static const Eigen::MatrixXd M = [] {
    Eigen::MatrixXd m = Eigen::MatrixXd::Zero(n, n);
    m(0, 0) = 1.0;
    m(1, 0) = -1.0;
    m(1, 1) = 2.0;
    for (int k = 1; k + 1 < n; ++k) {
      // (k+1) L_{k+1} = (2k+1) (2s - 1) L_k - k L_{k-1}
      for (int j = 0; j < n; ++j) {
        double value = -(2 * k + 1) * m(k, j) - k * m(k - 1, j);
        if (j > 0) value += 2.0 * (2 * k + 1) * m(k, j - 1);
        m(k + 1, j) = value / (k + 1);
      }
    }
    return m;
  }();
  return M;
}

// What every transition QP shares: the basis at the quadrature nodes and its Gram matrices
// (exact: the integrands have degree <= 14, the 16-node rule integrates degree 31).
struct BasisTables {
  Eigen::Matrix<double, kQuadratureNodes, n> value_at_nodes;  // L_k(s_q)
  Eigen::Matrix<double, n, n> value_gram;                    // integral_0^1 L L^T ds
  Eigen::Matrix<double, n, n> jerk_gram;                     // integral_0^1 L''' L'''^T ds
};

const BasisTables& basis_tables() {
  static const BasisTables tables = [] {
    const Quadrature& rule = gauss_legendre();
    BasisTables t;
    t.value_gram.setZero();
    t.jerk_gram.setZero();
    for (int i = 0; i < kQuadratureNodes; ++i) {
      const BasisRow value = basis(rule.nodes[i], 0);
      const BasisRow third = basis(rule.nodes[i], 3);
      t.value_at_nodes.row(i) = value;
      t.value_gram += rule.weights[i] * value.transpose() * value;
      t.jerk_gram += rule.weights[i] * third.transpose() * third;
    }
    return t;
  }();
  return tables;
}

double clamp_to(const Reference& reference, double t) {
  return std::min(std::max(t, reference.start_s()), reference.expiry_s());
}

double smoothstep(double s) { return s * s * s * (10.0 + s * (-15.0 + 6.0 * s)); }

void check_settings(const Reference& committed, const Reference& proposal, double t_h, double duration_s,
                    const TransitionSettings& settings) {
  if (!std::isfinite(t_h)) throw Error(Status::kNonFinite, "handoff time is not finite");
  if (!(std::isfinite(duration_s) && duration_s > 0.0)) {
    throw Error(Status::kInvalidArgument, "transition duration must be finite and > 0, got " + std::to_string(duration_s));
  }
  for (int axis = 0; axis < kReferenceAxes; ++axis) {
    for (double limit : {settings.max_velocity[axis], settings.max_acceleration[axis], settings.max_jerk[axis]}) {
      if (!(std::isfinite(limit) && limit > 0.0)) {
        throw Error(Status::kInvalidArgument, "transition limits must be finite and > 0 (axis " + std::to_string(axis) + ")");
      }
    }
  }
  if (!(std::isfinite(settings.tracking_weight) && settings.tracking_weight > 0.0)) {
    throw Error(Status::kInvalidArgument, "transition tracking weight must be finite and > 0");
  }
  if (settings.bound_samples < 2 || settings.bound_samples > 1000) {
    throw Error(Status::kInvalidArgument, "transition bound samples must be in [2, 1000]");
  }
  auto inside = [](const Reference& r, double t) { return t >= r.start_s() && t <= r.expiry_s(); };
  if (!inside(committed, t_h)) {
    std::ostringstream message;
    message.precision(17);
    message << "handoff time " << t_h << " s is outside the committed reference [" << committed.start_s() << ", "
            << committed.expiry_s() << "] s";
    throw Error(Status::kOutOfRange, message.str());
  }
  if (!inside(proposal, t_h + duration_s)) {
    std::ostringstream message;
    message.precision(17);
    message << "connection time " << t_h + duration_s << " s is outside the proposal reference ["
            << proposal.start_s() << ", " << proposal.expiry_s() << "] s";
    throw Error(Status::kOutOfRange, message.str());
  }
}

QpProblem axis_qp(const Reference& committed, const Reference& proposal, double t_h, double T,
                  const TransitionSettings& settings, int axis, bool continuous_acceleration) {
  const std::array<double, 4> start = committed.axis_derivatives(t_h, axis);
  std::array<double, 4> end = proposal.axis_derivatives(t_h + T, axis);
  // Yaw: aim for the proposal's heading by the short way round from the committed one.
  const double turns = axis == 3 ? std::round((start[0] - end[0]) / (2.0 * kPi)) : 0.0;
  end[0] += turns * 2.0 * kPi;

  QpProblem qp;
  // Distance to the blend, by quadrature: w T sum_q omega_q (phi_q a - b_q)^2; only the targets
  // b_q depend on the references (the Gram matrices are the same for every transition).
  const Quadrature& rule = gauss_legendre();
  const BasisTables& tables = basis_tables();
  Eigen::Matrix<double, n, 1> g = Eigen::Matrix<double, n, 1>::Zero();
  double target_energy = 0.0;  // sum omega b^2: makes objectives of different candidates comparable
  for (int i = 0; i < kQuadratureNodes; ++i) {
    const double s = rule.nodes[i];
    const double t = t_h + s * T;
    const double old_value = committed.axis_derivatives(clamp_to(committed, t), axis)[0];
    const double new_value = proposal.axis_derivatives(clamp_to(proposal, t), axis)[0] + turns * 2.0 * kPi;
    const double sigma = smoothstep(s);
    const double target = (1.0 - sigma) * old_value + sigma * new_value;
    g += rule.weights[i] * target * tables.value_at_nodes.row(i).transpose();
    target_energy += rule.weights[i] * target * target;
  }
  // Jerk energy: integral_0^T (d3p/dt3)^2 dt = T^-5 integral_0^1 (d3p/ds3)^2 ds.
  const Eigen::Matrix<double, n, n> H = tables.jerk_gram / std::pow(T, 5);
  const Eigen::Matrix<double, n, n>& G = tables.value_gram;
  const double w = settings.tracking_weight * T;
  qp.P = 2.0 * (H + w * G);
  qp.P = 0.5 * (qp.P + qp.P.transpose());
  qp.q = -2.0 * w * g;
  qp.constant = w * target_energy;

  // Continuity at both ends, in scaled time: d^k p / dt^k = T^-k d^k p / ds^k.
  const int derivatives = continuous_acceleration ? 3 : 2;
  qp.A_eq.resize(2 * derivatives, n);
  qp.b_eq.resize(2 * derivatives);
  for (int d = 0; d < derivatives; ++d) {
    qp.A_eq.row(d) = basis(0.0, d) / std::pow(T, d);
    qp.b_eq[d] = start[d];
    qp.A_eq.row(derivatives + d) = basis(1.0, d) / std::pow(T, d);
    qp.b_eq[derivatives + d] = end[d];
  }
  // |v|, |a|, |j| at evenly spaced samples, ends included.
  const int samples = settings.bound_samples;
  const double limits[3] = {settings.max_velocity[axis], settings.max_acceleration[axis], settings.max_jerk[axis]};
  qp.A_in.resize(3 * samples, n);
  qp.l_in.resize(3 * samples);
  qp.u_in.resize(3 * samples);
  const double time_scale[4] = {1.0, 1.0 / T, 1.0 / (T * T), 1.0 / (T * T * T)};  // d/dt = T^-1 d/ds
  for (int i = 0; i < samples; ++i) {
    const double s = static_cast<double>(i) / (samples - 1);
    for (int d = 1; d <= 3; ++d) {
      const int row = 3 * i + (d - 1);
      qp.A_in.row(row) = basis(s, d) * time_scale[d];
      qp.l_in[row] = -limits[d - 1];
      qp.u_in[row] = limits[d - 1];
    }
  }
  return qp;
}

}  // namespace

QpProblem transition_qp(const Reference& committed, const Reference& proposal, double t_h, double duration_s,
                        const TransitionSettings& settings, int axis) {
  check_settings(committed, proposal, t_h, duration_s, settings);
  if (axis < 0 || axis >= kReferenceAxes) throw Error(Status::kInvalidArgument, "axis must be 0..3");
  return axis_qp(committed, proposal, t_h, duration_s, settings, axis, settings.continuous_acceleration);
}

Reference plan_transition(const Reference& committed, const Reference& proposal, double t_h, double duration_s,
                          const TransitionSettings& settings, TransitionResult& result) {
  check_settings(committed, proposal, t_h, duration_s, settings);
  result = TransitionResult();
  result.acceleration_continuous = settings.continuous_acceleration;
  std::vector<double> coefficients(kReferenceAxes * kCoefficients, 0.0);
  QpStatus worst = QpStatus::kSolved;
  for (int axis = 0; axis < kReferenceAxes; ++axis) {
    QpResult solution =
        solve_dense_qp(axis_qp(committed, proposal, t_h, duration_s, settings, axis, settings.continuous_acceleration),
                       settings.qp);
    if (solution.status == QpStatus::kInfeasible && settings.continuous_acceleration) {
      // Acceleration continuity cannot hold within the limits here: position and velocity only.
      result.iterations += solution.iterations;
      solution = solve_dense_qp(axis_qp(committed, proposal, t_h, duration_s, settings, axis, false), settings.qp);
      result.acceleration_continuous = false;
    }
    result.iterations += solution.iterations;
    result.objective += solution.objective;
    result.max_violation = std::max(result.max_violation, solution.max_violation);
    if (solution.status != QpStatus::kSolved) {
      if (result.failed_axis < 0) result.failed_axis = axis;
      if (worst == QpStatus::kSolved) worst = solution.status;
      continue;
    }
    const Eigen::VectorXd monomial = legendre_to_monomial().transpose() * solution.x;  // in s
    for (int k = 0; k < n; ++k) {
      coefficients[axis * kCoefficients + k] = monomial[k] / std::pow(duration_s, k);  // in t - t_h
    }
  }
  result.status = worst;
  if (worst != QpStatus::kSolved) {
    const char* axes[] = {"north", "east", "down", "yaw"};
    std::ostringstream message;
    message << "transition of " << duration_s << " s: the " << axes[result.failed_axis] << " axis QP "
            << (worst == QpStatus::kInfeasible ? "is infeasible" : worst == QpStatus::kMaxIterations ? "did not converge" : "is not convex")
            << " (max constraint violation " << result.max_violation << ")";
    throw Error(worst == QpStatus::kInfeasible ? Status::kInfeasible
                : worst == QpStatus::kMaxIterations ? Status::kNotConverged : Status::kNotConvex,
                message.str());
  }
  return Reference({t_h, t_h + duration_s}, std::move(coefficients));
}

}  // namespace diffwam
