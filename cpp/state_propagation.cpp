#include "diffwam/state_propagation.hpp"

#include <cmath>
#include <sstream>
#include <string>

#include <unsupported/Eigen/MatrixFunctions>

#include "diffwam/error.hpp"

namespace diffwam {
namespace {

using Matrix6d = Eigen::Matrix<double, 6, 6>;

// The committed reference's (p, v, a) at t_s as a State.
State reference_state(const Reference& reference, double t_s) {
  double sample[kSampleSize];
  reference.evaluate(t_s, sample);
  return Eigen::Map<const State>(sample);  // p, v, a are the sample's first nine entries
}

void check_finite(const double* values, int count, const char* what) {
  for (int i = 0; i < count; ++i) {
    if (!std::isfinite(values[i])) {
      throw Error(Status::kNonFinite, std::string(what) + ": element " + std::to_string(i) + " is not finite");
    }
  }
}

struct TransitionAndNoise {
  Eigen::Matrix3d Phi;  // expm(A h)
  Eigen::Matrix3d Q;    // integral_0^h expm(A u) W expm(A u)^T du, W = q e3 e3^T
};

// Van Loan's method on a step short enough to be well conditioned (expm of [[-A, W], [0, A^T]]
// holds expm(-A h), which overflows the cancellation for a stiff A over a long h), then doubled:
// Phi_2h = Phi_h^2, Q_2h = Phi_h Q_h Phi_h^T + Q_h.
TransitionAndNoise transition_and_noise(const Eigen::Matrix3d& A, double q, double horizon_s) {
  const double norm_h = A.cwiseAbs().rowwise().sum().maxCoeff() * horizon_s;
  int doublings = 0;
  while (norm_h > 0.5 * std::ldexp(1.0, doublings) && doublings < 60) ++doublings;
  const double step_s = std::ldexp(horizon_s, -doublings);
  Matrix6d M = Matrix6d::Zero();
  M.topLeftCorner<3, 3>() = -A * step_s;
  M(2, 5) = q * step_s;
  M.bottomRightCorner<3, 3>() = A.transpose() * step_s;
  const Matrix6d C = M.exp();
  TransitionAndNoise out;
  out.Phi = C.bottomRightCorner<3, 3>().transpose();
  out.Q = out.Phi * C.topRightCorner<3, 3>();
  for (int i = 0; i < doublings; ++i) {
    out.Q = out.Phi * out.Q * out.Phi.transpose() + out.Q;
    out.Phi = out.Phi * out.Phi;
  }
  out.Q = 0.5 * (out.Q + out.Q.transpose());  // symmetric up to rounding; make it exactly so
  return out;
}

}  // namespace

TrackingModel TrackingModel::second_order(const std::array<double, 3>& omega_rad_s,
                                          const std::array<double, 3>& zeta,
                                          const std::array<double, 3>& accel_lag_s,
                                          const std::array<double, 3>& jerk_noise_psd) {
  TrackingModel model;
  for (int axis = 0; axis < 3; ++axis) {
    const double omega = omega_rad_s[axis], damping = zeta[axis], lag = accel_lag_s[axis];
    if (!(std::isfinite(omega) && omega > 0.0 && std::isfinite(damping) && damping > 0.0 &&
          std::isfinite(lag) && lag > 0.0)) {
      std::ostringstream message;
      message << "tracking model axis " << axis << ": omega " << omega << " rad/s, zeta " << damping
              << " and acceleration lag " << lag << " s must all be finite and > 0";
      throw Error(Status::kInvalidArgument, message.str());
    }
    model.error_dynamics[axis] << 0.0, 1.0, 0.0,
                                  0.0, 0.0, 1.0,
                                  -omega * omega / lag, -2.0 * damping * omega / lag, -1.0 / lag;
  }
  model.jerk_noise_psd = jerk_noise_psd;
  model.validate();
  return model;
}

void TrackingModel::validate() const {
  for (int axis = 0; axis < 3; ++axis) {
    check_finite(error_dynamics[axis].data(), 9, "tracking model error dynamics");
    if (!(std::isfinite(jerk_noise_psd[axis]) && jerk_noise_psd[axis] >= 0.0)) {
      std::ostringstream message;
      message << "tracking model axis " << axis << ": jerk noise PSD " << jerk_noise_psd[axis]
              << " must be finite and >= 0";
      throw Error(Status::kInvalidArgument, message.str());
    }
  }
}

PropagatedState propagate_state(const Reference& committed, const TrackingModel& model, double t_s,
                                const State& s, const StateCovariance& P, double horizon_s) {
  model.validate();
  check_finite(s.data(), kStateSize, "state s(t_s)");
  check_finite(P.data(), kStateSize * kStateSize, "state covariance");
  const double asymmetry = (P - P.transpose()).cwiseAbs().maxCoeff();
  if (asymmetry > 1e-9 * std::max(1.0, P.cwiseAbs().maxCoeff())) {
    throw Error(Status::kInvalidArgument,
                "state covariance is not symmetric (max |P - P^T| = " + std::to_string(asymmetry) + ")");
  }
  if (!(std::isfinite(horizon_s) && horizon_s >= 0.0)) {
    std::ostringstream message;
    message << "propagation horizon " << horizon_s << " s must be finite and >= 0";
    throw Error(Status::kInvalidArgument, message.str());
  }
  const State error_at_estimate = s - reference_state(committed, t_s);
  const State reference_at_handoff = reference_state(committed, t_s + horizon_s);

  Eigen::Matrix<double, kStateSize, kStateSize> transition = Eigen::Matrix<double, 9, 9>::Zero();
  StateCovariance process_noise = StateCovariance::Zero();
  for (int axis = 0; axis < 3; ++axis) {
    const TransitionAndNoise step = transition_and_noise(model.error_dynamics[axis], model.jerk_noise_psd[axis], horizon_s);
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        transition(3 * i + axis, 3 * j + axis) = step.Phi(i, j);
        process_noise(3 * i + axis, 3 * j + axis) = step.Q(i, j);
      }
    }
  }
  PropagatedState out;
  out.s = reference_at_handoff + transition * error_at_estimate;
  out.P = transition * P * transition.transpose() + process_noise;
  out.P = 0.5 * (out.P + out.P.transpose());
  if (!out.s.allFinite() || !out.P.allFinite()) {  // an unstable model over a long horizon overflows
    std::ostringstream message;
    message << "state propagation over " << horizon_s << " s overflowed (is the tracking model unstable?)";
    throw Error(Status::kOverflow, message.str());
  }
  return out;
}

}  // namespace diffwam
