// The C ABI of references: construction, evaluation, joins, retiming, shifts, slices, extrema.
#include "c_api/abi.hpp"

#include <algorithm>
#include <vector>

#include "diffwam/reference.hpp"

using namespace diffwam::abi;  // NOLINT: the ABI layer's own helpers

extern "C" {

int dwm_reference_create(const double* knots_s, size_t n_segments, const double* coefficients,
                         dwm_reference** out) {
  return guarded("dwm_reference_create", [&] {
    require(knots_s, "knots_s");
    require(coefficients, "coefficients");
    require(out, "out");
    if (n_segments == 0 || n_segments > (size_t{1} << 20)) {
      throw diffwam::Error(diffwam::Status::kInvalidSize, "segment count " + std::to_string(n_segments) + " outside [1, 2^20]");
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
    if (n > (size_t{1} << 20)) throw diffwam::Error(diffwam::Status::kInvalidSize, "too many spline samples");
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
      throw diffwam::Error(diffwam::Status::kInvalidSize,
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
        throw diffwam::Error(diffwam::Status::kInvalidArgument, "continuity tolerances must be >= 0 (or +inf), not NaN");
      }
    }
    const diffwam::ContinuityTolerance limits_cpp{tolerance->position_m, tolerance->velocity_m_s,
                                                  tolerance->acceleration_m_s2, tolerance->yaw_rad,
                                                  tolerance->yaw_rate_rad_s};
    *out = new dwm_reference{
        diffwam::Reference::concatenate(first->reference, second->reference, limits_cpp)};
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

}  // extern "C"
