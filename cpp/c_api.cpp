// The C ABI: argument presence checks, then the C++ core, with every exception turned into a
// status and a thread-local message (the pattern of llama.h / OSQP: flat functions, opaque handles).
#include "diffwam/c_api.h"

#include <cmath>
#include <exception>
#include <algorithm>
#include <array>
#include <new>
#include <sstream>
#include <string>
#include <vector>

#include "diffwam/error.hpp"
#include "diffwam/lifting.hpp"
#include "diffwam/mavlink_setpoint.hpp"
#include "diffwam/pose_history.hpp"
#include "diffwam/reference.hpp"
#include "diffwam/se3.hpp"
#include "diffwam/state_propagation.hpp"
#include "diffwam/transition.hpp"
#include "diffwam/dense_qp.hpp"

struct dwm_pose_history {
  diffwam::PoseHistory history;
};

struct dwm_reference {
  diffwam::Reference reference;
};

struct dwm_lifter {
  diffwam::Lifter lifter;
};

namespace {

thread_local std::string t_last_error;

int fail(int status, const char* message) {
  try {
    t_last_error = message;
  } catch (...) {
    // Out of memory for the message itself: the status still says what happened.
  }
  return status;
}

// Runs body() and maps any exception to a status; body returns nothing on success.
// A count no caller can mean (and whose buffers could not exist): refused before anything is
// read or allocated, rather than failing inside an allocation as an internal error.
constexpr size_t kMaxBatch = size_t{1} << 24;
void require_batch(size_t n, const char* what) {
  if (n > kMaxBatch) {
    throw diffwam::Error(DWM_E_INVALID_SIZE, std::string(what) + " " + std::to_string(n) + " above DWM_MAX_BATCH (2^24)");
  }
}

template <typename Body>
int guarded(const char* function, Body&& body) noexcept {
  try {
    body();
    return DWM_OK;
  } catch (const diffwam::Error& error) {
    return fail(error.status(), (std::string(function) + ": " + error.what()).c_str());
  } catch (const std::bad_alloc&) {
    return fail(DWM_E_INTERNAL, "out of memory");
  } catch (const std::exception& error) {
    return fail(DWM_E_INTERNAL, (std::string(function) + ": internal error: " + error.what()).c_str());
  } catch (...) {
    return fail(DWM_E_INTERNAL, "unknown internal error");
  }
}

void require(const void* pointer, const char* name) {
  if (pointer == nullptr) {
    throw diffwam::Error(DWM_E_NULL_POINTER, std::string(name) + " is NULL");
  }
}

// "No NaN leaves the library": finite inputs of extreme magnitude (coefficients near 1e308, a
// duration of 1e-70 s) can still overflow inside; such a result is refused before it is written.
template <typename Values>
void require_finite_result(const Values& values, const char* what) {
  for (double value : values) {
    if (!std::isfinite(value)) {
      throw diffwam::Error(DWM_E_OVERFLOW, std::string(what) + " overflows float64 (inputs of extreme magnitude)");
    }
  }
}

// One sample as dwm_reference_evaluate returns it: every value finite, or DWM_E_OVERFLOW.
std::array<double, DWM_SAMPLE_SIZE> finite_sample(const dwm_reference& reference, double t_s) {
  std::array<double, DWM_SAMPLE_SIZE> sample;
  reference.reference.evaluate(t_s, sample.data());
  require_finite_result(sample, "the sample");
  return sample;
}

}  // namespace

extern "C" {

const char* dwm_last_error(void) { return t_last_error.c_str(); }

const char* dwm_status_name(int status) {
  switch (status) {
    case DWM_OK: return "DWM_OK";
    case DWM_E_NULL_POINTER: return "DWM_E_NULL_POINTER";
    case DWM_E_INVALID_SIZE: return "DWM_E_INVALID_SIZE";
    case DWM_E_NON_FINITE: return "DWM_E_NON_FINITE";
    case DWM_E_NOT_ROTATION: return "DWM_E_NOT_ROTATION";
    case DWM_E_NOT_INCREASING: return "DWM_E_NOT_INCREASING";
    case DWM_E_OUT_OF_RANGE: return "DWM_E_OUT_OF_RANGE";
    case DWM_E_INVALID_ARGUMENT: return "DWM_E_INVALID_ARGUMENT";
    case DWM_E_EMPTY: return "DWM_E_EMPTY";
    case DWM_E_DISCONTINUOUS: return "DWM_E_DISCONTINUOUS";
    case DWM_E_INFEASIBLE: return "DWM_E_INFEASIBLE";
    case DWM_E_NOT_CONVERGED: return "DWM_E_NOT_CONVERGED";
    case DWM_E_NOT_CONVEX: return "DWM_E_NOT_CONVEX";
    case DWM_E_OVERFLOW: return "DWM_E_OVERFLOW";
    case DWM_E_INTERNAL: return "DWM_E_INTERNAL";
    default: return "unknown status";
  }
}

int dwm_abi_version(void) { return DWM_ABI_VERSION; }

const char* dwm_version(void) { return DIFFWAM_VERSION; }

int dwm_noop(void) { return DWM_OK; }

int dwm_noop3(const double* a, const double* b, double* out) {
  if (a == nullptr || b == nullptr || out == nullptr) {
    return fail(DWM_E_NULL_POINTER, "dwm_noop3: NULL argument");
  }
  return DWM_OK;
}

int dwm_se3_check(const double* T, size_t n, double tolerance) {
  return guarded("dwm_se3_check", [&] {
    require(T, "T");
    if (n == 0 || n > (size_t{1} << 24)) {
      throw diffwam::Error(DWM_E_INVALID_SIZE, "pose count " + std::to_string(n) + " outside [1, 2^24]");
    }
    diffwam::check_poses(T, n, tolerance, "T");
  });
}

int dwm_se3_compose(const double* T_a_b, const double* T_b_c, double* T_a_c) {
  return guarded("dwm_se3_compose", [&] {
    require(T_a_b, "T_a_b");
    require(T_b_c, "T_b_c");
    require(T_a_c, "T_a_c");
    const diffwam::SE3 a_b = diffwam::pose_from_row_major(T_a_b, "T_a_b");
    const diffwam::SE3 b_c = diffwam::pose_from_row_major(T_b_c, "T_b_c");
    (a_b * b_c).to_row_major(T_a_c);
  });
}

int dwm_se3_inverse(const double* T_a_b, double* T_b_a) {
  return guarded("dwm_se3_inverse", [&] {
    require(T_a_b, "T_a_b");
    require(T_b_a, "T_b_a");
    diffwam::pose_from_row_major(T_a_b, "T_a_b").inverse().to_row_major(T_b_a);
  });
}

int dwm_se3_interpolate(const double* T0, const double* T1, double alpha, double* T_out) {
  return guarded("dwm_se3_interpolate", [&] {
    require(T0, "T0");
    require(T1, "T1");
    require(T_out, "T_out");
    const diffwam::SE3 a = diffwam::pose_from_row_major(T0, "T0");
    const diffwam::SE3 b = diffwam::pose_from_row_major(T1, "T1");
    diffwam::interpolate(a, b, alpha).to_row_major(T_out);
  });
}

int dwm_so3_from_quaternion(const double* q_wxyz, double* R) {
  return guarded("dwm_so3_from_quaternion", [&] {
    require(q_wxyz, "q_wxyz");
    require(R, "R");
    for (int i = 0; i < 4; ++i) {
      if (!std::isfinite(q_wxyz[i])) {
        throw diffwam::Error(DWM_E_NON_FINITE, "quaternion has a NaN or Inf component");
      }
    }
    Eigen::Quaterniond q(q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]);
    const double norm = q.norm();
    if (!(norm > 1e-12) || !std::isfinite(norm)) {
      throw diffwam::Error(DWM_E_INVALID_ARGUMENT,
                           "quaternion norm " + std::to_string(norm) + " cannot be normalised");
    }
    q.coeffs() /= norm;
    Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R_out(R);
    R_out = q.toRotationMatrix();
  });
}

int dwm_so3_to_quaternion(const double* R, double* q_wxyz) {
  return guarded("dwm_so3_to_quaternion", [&] {
    require(R, "R");
    require(q_wxyz, "q_wxyz");
    diffwam::check_rotation(R, DWM_ROTATION_TOLERANCE, "R");
    const Eigen::Matrix3d rotation = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R);
    Eigen::Quaterniond q(rotation);
    q.normalize();
    if (q.w() < 0.0) q.coeffs() = -q.coeffs();
    q_wxyz[0] = q.w();
    q_wxyz[1] = q.x();
    q_wxyz[2] = q.y();
    q_wxyz[3] = q.z();
  });
}

int dwm_se3_yaw_ned(const double* T_w_b, double* yaw_rad) {
  return guarded("dwm_se3_yaw_ned", [&] {
    require(T_w_b, "T_w_b");
    require(yaw_rad, "yaw_rad");
    *yaw_rad = diffwam::yaw_ned(diffwam::pose_from_row_major(T_w_b, "T_w_b").R);
  });
}

int dwm_pose_history_create(size_t capacity, double tolerance_s, dwm_pose_history** out) {
  return guarded("dwm_pose_history_create", [&] {
    require(out, "out");
    *out = new dwm_pose_history{diffwam::PoseHistory(capacity, tolerance_s)};
  });
}

void dwm_pose_history_destroy(dwm_pose_history* history) { delete history; }

int dwm_pose_history_push(dwm_pose_history* history, const double* t_s, const double* T_w_b,
                          size_t n) {
  return guarded("dwm_pose_history_push", [&] {
    require_batch(n, "pose count");
    require(history, "history");
    require(t_s, "t_s");
    require(T_w_b, "T_w_b");
    history->history.push(t_s, T_w_b, n);
  });
}

int dwm_pose_history_at(const dwm_pose_history* history, double t_s, double* T_w_b) {
  return guarded("dwm_pose_history_at", [&] {
    require(history, "history");
    require(T_w_b, "T_w_b");
    history->history.at(t_s).to_row_major(T_w_b);
  });
}

int dwm_pose_history_size(const dwm_pose_history* history, size_t* n) {
  return guarded("dwm_pose_history_size", [&] {
    require(history, "history");
    require(n, "n");
    *n = history->history.size();
  });
}

int dwm_pose_history_span(const dwm_pose_history* history, double* t_oldest_s,
                          double* t_newest_s) {
  return guarded("dwm_pose_history_span", [&] {
    require(history, "history");
    require(t_oldest_s, "t_oldest_s");
    require(t_newest_s, "t_newest_s");
    const double oldest = history->history.oldest_s();
    const double newest = history->history.newest_s();
    *t_oldest_s = oldest;
    *t_newest_s = newest;
  });
}

int dwm_pose_history_clear(dwm_pose_history* history) {
  return guarded("dwm_pose_history_clear", [&] {
    require(history, "history");
    history->history.clear();
  });
}

int dwm_lift_proposal(const double* T_w_b_capture, const double* T_b_c, const double* T_cn_ck,
                      size_t n, double* T_w_ck, double* T_w_bk, double* yaw_ned) {
  return guarded("dwm_lift_proposal", [&] {
    require(T_w_b_capture, "T_w_b_capture");
    require(T_b_c, "T_b_c");
    require(T_cn_ck, "T_cn_ck");
    require(T_w_ck, "T_w_ck");
    require(T_w_bk, "T_w_bk");
    require(yaw_ned, "yaw_ned");
    diffwam::lift_proposal(T_w_b_capture, T_b_c, T_cn_ck, n, T_w_ck, T_w_bk, yaw_ned);
  });
}

int dwm_lifter_create(const double* T_b_c, dwm_lifter** out) {
  return guarded("dwm_lifter_create", [&] {
    require(T_b_c, "T_b_c");
    require(out, "out");
    *out = new dwm_lifter{diffwam::Lifter(T_b_c)};
  });
}

void dwm_lifter_destroy(dwm_lifter* lifter) { delete lifter; }

int dwm_lifter_lift(const dwm_lifter* lifter, const double* T_w_b_capture, const double* T_cn_ck, size_t n,
                    double* out) {
  return guarded("dwm_lifter_lift", [&] {
    require(lifter, "lifter");
    require(T_w_b_capture, "T_w_b_capture");
    require(T_cn_ck, "T_cn_ck");
    require(out, "out");
    if (n == 0 || n > diffwam::kMaxProposalPoses) {  // before any pointer arithmetic on out
      throw diffwam::Error(DWM_E_INVALID_SIZE, "proposal has " + std::to_string(n) + " poses; expected 1 to " +
                                                   std::to_string(diffwam::kMaxProposalPoses));
    }
    lifter->lifter.lift(T_w_b_capture, T_cn_ck, n, out, out + 16 * n, out + 32 * n);
  });
}

int dwm_reference_create(const double* knots_s, size_t n_segments, const double* coefficients,
                         dwm_reference** out) {
  return guarded("dwm_reference_create", [&] {
    require(knots_s, "knots_s");
    require(coefficients, "coefficients");
    require(out, "out");
    if (n_segments == 0 || n_segments > (size_t{1} << 20)) {
      throw diffwam::Error(DWM_E_INVALID_SIZE, "segment count " + std::to_string(n_segments) + " outside [1, 2^20]");
    }
    const size_t n_coefficients = n_segments * diffwam::kReferenceAxes * diffwam::kCoefficients;
    *out = new dwm_reference{diffwam::Reference(std::vector<double>(knots_s, knots_s + n_segments + 1),
                                                std::vector<double>(coefficients, coefficients + n_coefficients))};
  });
}

int dwm_reference_create_cubic_spline(const double* t_s, const double* p_ned, const double* yaw_rad,
                                      size_t n, dwm_reference** out) {
  return guarded("dwm_reference_create_cubic_spline", [&] {
    require(t_s, "t_s");
    require(p_ned, "p_ned");
    require(yaw_rad, "yaw_rad");
    require(out, "out");
    if (n > (size_t{1} << 20)) throw diffwam::Error(DWM_E_INVALID_SIZE, "too many spline samples");
    *out = new dwm_reference{diffwam::Reference::cubic_spline(t_s, p_ned, yaw_rad, n)};
  });
}

void dwm_reference_destroy(dwm_reference* reference) { delete reference; }

int dwm_reference_span(const dwm_reference* reference, double* start_s, double* expiry_s) {
  return guarded("dwm_reference_span", [&] {
    require(reference, "reference");
    require(start_s, "start_s");
    require(expiry_s, "expiry_s");
    *start_s = reference->reference.start_s();
    *expiry_s = reference->reference.expiry_s();
  });
}

int dwm_reference_segment_count(const dwm_reference* reference, size_t* n_segments) {
  return guarded("dwm_reference_segment_count", [&] {
    require(reference, "reference");
    require(n_segments, "n_segments");
    *n_segments = reference->reference.segment_count();
  });
}

int dwm_reference_coefficients(const dwm_reference* reference, double* knots_s, size_t knots_length,
                               double* coefficients, size_t coefficients_length) {
  return guarded("dwm_reference_coefficients", [&] {
    require(reference, "reference");
    require(knots_s, "knots_s");
    require(coefficients, "coefficients");
    const auto& knots = reference->reference.knots_s();
    const auto& values = reference->reference.coefficients();
    if (knots_length != knots.size() || coefficients_length != values.size()) {
      throw diffwam::Error(DWM_E_INVALID_SIZE,
                           "buffers of " + std::to_string(knots_length) + " knots and " +
                               std::to_string(coefficients_length) + " coefficients for a reference of " +
                               std::to_string(knots.size()) + " knots and " + std::to_string(values.size()) +
                               " coefficients");
    }
    std::copy(knots.begin(), knots.end(), knots_s);
    std::copy(values.begin(), values.end(), coefficients);
  });
}

int dwm_reference_evaluate(const dwm_reference* reference, double t_s, double* sample) {
  return guarded("dwm_reference_evaluate", [&] {
    require(reference, "reference");
    require(sample, "sample");
    const std::array<double, DWM_SAMPLE_SIZE> local = finite_sample(*reference, t_s);
    std::copy(local.begin(), local.end(), sample);
  });
}

int dwm_reference_evaluate_many(const dwm_reference* reference, const double* t_s, size_t n,
                                double* samples) {
  return guarded("dwm_reference_evaluate_many", [&] {
    require_batch(n, "sample count");
    require(reference, "reference");
    require(t_s, "t_s");
    require(samples, "samples");
    std::vector<double> local(n * DWM_SAMPLE_SIZE);
    reference->reference.evaluate_many(t_s, n, local.data());
    require_finite_result(local, "a sample");
    std::copy(local.begin(), local.end(), samples);
  });
}

int dwm_reference_retime(const dwm_reference* reference, double speed_factor, dwm_reference** out) {
  return guarded("dwm_reference_retime", [&] {
    require(reference, "reference");
    require(out, "out");
    *out = new dwm_reference{reference->reference.retimed(speed_factor)};
  });
}

int dwm_reference_concatenate(const dwm_reference* first, const dwm_reference* second,
                              const dwm_continuity_tolerance* tolerance, dwm_reference** out) {
  return guarded("dwm_reference_concatenate", [&] {
    require(first, "first");
    require(second, "second");
    require(tolerance, "tolerance");
    require(out, "out");
    const double limits[] = {tolerance->position_m, tolerance->velocity_m_s, tolerance->acceleration_m_s2,
                             tolerance->yaw_rad, tolerance->yaw_rate_rad_s};
    for (double limit : limits) {
      if (!(limit >= 0.0)) {  // +inf allowed: that derivative is not checked
        throw diffwam::Error(DWM_E_INVALID_ARGUMENT, "continuity tolerances must be >= 0 (or +inf), not NaN");
      }
    }
    const diffwam::ContinuityTolerance limits_cpp{tolerance->position_m, tolerance->velocity_m_s,
                                                  tolerance->acceleration_m_s2, tolerance->yaw_rad,
                                                  tolerance->yaw_rate_rad_s};
    *out = new dwm_reference{
        diffwam::Reference::concatenate(first->reference, second->reference, limits_cpp)};
  });
}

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

int dwm_reference_shift(const dwm_reference* reference, double dt_s, dwm_reference** out) {
  return guarded("dwm_reference_shift", [&] {
    require(reference, "reference");
    require(out, "out");
    *out = new dwm_reference{reference->reference.shifted(dt_s)};
  });
}

int dwm_reference_slice(const dwm_reference* reference, double from_s, double to_s, dwm_reference** out) {
  return guarded("dwm_reference_slice", [&] {
    require(reference, "reference");
    require(out, "out");
    *out = new dwm_reference{reference->reference.sliced(from_s, to_s)};
  });
}

int dwm_reference_axis_derivatives(const dwm_reference* reference, double t_s, int axis, double* out) {
  return guarded("dwm_reference_axis_derivatives", [&] {
    require(reference, "reference");
    require(out, "out");
    const std::array<double, 4> values = reference->reference.axis_derivatives(t_s, axis);
    require_finite_result(values, "the derivatives");
    std::copy(values.begin(), values.end(), out);
  });
}

int dwm_reference_axis_derivatives_many(const dwm_reference* reference, const double* t_s, size_t n, int axis,
                                        double* out) {
  return guarded("dwm_reference_axis_derivatives_many", [&] {
    require_batch(n, "sample count");
    require(reference, "reference");
    require(t_s, "t_s");
    require(out, "out");
    std::vector<std::array<double, 4>> values(n);
    for (size_t i = 0; i < n; ++i) {
      values[i] = reference->reference.axis_derivatives(t_s[i], axis);
      require_finite_result(values[i], "the derivatives");
    }
    for (size_t i = 0; i < n; ++i) std::copy(values[i].begin(), values[i].end(), out + 4 * i);
  });
}

int dwm_reference_extrema(const dwm_reference* reference, double* peaks, double* down_range_m) {
  return guarded("dwm_reference_extrema", [&] {
    require(reference, "reference");
    require(peaks, "peaks");
    require(down_range_m, "down_range_m");
    const diffwam::ReferenceExtrema extrema = reference->reference.extrema();
    std::array<double, 14> values{};
    for (int m = 0; m < 3; ++m) {
      for (int axis = 0; axis < diffwam::kReferenceAxes; ++axis) values[m * diffwam::kReferenceAxes + axis] = extrema.peak[m][axis];
    }
    values[12] = extrema.min_down_m;
    values[13] = extrema.max_down_m;
    require_finite_result(values, "the extrema");
    std::copy(values.begin(), values.begin() + 12, peaks);
    down_range_m[0] = values[12];
    down_range_m[1] = values[13];
  });
}

namespace {

using RowMajorMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

diffwam::QpSettings qp_settings(const dwm_qp_settings* settings) {
  diffwam::QpSettings out;
  if (settings != nullptr) {
    if (settings->max_iterations < 1 || !(settings->feasibility_tolerance > 0.0 && settings->feasibility_tolerance < 1.0)) {
      throw diffwam::Error(DWM_E_INVALID_ARGUMENT, "QP settings: max_iterations >= 1 and tolerance in (0, 1)");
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
      throw diffwam::Error(DWM_E_INVALID_SIZE, "QP sizes outside 1 <= n <= 4096, m_eq <= 4096, m_in <= 65536");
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
      throw diffwam::Error(static_cast<dwm_status>(solver_status), message.str());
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
      const dwm_status status = error.status();
      if (status == DWM_E_INFEASIBLE || status == DWM_E_NOT_CONVERGED || status == DWM_E_NOT_CONVEX) report();
      throw;
    }
  });
}

}  // extern "C"

namespace {

diffwam::mavlink::FrameIds frame_ids(const dwm_mavlink_ids& ids) {
  const int values[5] = {ids.seq, ids.system_id, ids.component_id, ids.target_system, ids.target_component};
  static const char* const kNames[5] = {"seq", "system_id", "component_id", "target_system", "target_component"};
  for (int i = 0; i < 5; ++i) {
    if (values[i] < 0 || values[i] > 255) {
      throw diffwam::Error(DWM_E_INVALID_ARGUMENT, std::string(kNames[i]) + " = " + std::to_string(values[i]) +
                                                       " outside 0..255");
    }
  }
  return {static_cast<uint8_t>(ids.seq), static_cast<uint8_t>(ids.system_id), static_cast<uint8_t>(ids.component_id),
          static_cast<uint8_t>(ids.target_system), static_cast<uint8_t>(ids.target_component)};
}

// Encodes into a local frame first: the caller's buffers are written only on success.
size_t encode_sample_frame(const double* sample, uint32_t time_boot_ms, const dwm_mavlink_ids* ids,
                           size_t frame_capacity, uint8_t* local_frame) {
  require(ids, "ids");
  if (frame_capacity < DWM_MAVLINK_SETPOINT_FRAME_MAX) {
    throw diffwam::Error(DWM_E_INVALID_SIZE, "frame_capacity " + std::to_string(frame_capacity) +
                                                 " below DWM_MAVLINK_SETPOINT_FRAME_MAX (65)");
  }
  return diffwam::mavlink::encode_set_position_target_local_ned(
      frame_ids(*ids), time_boot_ms, sample + diffwam::kSamplePosition, sample + diffwam::kSampleVelocity,
      sample + diffwam::kSampleAcceleration, sample[diffwam::kSampleYaw], local_frame);
}

}  // namespace

extern "C" {

int dwm_mavlink_setpoint_frame(const double* sample, uint32_t time_boot_ms, const dwm_mavlink_ids* ids,
                               unsigned char* frame, size_t frame_capacity, size_t* frame_length) {
  return guarded("dwm_mavlink_setpoint_frame", [&] {
    require(sample, "sample");
    require(frame, "frame");
    require(frame_length, "frame_length");
    uint8_t local[DWM_MAVLINK_SETPOINT_FRAME_MAX];
    const size_t length = encode_sample_frame(sample, time_boot_ms, ids, frame_capacity, local);
    std::copy(local, local + length, frame);
    *frame_length = length;
  });
}

int dwm_reference_setpoint_frame(const dwm_reference* reference, double t_s, uint32_t time_boot_ms,
                                 const dwm_mavlink_ids* ids, double* sample, unsigned char* frame,
                                 size_t frame_capacity, size_t* frame_length) {
  return guarded("dwm_reference_setpoint_frame", [&] {
    require(reference, "reference");
    require(sample, "sample");
    require(frame, "frame");
    require(frame_length, "frame_length");
    const std::array<double, DWM_SAMPLE_SIZE> local_sample = finite_sample(*reference, t_s);
    uint8_t local[DWM_MAVLINK_SETPOINT_FRAME_MAX];
    const size_t length = encode_sample_frame(local_sample.data(), time_boot_ms, ids, frame_capacity, local);
    std::copy(local_sample.begin(), local_sample.end(), sample);
    std::copy(local, local + length, frame);
    *frame_length = length;
  });
}

}  // extern "C"
