#include "diffwam/reference.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "diffwam/error.hpp"

namespace diffwam {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kJoinTimeTolerance_s = 1e-9;

std::size_t coefficient_index(std::size_t segment, int axis, int power) {
  return (segment * kReferenceAxes + static_cast<std::size_t>(axis)) * kCoefficients +
         static_cast<std::size_t>(power);
}

void check_knots(const double* t_s, std::size_t n, const char* what) {
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(t_s[i])) {
      std::ostringstream message;
      message << what << ": time " << i << " is " << t_s[i];
      throw Error(Status::kNonFinite, message.str());
    }
    if (i > 0 && !(t_s[i] > t_s[i - 1])) {
      std::ostringstream message;
      message.precision(17);
      message << what << ": times must be strictly increasing, but t[" << i << "] = " << t_s[i]
              << " s <= t[" << i - 1 << "] = " << t_s[i - 1] << " s";
      throw Error(Status::kNotIncreasing, message.str());
    }
  }
}

// Solves the tridiagonal system lower[i] x[i-1] + diagonal[i] x[i] + upper[i] x[i+1] = rhs[i]
// for kReferenceAxes right-hand sides at once, by Gaussian elimination with partial pivoting
// (LAPACK dgtsv's method: not-a-knot end rows are not diagonally dominant, so Thomas' algorithm
// without pivoting is not safe). rhs is n x kReferenceAxes, row-major, and becomes the solution.
void solve_tridiagonal(std::vector<double> lower, std::vector<double> diagonal,
                       std::vector<double> upper, std::vector<double>& rhs) {
  const std::size_t n = diagonal.size();
  constexpr int m = kReferenceAxes;
  std::vector<double> upper2(n, 0.0);  // the second superdiagonal that pivoting fills in
  auto row = [&](std::size_t i) { return rhs.data() + i * m; };
  for (std::size_t i = 0; i + 1 < n; ++i) {
    if (std::abs(diagonal[i]) >= std::abs(lower[i + 1])) {
      const double factor = lower[i + 1] / diagonal[i];
      diagonal[i + 1] -= factor * upper[i];
      for (int k = 0; k < m; ++k) row(i + 1)[k] -= factor * row(i)[k];
    } else {  // swap rows i and i + 1
      const double factor = diagonal[i] / lower[i + 1];
      diagonal[i] = lower[i + 1];
      const double old_diagonal = diagonal[i + 1];
      diagonal[i + 1] = upper[i] - factor * old_diagonal;
      if (i + 2 < n) {
        upper2[i] = upper[i + 1];
        upper[i + 1] = -factor * upper2[i];
      }
      upper[i] = old_diagonal;
      for (int k = 0; k < m; ++k) {
        const double next = row(i)[k] - factor * row(i + 1)[k];
        row(i)[k] = row(i + 1)[k];
        row(i + 1)[k] = next;
      }
    }
  }
  for (std::size_t i = n; i-- > 0;) {
    if (diagonal[i] == 0.0) throw Error(Status::kInvalidArgument, "times too unevenly spaced for a spline (its system is singular)");
    for (int k = 0; k < m; ++k) {
      double value = row(i)[k];
      if (i + 1 < n) value -= upper[i] * row(i + 1)[k];
      if (i + 2 < n) value -= upper2[i] * row(i + 2)[k];
      row(i)[k] = value / diagonal[i];
    }
  }
}

// Re-expands a polynomial (kCoefficients ascending coefficients, in place) about a point `shift`
// later: afterwards c holds the coefficients of p(x + shift) in x (a Taylor shift).
void taylor_shift(double* c, double shift) {
  for (int i = 0; i < kCoefficients; ++i) {
    for (int j = kCoefficients - 2; j >= i; --j) c[j] += shift * c[j + 1];
  }
}

// Horner's scheme carrying the first three derivatives along: value, P', P'', P''' at x.
std::array<double, 4> polynomial_derivatives(const double* c, double x) {
  double value = c[kMaxDegree], d1 = 0.0, d2 = 0.0, d3 = 0.0;  // d2 = P''/2, d3 = P'''/6 in the loop
  for (int power = kMaxDegree - 1; power >= 0; --power) {
    d3 = d3 * x + d2;
    d2 = d2 * x + d1;
    d1 = d1 * x + value;
    value = value * x + c[power];
  }
  return {value, d1, 2.0 * d2, 6.0 * d3};
}

double polynomial_value(const double* c, double x) {
  double value = 0.0;
  for (int power = kMaxDegree; power >= 0; --power) value = value * x + c[power];
  return value;
}

// Value of the polynomial sum_d c[d] x^d of degree `degree`.
double horner(const double* c, int degree, double x) {
  double value = c[degree];
  for (int d = degree - 1; d >= 0; --d) value = value * x + c[d];
  return value;
}

// The real roots in [lo, hi] of sum_d c[d] x^d (degree <= kMaxDegree), ascending: the roots of the
// derivative split [lo, hi] into monotone pieces, each holding at most one root, found by
// bisection to the last bit. Robust for the low degrees here; no companion matrix needed.
std::vector<double> real_roots(const double* c, int degree, double lo, double hi) {
  while (degree > 0 && c[degree] == 0.0) --degree;
  std::vector<double> roots;
  if (degree <= 0) return roots;
  if (degree == 1) {
    const double x = -c[0] / c[1];
    if (x >= lo && x <= hi) roots.push_back(x);
    return roots;
  }
  std::array<double, kCoefficients> derivative{};
  for (int d = 1; d <= degree; ++d) derivative[d - 1] = d * c[d];
  std::vector<double> points{lo};
  for (double x : real_roots(derivative.data(), degree - 1, lo, hi)) points.push_back(x);
  points.push_back(hi);
  for (std::size_t i = 0; i + 1 < points.size(); ++i) {
    double a = points[i], b = points[i + 1];
    double fa = horner(c, degree, a), fb = horner(c, degree, b);
    if (fa == 0.0) {
      if (roots.empty() || roots.back() != a) roots.push_back(a);
      continue;
    }
    if (fa * fb > 0.0) continue;
    for (int iteration = 0; iteration < 200 && b - a > 0.0; ++iteration) {
      const double m = 0.5 * (a + b);
      if (m <= a || m >= b) break;
      const double fm = horner(c, degree, m);
      if ((fm < 0.0) == (fa < 0.0)) {
        a = m;
        fa = fm;
      } else {
        b = m;
      }
    }
    roots.push_back(fb == 0.0 ? b : 0.5 * (a + b));
  }
  return roots;
}

}  // namespace

ReferenceExtrema Reference::extrema() const {
  ReferenceExtrema out;
  out.min_down_m = std::numeric_limits<double>::infinity();
  out.max_down_m = -std::numeric_limits<double>::infinity();
  for (std::size_t segment = 0; segment < segment_count(); ++segment) {
    const double length = knots_s_[segment + 1] - knots_s_[segment];
    for (int axis = 0; axis < kReferenceAxes; ++axis) {
      // derivatives[m]: coefficients of the m-th derivative (m = 0..4) of this piece.
      std::array<std::array<double, kCoefficients>, 5> derivatives{};
      for (int d = 0; d < kCoefficients; ++d) derivatives[0][d] = coefficients_[coefficient_index(segment, axis, d)];
      for (int m = 1; m < 5; ++m) {
        for (int d = 0; d + m < kCoefficients; ++d) derivatives[m][d] = (d + 1) * derivatives[m - 1][d + 1];
      }
      const int first = axis == 2 ? 0 : 1;  // down's own range is needed for the floor
      for (int m = first; m <= 3; ++m) {
        std::vector<double> at = real_roots(derivatives[m + 1].data(), kMaxDegree - m - 1, 0.0, length);
        at.push_back(0.0);
        at.push_back(length);
        for (double x : at) {
          const double value = horner(derivatives[m].data(), kMaxDegree - m, x);
          if (m == 0) {
            out.min_down_m = std::min(out.min_down_m, value);
            out.max_down_m = std::max(out.max_down_m, value);
          } else {
            out.peak[m - 1][axis] = std::max(out.peak[m - 1][axis], std::abs(value));
          }
        }
      }
    }
  }
  return out;
}

double wrap_angle(double angle_rad) {
  double wrapped = std::remainder(angle_rad, 2.0 * kPi);  // in [-pi, pi]
  if (wrapped <= -kPi) wrapped += 2.0 * kPi;
  return wrapped;
}

Reference::Reference(std::vector<double> knots_s, std::vector<double> coefficients)
    : knots_s_(std::move(knots_s)), coefficients_(std::move(coefficients)) {
  if (knots_s_.size() < 2) {
    throw Error(Status::kInvalidSize, "a reference needs at least 2 knots (1 segment), got " +
                                        std::to_string(knots_s_.size()));
  }
  const std::size_t expected = segment_count() * kReferenceAxes * kCoefficients;
  if (coefficients_.size() != expected) {
    throw Error(Status::kInvalidSize, "a reference of " + std::to_string(segment_count()) +
                                        " segments needs " + std::to_string(expected) +
                                        " coefficients, got " + std::to_string(coefficients_.size()));
  }
  check_knots(knots_s_.data(), knots_s_.size(), "reference knots");
  for (std::size_t i = 0; i < coefficients_.size(); ++i) {
    if (!std::isfinite(coefficients_[i])) {
      throw Error(Status::kNonFinite, "reference coefficient " + std::to_string(i) + " is not finite");
    }
  }
}

Reference Reference::cubic_spline(const double* t_s, const double* p_ned, const double* yaw_rad,
                                  std::size_t n) {
  if (n < 2) throw Error(Status::kInvalidSize, "a spline needs at least 2 samples, got " + std::to_string(n));
  check_knots(t_s, n, "spline sample times");
  // Values per sample and axis; yaw unwrapped so that a turn through +-pi is a short turn.
  std::vector<double> y(n * kReferenceAxes);
  for (std::size_t k = 0; k < n; ++k) {
    for (int axis = 0; axis < 3; ++axis) y[k * kReferenceAxes + axis] = p_ned[3 * k + axis];
    y[k * kReferenceAxes + 3] =
        k == 0 ? yaw_rad[0] : y[(k - 1) * kReferenceAxes + 3] + wrap_angle(yaw_rad[k] - yaw_rad[k - 1]);
  }
  for (std::size_t i = 0; i < y.size(); ++i) {
    if (!std::isfinite(y[i])) {
      throw Error(Status::kNonFinite, "spline sample " + std::to_string(i / kReferenceAxes) +
                                        " has a NaN or Inf position or yaw");
    }
  }
  const std::size_t segments = n - 1;
  std::vector<double> dx(segments), secant(segments * kReferenceAxes);
  for (std::size_t i = 0; i < segments; ++i) {
    dx[i] = t_s[i + 1] - t_s[i];
    for (int a = 0; a < kReferenceAxes; ++a) {
      secant[i * kReferenceAxes + a] = (y[(i + 1) * kReferenceAxes + a] - y[i * kReferenceAxes + a]) / dx[i];
    }
  }

  // Slopes s_k (first derivatives at the samples), as scipy's CubicSpline(bc_type="not-a-knot").
  std::vector<double> slope(n * kReferenceAxes);
  if (n == 2) {
    for (int a = 0; a < kReferenceAxes; ++a) slope[a] = slope[kReferenceAxes + a] = secant[a];
  } else if (n == 3) {
    // Not-a-knot with three samples: the one parabola through them.
    for (int a = 0; a < kReferenceAxes; ++a) {
      const double curvature = (secant[kReferenceAxes + a] - secant[a]) / (dx[0] + dx[1]);
      slope[a] = secant[a] - curvature * dx[0];
      slope[kReferenceAxes + a] = secant[a] + curvature * dx[0];
      slope[2 * kReferenceAxes + a] = secant[kReferenceAxes + a] + curvature * dx[1];
    }
  } else {
    std::vector<double> lower(n, 0.0), diagonal(n), upper(n, 0.0);
    for (std::size_t i = 1; i + 1 < n; ++i) {  // C2 at interior samples
      lower[i] = dx[i];
      diagonal[i] = 2.0 * (dx[i - 1] + dx[i]);
      upper[i] = dx[i - 1];
      for (int a = 0; a < kReferenceAxes; ++a) {
        slope[i * kReferenceAxes + a] =
            3.0 * (dx[i] * secant[(i - 1) * kReferenceAxes + a] + dx[i - 1] * secant[i * kReferenceAxes + a]);
      }
    }
    // Not-a-knot: the third derivative is continuous at the second and the penultimate sample.
    const double d0 = t_s[2] - t_s[0];
    diagonal[0] = dx[1];
    upper[0] = d0;
    const double dn = t_s[n - 1] - t_s[n - 3];
    diagonal[n - 1] = dx[n - 3];
    lower[n - 1] = dn;
    for (int a = 0; a < kReferenceAxes; ++a) {
      slope[a] = ((dx[0] + 2.0 * d0) * dx[1] * secant[a] + dx[0] * dx[0] * secant[kReferenceAxes + a]) / d0;
      slope[(n - 1) * kReferenceAxes + a] =
          (dx[n - 2] * dx[n - 2] * secant[(n - 3) * kReferenceAxes + a] +
           (2.0 * dn + dx[n - 2]) * dx[n - 3] * secant[(n - 2) * kReferenceAxes + a]) / dn;
    }
    solve_tridiagonal(std::move(lower), std::move(diagonal), std::move(upper), slope);
  }

  // Cubic Hermite segments from values and slopes.
  std::vector<double> coefficients(segments * kReferenceAxes * kCoefficients, 0.0);
  for (std::size_t i = 0; i < segments; ++i) {
    for (int a = 0; a < kReferenceAxes; ++a) {
      const double s0 = slope[i * kReferenceAxes + a];
      const double s1 = slope[(i + 1) * kReferenceAxes + a];
      const double m = secant[i * kReferenceAxes + a];
      coefficients[coefficient_index(i, a, 0)] = y[i * kReferenceAxes + a];
      coefficients[coefficient_index(i, a, 1)] = s0;
      coefficients[coefficient_index(i, a, 2)] = (3.0 * m - 2.0 * s0 - s1) / dx[i];
      coefficients[coefficient_index(i, a, 3)] = (s0 + s1 - 2.0 * m) / (dx[i] * dx[i]);
    }
  }
  return Reference(std::vector<double>(t_s, t_s + n), std::move(coefficients));
}

std::size_t Reference::segment_at(double t_s) const {
  if (!(t_s >= start_s() && t_s <= expiry_s())) {
    std::ostringstream message;
    message.precision(17);
    if (std::isnan(t_s)) {
      throw Error(Status::kNonFinite, "reference evaluated at NaN");
    }
    message << "time " << t_s << " s is outside the reference [" << start_s() << ", " << expiry_s()
            << "] s";
    throw Error(Status::kOutOfRange, message.str());
  }
  const auto after = std::upper_bound(knots_s_.begin(), knots_s_.end(), t_s);
  const std::size_t segment = static_cast<std::size_t>(after - knots_s_.begin());
  return std::min(segment, segment_count()) - 1;  // t == expiry belongs to the last segment
}

void Reference::evaluate_in_segment(std::size_t segment, double t_s, double* sample) const {
  const double x = t_s - knots_s_[segment];
  for (int axis = 0; axis < kReferenceAxes; ++axis) {
    const std::array<double, 4> d =
        polynomial_derivatives(coefficients_.data() + coefficient_index(segment, axis, 0), x);
    if (axis < 3) {
      sample[kSamplePosition + axis] = d[0];
      sample[kSampleVelocity + axis] = d[1];
      sample[kSampleAcceleration + axis] = d[2];
      sample[kSampleJerk + axis] = d[3];
    } else {
      sample[kSampleYaw] = wrap_angle(d[0]);
      sample[kSampleYawRate] = d[1];
    }
  }
}

void Reference::evaluate(double t_s, double* sample) const {
  evaluate_in_segment(segment_at(t_s), t_s, sample);
}

void Reference::evaluate_many(const double* t_s, std::size_t n, double* samples) const {
  std::vector<std::size_t> segments(n);  // found once, while checking every time first
  for (std::size_t i = 0; i < n; ++i) {
    try {
      segments[i] = segment_at(t_s[i]);
    } catch (const Error& error) {
      throw Error(error.status(), std::string(error.what()) + " (time index " + std::to_string(i) + ")");
    }
  }
  for (std::size_t i = 0; i < n; ++i) {
    evaluate_in_segment(segments[i], t_s[i], samples + i * kSampleSize);
  }
}

std::array<double, 4> Reference::axis_derivatives(double t_s, int axis) const {
  if (axis < 0 || axis >= kReferenceAxes) throw Error(Status::kInvalidArgument, "axis must be 0..3");
  const std::size_t segment = segment_at(t_s);
  return polynomial_derivatives(coefficients_.data() + coefficient_index(segment, axis, 0), t_s - knots_s_[segment]);
}

Reference Reference::shifted(double dt_s) const {
  if (!std::isfinite(dt_s)) throw Error(Status::kNonFinite, "time shift is not finite");
  std::vector<double> knots = knots_s_;
  for (double& knot : knots) knot += dt_s;
  return Reference(std::move(knots), coefficients_);
}

Reference Reference::sliced(double from_s, double to_s) const {
  if (!std::isfinite(from_s) || !std::isfinite(to_s)) throw Error(Status::kNonFinite, "slice bounds are not finite");
  if (!(from_s < to_s)) {
    std::ostringstream message;
    message << "slice [" << from_s << ", " << to_s << "] s is empty";
    throw Error(Status::kInvalidArgument, message.str());
  }
  const std::size_t first = segment_at(from_s);
  std::size_t last = segment_at(to_s);
  if (last > first && to_s == knots_s_[last]) --last;  // ends exactly on a knot
  std::vector<double> knots{from_s};
  for (std::size_t i = first + 1; i <= last; ++i) knots.push_back(knots_s_[i]);
  knots.push_back(to_s);
  std::vector<double> coefficients(coefficients_.begin() + static_cast<std::ptrdiff_t>(coefficient_index(first, 0, 0)),
                                   coefficients_.begin() + static_cast<std::ptrdiff_t>(coefficient_index(last + 1, 0, 0)));
  // The first segment now starts at from_s: re-expand its polynomials there (a Taylor shift).
  const double shift = from_s - knots_s_[first];
  if (shift != 0.0) {
    for (int axis = 0; axis < kReferenceAxes; ++axis) {
      taylor_shift(coefficients.data() + coefficient_index(0, axis, 0), shift);
    }
  }
  return Reference(std::move(knots), std::move(coefficients));
}

Reference Reference::retimed(double speed_factor) const {
  if (!(std::isfinite(speed_factor) && speed_factor > 0.0)) {
    std::ostringstream message;
    message << "speed factor " << speed_factor << " must be finite and > 0";
    throw Error(Status::kInvalidArgument, message.str());
  }
  // p'(tau') = p(speed_factor * tau'): coefficient d scales by speed_factor^d.
  std::vector<double> knots(knots_s_.size());
  for (std::size_t i = 0; i < knots.size(); ++i) {
    knots[i] = start_s() + (knots_s_[i] - start_s()) / speed_factor;
  }
  std::vector<double> coefficients = coefficients_;
  for (std::size_t i = 0; i < coefficients.size(); i += kCoefficients) {
    double scale = 1.0;
    for (int power = 0; power < kCoefficients; ++power, scale *= speed_factor) {
      coefficients[i + power] *= scale;
    }
  }
  return Reference(std::move(knots), std::move(coefficients));
}

Reference Reference::concatenate(const Reference& first, const Reference& second,
                                 const ContinuityTolerance& tolerance) {
  const double gap_s = second.start_s() - first.expiry_s();
  if (std::abs(gap_s) > kJoinTimeTolerance_s) {
    std::ostringstream message;
    message.precision(17);
    message << "the second reference starts at " << second.start_s()
            << " s, not where the first expires (" << first.expiry_s() << " s)";
    throw Error(Status::kDiscontinuous, message.str());
  }
  std::array<double, kSampleSize> end{}, begin{};
  first.evaluate_in_segment(first.segment_count() - 1, first.expiry_s(), end.data());
  second.evaluate_in_segment(0, second.start_s(), begin.data());
  auto jump3 = [&](int offset) {
    double squared = 0.0;
    for (int axis = 0; axis < 3; ++axis) {
      squared += (begin[offset + axis] - end[offset + axis]) * (begin[offset + axis] - end[offset + axis]);
    }
    return std::sqrt(squared);
  };
  struct Check {
    const char* derivative;
    double jump;
    double limit;
    const char* unit;
  };
  const Check checks[] = {
      {"position", jump3(kSamplePosition), tolerance.position_m, "m"},
      {"velocity", jump3(kSampleVelocity), tolerance.velocity_m_s, "m/s"},
      {"acceleration", jump3(kSampleAcceleration), tolerance.acceleration_m_s2, "m/s^2"},
      {"yaw", std::abs(wrap_angle(begin[kSampleYaw] - end[kSampleYaw])), tolerance.yaw_rad, "rad"},
      {"yaw rate", std::abs(begin[kSampleYawRate] - end[kSampleYawRate]), tolerance.yaw_rate_rad_s, "rad/s"},
  };
  for (const Check& check : checks) {
    if (!(check.jump <= check.limit)) {
      std::ostringstream message;
      message << check.derivative << " jumps by " << check.jump << " " << check.unit
              << " at the join (t = " << first.expiry_s() << " s), more than the tolerance "
              << check.limit << " " << check.unit;
      throw Error(Status::kDiscontinuous, message.str());
    }
  }

  // Second's yaw is shifted by whole turns so the unwrapped yaw stays continuous.
  const std::size_t last = first.segment_count() - 1;
  const double first_end_yaw =
      polynomial_value(first.coefficients_.data() + coefficient_index(last, 3, 0),
                       first.expiry_s() - first.knots_s_[last]);
  const double second_start_yaw = second.coefficients_[coefficient_index(0, 3, 0)];
  const double turns = std::round((first_end_yaw - second_start_yaw) / (2.0 * kPi));

  std::vector<double> knots = first.knots_s_;
  knots.insert(knots.end(), second.knots_s_.begin() + 1, second.knots_s_.end());
  knots[first.knots_s_.size() - 1] = first.expiry_s();
  std::vector<double> coefficients = first.coefficients_;
  const std::size_t second_offset = coefficients.size();
  coefficients.insert(coefficients.end(), second.coefficients_.begin(), second.coefficients_.end());
  for (std::size_t segment = 0; segment < second.segment_count(); ++segment) {
    coefficients[second_offset + coefficient_index(segment, 3, 0)] += turns * 2.0 * kPi;
  }
  // A join time off by up to kJoinTimeTolerance_s: second's first segment keeps its own origin.
  const double shift = first.expiry_s() - second.start_s();
  if (shift != 0.0 && second.segment_count() > 0) {
    // Re-expand second's first segment about the joined knot (a Taylor shift of the polynomial).
    for (int axis = 0; axis < kReferenceAxes; ++axis) {
      taylor_shift(coefficients.data() + second_offset + coefficient_index(0, axis, 0), shift);
    }
  }
  return Reference(std::move(knots), std::move(coefficients));
}

}  // namespace diffwam
