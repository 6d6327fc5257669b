// The C ABI of the dense QP and the handoff transition (eq:handoff_continuity).
#include "c_api/abi.hpp"

#include <sstream>
#include <vector>

#include <Eigen/Core>

#include "diffwam/dense_qp.hpp"
#include "diffwam/transition.hpp"

using namespace diffwam::abi;  // NOLINT: the ABI layer's own helpers

namespace {

using RowMajorMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

diffwam::QpSettings qp_settings(const dwm_qp_settings* settings) {
  diffwam::QpSettings out;
  if (settings != nullptr) {
    if (settings->max_iterations < 1 || !(settings->feasibility_tolerance > 0.0 && settings->feasibility_tolerance < 1.0)) {
      throw diffwam::Error(diffwam::Status::kInvalidArgument, "QP settings: max_iterations >= 1 and tolerance in (0, 1)");
    }
    out.max_iterations = settings->max_iterations;
    out.feasibility_tolerance = settings->feasibility_tolerance;
  }
  return out;
}

int qp_status_code(diffwam::QpStatus status) {
  switch (status) {
    case diffwam::QpStatus::kSolved: return DWM_OK;
    case diffwam::QpStatus::kInfeasible: return DWM_E_INFEASIBLE;
    case diffwam::QpStatus::kMaxIterations: return DWM_E_NOT_CONVERGED;
    default: return DWM_E_NOT_CONVEX;
  }
}

diffwam::TransitionSettings transition_settings(const dwm_transition_settings* settings) {
  diffwam::TransitionSettings out;
  for (int axis = 0; axis < 4; ++axis) {
    out.max_velocity[axis] = settings->max_velocity[axis];
    out.max_acceleration[axis] = settings->max_acceleration[axis];
    out.max_jerk[axis] = settings->max_jerk[axis];
  }
  out.tracking_weight = settings->tracking_weight;
  out.bound_samples = settings->bound_samples;
  out.continuous_acceleration = settings->continuous_acceleration != 0;
  out.qp = qp_settings(&settings->qp);
  return out;
}

}  // namespace

extern "C" {

int dwm_transition_default_settings(dwm_transition_settings* out) {
  return guarded("dwm_transition_default_settings", [&] {
    require(out, "out");
    const diffwam::TransitionSettings defaults;
    dwm_transition_settings settings{};
    for (int axis = 0; axis < 4; ++axis) {
      settings.max_velocity[axis] = defaults.max_velocity[axis];
      settings.max_acceleration[axis] = defaults.max_acceleration[axis];
      settings.max_jerk[axis] = defaults.max_jerk[axis];
    }
    settings.tracking_weight = defaults.tracking_weight;
    settings.bound_samples = defaults.bound_samples;
    settings.continuous_acceleration = defaults.continuous_acceleration ? 1 : 0;
    settings.qp.max_iterations = defaults.qp.max_iterations;
    settings.qp.feasibility_tolerance = defaults.qp.feasibility_tolerance;
    *out = settings;
  });
}

int dwm_qp_solve(size_t n, const double* P, const double* q, size_t m_eq, const double* A_eq, const double* b_eq,
                 size_t m_in, const double* A_in, const double* l_in, const double* u_in,
                 const dwm_qp_settings* settings, double* x, dwm_qp_info* info) {
  int solver_status = DWM_OK;
  const int status = guarded("dwm_qp_solve", [&] {
    require(P, "P");
    require(q, "q");
    require(x, "x");
    require(info, "info");
    if (m_eq > 0) {
      require(A_eq, "A_eq");
      require(b_eq, "b_eq");
    }
    if (m_in > 0) {
      require(A_in, "A_in");
      require(l_in, "l_in");
      require(u_in, "u_in");
    }
    if (n == 0 || n > 4096 || m_eq > 4096 || m_in > 65536) {
      throw diffwam::Error(diffwam::Status::kInvalidSize, "QP sizes outside 1 <= n <= 4096, m_eq <= 4096, m_in <= 65536");
    }
    const auto rows = [](size_t r) { return static_cast<Eigen::Index>(r); };
    diffwam::QpProblem problem;
    problem.P = Eigen::Map<const RowMajorMatrix>(P, rows(n), rows(n));
    problem.q = Eigen::Map<const Eigen::VectorXd>(q, rows(n));
    problem.A_eq = m_eq ? Eigen::MatrixXd(Eigen::Map<const RowMajorMatrix>(A_eq, rows(m_eq), rows(n))) : Eigen::MatrixXd(0, rows(n));
    problem.b_eq = m_eq ? Eigen::VectorXd(Eigen::Map<const Eigen::VectorXd>(b_eq, rows(m_eq))) : Eigen::VectorXd(0);
    problem.A_in = m_in ? Eigen::MatrixXd(Eigen::Map<const RowMajorMatrix>(A_in, rows(m_in), rows(n))) : Eigen::MatrixXd(0, rows(n));
    problem.l_in = m_in ? Eigen::VectorXd(Eigen::Map<const Eigen::VectorXd>(l_in, rows(m_in))) : Eigen::VectorXd(0);
    problem.u_in = m_in ? Eigen::VectorXd(Eigen::Map<const Eigen::VectorXd>(u_in, rows(m_in))) : Eigen::VectorXd(0);
    const diffwam::QpResult result = diffwam::solve_dense_qp(problem, qp_settings(settings));
    require_finite_result(result.x, "the solution x");
    require_finite_result(std::array<double, 2>{result.objective, result.max_violation},
                          "the objective or the constraint violation");
    Eigen::Map<Eigen::VectorXd>(x, rows(n)) = result.x;
    info->status = static_cast<int>(result.status);
    info->iterations = result.iterations;
    info->objective = result.objective;
    info->max_violation = result.max_violation;
    solver_status = qp_status_code(result.status);
    if (solver_status != DWM_OK) {
      std::ostringstream message;
      message << "QP " << (result.status == diffwam::QpStatus::kInfeasible ? "is infeasible"
                           : result.status == diffwam::QpStatus::kMaxIterations ? "did not converge"
                                                                                 : "is not convex (P not positive definite)")
              << " after " << result.iterations << " iterations; max constraint violation " << result.max_violation;
      throw diffwam::Error(static_cast<diffwam::Status>(solver_status), message.str());
    }
  });
  return status;
}

int dwm_transition_qp(const dwm_reference* committed, const dwm_reference* proposal, double t_h, double duration_s,
                      const dwm_transition_settings* settings, int axis, double* P, double* q, size_t* m_eq,
                      double* A_eq, double* b_eq, double* A_in, double* l_in, double* u_in) {
  return guarded("dwm_transition_qp", [&] {
    for (const void* pointer : {static_cast<const void*>(committed), static_cast<const void*>(proposal),
                                static_cast<const void*>(settings), static_cast<const void*>(P),
                                static_cast<const void*>(q), static_cast<const void*>(m_eq),
                                static_cast<const void*>(A_eq), static_cast<const void*>(b_eq),
                                static_cast<const void*>(A_in), static_cast<const void*>(l_in),
                                static_cast<const void*>(u_in)}) {
      require(pointer, "an argument");
    }
    const diffwam::QpProblem qp =
        diffwam::transition_qp(committed->reference, proposal->reference, t_h, duration_s, transition_settings(settings), axis);
    const auto n = qp.P.rows();
    for (const Eigen::MatrixXd* part : {&qp.P, &qp.A_eq, &qp.A_in}) require_finite_result(part->reshaped(), "the QP");
    for (const Eigen::VectorXd* part : {&qp.q, &qp.b_eq, &qp.l_in, &qp.u_in}) require_finite_result(*part, "the QP");
    Eigen::Map<RowMajorMatrix>(P, n, n) = qp.P;
    Eigen::Map<Eigen::VectorXd>(q, n) = qp.q;
    *m_eq = static_cast<size_t>(qp.A_eq.rows());
    Eigen::Map<RowMajorMatrix>(A_eq, qp.A_eq.rows(), n) = qp.A_eq;
    Eigen::Map<Eigen::VectorXd>(b_eq, qp.b_eq.size()) = qp.b_eq;
    Eigen::Map<RowMajorMatrix>(A_in, qp.A_in.rows(), n) = qp.A_in;
    Eigen::Map<Eigen::VectorXd>(l_in, qp.l_in.size()) = qp.l_in;
    Eigen::Map<Eigen::VectorXd>(u_in, qp.u_in.size()) = qp.u_in;
  });
}

int dwm_transition_plan(const dwm_reference* committed, const dwm_reference* proposal, double t_h, double duration_s,
                        const dwm_transition_settings* settings, dwm_transition_info* info, dwm_reference** out) {
  return guarded("dwm_transition_plan", [&] {
    require(committed, "committed");
    require(proposal, "proposal");
    require(settings, "settings");
    require(info, "info");
    require(out, "out");
    diffwam::TransitionResult result;
    auto report = [&] {
      info->status = static_cast<int>(result.status);
      info->failed_axis = result.failed_axis;
      info->acceleration_continuous = result.acceleration_continuous ? 1 : 0;
      info->iterations = result.iterations;
      info->objective = result.objective;
      info->max_violation = result.max_violation;
    };
    info->status = DWM_QP_NOT_RUN;  // stays so when the arguments are refused before any QP runs
    info->failed_axis = -1;
    info->acceleration_continuous = 0;
    info->iterations = 0;
    info->objective = 0.0;
    info->max_violation = 0.0;
    const diffwam::TransitionSettings checked = transition_settings(settings);
    try {
      diffwam::Reference segment =
          diffwam::plan_transition(committed->reference, proposal->reference, t_h, duration_s, checked, result);
      require_finite_result(std::array<double, 2>{result.objective, result.max_violation},
                            "the transition's objective or constraint violation");
      report();
      *out = new dwm_reference{std::move(segment)};
    } catch (const diffwam::Error& error) {
      const diffwam::Status status = error.status();
      if (status == diffwam::Status::kInfeasible || status == diffwam::Status::kNotConverged ||
          status == diffwam::Status::kNotConvex) {
        report();
      }
      throw;
    }
  });
}

}  // extern "C"
