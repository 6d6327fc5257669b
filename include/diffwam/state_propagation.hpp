// The state propagation Phi of the paper's eq:prospective_state: the vehicle's state at the
// scheduled handoff t_h, predicted from the latest estimate s(t_s) while it tracks the committed
// reference tau^- (sec:handoff, "Scheduled-state prediction").
#pragma once

#include <array>

#include <Eigen/Core>

#include "diffwam/reference.hpp"

namespace diffwam {

// State s = (p, v, a) in world NED, laid out p_n p_e p_d v_n v_e v_d a_n a_e a_d (m, m/s, m/s^2),
// with a 9x9 covariance in the same order.
constexpr int kStateSize = 9;
using State = Eigen::Matrix<double, kStateSize, 1>;
using StateCovariance = Eigen::Matrix<double, kStateSize, kStateSize>;

// Per-axis closed-loop tracking-error dynamics: e = (p - p_ref, v - v_ref, a - a_ref) obeys
// de/dt = A e + (0, 0, w) with w white jerk noise of power spectral density q (m^2/s^5).
struct TrackingModel {
  std::array<Eigen::Matrix3d, 3> error_dynamics;  // A per axis: north, east, down
  std::array<double, 3> jerk_noise_psd;

  // The default family: a second-order position loop of natural frequency omega (rad/s) and
  // damping zeta whose commanded acceleration error -omega^2 e_p - 2 zeta omega e_v the vehicle
  // reaches with a first-order lag tau (s):  de_a/dt = (-omega^2 e_p - 2 zeta omega e_v - e_a) / tau.
  // As tau -> 0 this is the plain second-order model; tau > 0 lets s(t_s) carry its own
  // acceleration, so Phi at zero horizon returns s itself.
  static TrackingModel second_order(const std::array<double, 3>& omega_rad_s,
                                    const std::array<double, 3>& zeta,
                                    const std::array<double, 3>& accel_lag_s,
                                    const std::array<double, 3>& jerk_noise_psd);
  void validate() const;  // throws unless every entry is finite and q >= 0
};

struct PropagatedState {
  State s;
  StateCovariance P;
};

// Phi(s(t_s), tau^-, horizon) = tau^-(t_s + horizon) + the tracking error at t_s propagated by the
// model for `horizon` in closed form (matrix exponential), and P propagated with the model's
// process noise (Van Loan's method on a short step, then doubling, which stays accurate for stiff
// models over long horizons). t_s and t_s + horizon must lie in the reference; horizon >= 0.
PropagatedState propagate_state(const Reference& committed, const TrackingModel& model, double t_s,
                                const State& s, const StateCovariance& P, double horizon_s);

}  // namespace diffwam
