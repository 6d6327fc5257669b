// Reference trajectories: piecewise polynomials in absolute time on the executor's clock for
// north, east, down (m, world NED) and unwrapped yaw (rad). The downstream half of the paper's
// sec:formulation ("temporal interpolation and executable trajectory construction belong to the
// downstream execution system").
#pragma once

#include <array>
#include <cstddef>
#include <vector>

namespace diffwam {

// Axes of a reference: north, east, down, yaw (unwrapped, so it is continuous across +-pi).
constexpr int kReferenceAxes = 4;
constexpr int kMaxDegree = 7;  // enough for minimum-snap transitions
constexpr int kCoefficients = kMaxDegree + 1;
// Layout of one evaluated sample (also the C ABI's): p(3) v(3) a(3) j(3) yaw yaw_rate.
constexpr int kSamplePosition = 0;
constexpr int kSampleVelocity = 3;
constexpr int kSampleAcceleration = 6;
constexpr int kSampleJerk = 9;
constexpr int kSampleYaw = 12;
constexpr int kSampleYawRate = 13;
constexpr int kSampleSize = 14;

// Largest jumps a join may have and still count as continuous.
struct ContinuityTolerance {
  double position_m = 1e-6;
  double velocity_m_s = 1e-6;
  double acceleration_m_s2 = 1e-6;
  double yaw_rad = 1e-6;
  double yaw_rate_rad_s = 1e-6;
};

// Exact extremes of a reference over its span: the largest |first|, |second| and |third|
// derivative per axis (north, east, down in m/s, m/s^2, m/s^3; yaw in rad/s, rad/s^2, rad/s^3)
// and the range of NED down (m). Found on each polynomial piece at its ends and at the real roots
// of the next derivative, so a peak between samples (a cubic spline's acceleration peaks at its
// knots) is never missed.
struct ReferenceExtrema {
  std::array<std::array<double, kReferenceAxes>, 3> peak{};  // [derivative - 1][axis]
  double min_down_m = 0.0;
  double max_down_m = 0.0;
};

class Reference {
 public:
  // Segment i covers [knots_s[i], knots_s[i+1]]; its polynomial for axis x is
  // sum_d coefficients[(i * kReferenceAxes + x) * kCoefficients + d] * (t - knots_s[i])^d.
  // Knots strictly increasing and finite, coefficients finite.
  Reference(std::vector<double> knots_s, std::vector<double> coefficients);

  // C2 cubic spline through (t_s[k], p_ned[k], yaw[k]), k < n, with not-a-knot end conditions
  // (a straight line for n = 2, a parabola for n = 3); yaw is unwrapped first.
  static Reference cubic_spline(const double* t_s, const double* p_ned, const double* yaw_rad,
                                std::size_t n);

  double start_s() const { return knots_s_.front(); }
  double expiry_s() const { return knots_s_.back(); }
  std::size_t segment_count() const { return knots_s_.size() - 1; }
  const std::vector<double>& knots_s() const { return knots_s_; }
  const std::vector<double>& coefficients() const { return coefficients_; }

  // One sample (kSampleSize values) at t_s in [start, expiry]; yaw wrapped to (-pi, pi].
  void evaluate(double t_s, double* sample) const;
  // Value (yaw unwrapped) and first three derivatives of one axis at t_s in [start, expiry].
  std::array<double, 4> axis_derivatives(double t_s, int axis) const;
  // Exact extremes over the whole span (see ReferenceExtrema).
  ReferenceExtrema extrema() const;
  // n samples; every time is checked before any sample is written.
  void evaluate_many(const double* t_s, std::size_t n, double* samples) const;

  // The same path flown speed_factor times faster, starting at the same time: t' = start +
  // (t - start) / speed_factor; velocities scale by the factor, accelerations by its square.
  Reference retimed(double speed_factor) const;

  // `first` then `second`: second must start where first expires (within 1e-9 s) and join it
  // without a jump beyond `tolerance` in position, velocity, acceleration, yaw (modulo 2 pi,
  // second's yaw is shifted by whole turns to match) or yaw rate. A jump throws
  // Error(Status::kDiscontinuous) naming the derivative and its size.
  static Reference concatenate(const Reference& first, const Reference& second,
                               const ContinuityTolerance& tolerance);

  // The same motion dt_s later (knots shifted; polynomials unchanged in local time).
  Reference shifted(double dt_s) const;
  // The part on [from_s, to_s] (inside the span, from < to): a reference of its own.
  Reference sliced(double from_s, double to_s) const;

 private:
  std::size_t segment_at(double t_s) const;
  void evaluate_in_segment(std::size_t segment, double t_s, double* sample) const;

  std::vector<double> knots_s_;
  std::vector<double> coefficients_;
};

// Wraps an angle to (-pi, pi].
double wrap_angle(double angle_rad);

}  // namespace diffwam
