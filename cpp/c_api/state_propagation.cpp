// The C ABI of state propagation Phi (eq:prospective_state).
#include "c_api/abi.hpp"

#include "diffwam/state_propagation.hpp"

using namespace diffwam::abi;  // NOLINT: the ABI layer's own helpers

extern "C" {

int dwm_tracking_model_second_order(const double* omega_rad_s, const double* zeta,
                                    const double* accel_lag_s, const double* jerk_noise_psd,
                                    dwm_tracking_model* out) {
  return guarded("dwm_tracking_model_second_order", [&] {
    require(omega_rad_s, "omega_rad_s");
    require(zeta, "zeta");
    require(accel_lag_s, "accel_lag_s");
    require(jerk_noise_psd, "jerk_noise_psd");
    require(out, "out");
    auto three = [](const double* v) { return std::array<double, 3>{v[0], v[1], v[2]}; };
    const diffwam::TrackingModel model = diffwam::TrackingModel::second_order(
        three(omega_rad_s), three(zeta), three(accel_lag_s), three(jerk_noise_psd));
    for (int axis = 0; axis < 3; ++axis) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> A(out->error_dynamics[axis]);
      A = model.error_dynamics[axis];
      out->jerk_noise_psd[axis] = model.jerk_noise_psd[axis];
    }
  });
}

int dwm_propagate_state(const dwm_reference* committed, const dwm_tracking_model* model, double t_s,
                        const double* s, const double* P, double horizon_s, double* s_out,
                        double* P_out) {
  return guarded("dwm_propagate_state", [&] {
    require(committed, "committed");
    require(model, "model");
    require(s, "s");
    require(P, "P");
    require(s_out, "s_out");
    require(P_out, "P_out");
    diffwam::TrackingModel cpp_model;
    for (int axis = 0; axis < 3; ++axis) {
      cpp_model.error_dynamics[axis] =
          Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(model->error_dynamics[axis]);
      cpp_model.jerk_noise_psd[axis] = model->jerk_noise_psd[axis];
    }
    const diffwam::PropagatedState out = diffwam::propagate_state(
        committed->reference, cpp_model, t_s, Eigen::Map<const diffwam::State>(s),
        Eigen::Map<const Eigen::Matrix<double, 9, 9, Eigen::RowMajor>>(P), horizon_s);
    Eigen::Map<diffwam::State> s_result(s_out);
    Eigen::Map<Eigen::Matrix<double, 9, 9, Eigen::RowMajor>> P_result(P_out);
    s_result = out.s;
    P_result = out.P;
  });
}

}  // extern "C"
