#include <array>
#include <cmath>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "diffwam/error.hpp"
#include "diffwam/reference.hpp"

namespace diffwam {
namespace {

constexpr double kPi = 3.14159265358979323846;

struct Samples {
  std::vector<double> t, p, yaw;
};

Samples sample(const std::vector<double>& t, double (*f)(double, int), double (*yaw)(double)) {
  Samples s;
  s.t = t;
  for (double ti : t) {
    for (int axis = 0; axis < 3; ++axis) s.p.push_back(f(ti, axis));
    s.yaw.push_back(yaw(ti));
  }
  return s;
}

std::array<double, kSampleSize> at(const Reference& reference, double t) {
  std::array<double, kSampleSize> out{};
  reference.evaluate(t, out.data());
  return out;
}

double cubic(double t, int axis) { return 1.0 + axis + 0.5 * t - 0.3 * t * t + 0.07 * (axis + 1) * t * t * t; }
double no_yaw(double) { return 0.0; }

TEST(Reference, NotAKnotSplineReproducesACubicExactly) {
  const Samples s = sample({0.0, 0.3, 0.5, 1.1, 1.2, 2.0}, cubic, no_yaw);
  const Reference reference = Reference::cubic_spline(s.t.data(), s.p.data(), s.yaw.data(), s.t.size());
  for (double t = 0.0; t <= 2.0; t += 0.01) {
    const auto x = at(reference, t);
    for (int axis = 0; axis < 3; ++axis) {
      const double k = 0.07 * (axis + 1);
      EXPECT_NEAR(x[kSamplePosition + axis], cubic(t, axis), 1e-12);
      EXPECT_NEAR(x[kSampleVelocity + axis], 0.5 - 0.6 * t + 3 * k * t * t, 1e-11);
      EXPECT_NEAR(x[kSampleAcceleration + axis], -0.6 + 6 * k * t, 1e-10);
      EXPECT_NEAR(x[kSampleJerk + axis], 6 * k, 1e-9);
    }
  }
  EXPECT_EQ(reference.start_s(), 0.0);
  EXPECT_EQ(reference.expiry_s(), 2.0);
}

double wiggle(double t, int axis) { return std::sin(3.0 * t + axis) * (axis + 1); }

TEST(Reference, SplineIsC2AtEveryKnotAndInterpolatesTheSamples) {
  std::vector<double> t;
  for (int k = 0; k < 39; ++k) t.push_back(100.0 + 5.0 * k / 38.0);
  const Samples s = sample(t, wiggle, [](double ti) { return 0.5 * std::sin(ti); });
  const Reference reference = Reference::cubic_spline(s.t.data(), s.p.data(), s.yaw.data(), t.size());
  ASSERT_EQ(reference.segment_count(), 38u);
  for (std::size_t k = 0; k < t.size(); ++k) {
    const auto x = at(reference, t[k]);
    for (int axis = 0; axis < 3; ++axis) EXPECT_NEAR(x[axis], s.p[3 * k + axis], 1e-12);
    EXPECT_NEAR(x[kSampleYaw], s.yaw[k], 1e-12);
  }
  for (std::size_t k = 1; k + 1 < t.size(); ++k) {  // either side of an interior knot
    const auto before = at(reference, t[k] - 1e-9), after = at(reference, t[k] + 1e-9);
    for (int i = 0; i < kSampleJerk; ++i) EXPECT_NEAR(before[i], after[i], 1e-6) << "knot " << k << " entry " << i;
  }
}

TEST(Reference, YawIsUnwrappedAcrossPi) {
  // Turning steadily left through +-pi: the sampled yaw jumps from about +pi to about -pi.
  std::vector<double> t, p, yaw;
  for (int k = 0; k < 10; ++k) {
    t.push_back(0.1 * k);
    p.insert(p.end(), {0.0, 0.0, 0.0});
    yaw.push_back(std::remainder(3.0 + 0.5 * 0.1 * k, 2 * kPi));
  }
  const Reference reference = Reference::cubic_spline(t.data(), p.data(), yaw.data(), t.size());
  for (double ti = 0.0; ti <= 0.9; ti += 0.01) {
    const auto x = at(reference, ti);
    EXPECT_NEAR(x[kSampleYawRate], 0.5, 1e-9);
    EXPECT_NEAR(std::remainder(x[kSampleYaw] - (3.0 + 0.5 * ti), 2 * kPi), 0.0, 1e-9);
    EXPECT_GT(x[kSampleYaw], -kPi);
    EXPECT_LE(x[kSampleYaw], kPi);
  }
}

TEST(Reference, TwoAndThreeSamples) {
  const std::vector<double> t2{1.0, 3.0}, p2{0, 0, 0, 2, 4, -6}, y2{0.0, 1.0};
  const Reference line = Reference::cubic_spline(t2.data(), p2.data(), y2.data(), 2);
  const auto mid = at(line, 2.0);
  EXPECT_NEAR(mid[0], 1.0, 1e-15);
  EXPECT_NEAR(mid[kSampleVelocity + 2], -3.0, 1e-15);
  EXPECT_NEAR(mid[kSampleAcceleration], 0.0, 1e-15);
  const std::vector<double> t3{0.0, 1.0, 3.0}, p3{0, 0, 0, 1, 0, 0, 9, 0, 0}, y3{0, 0, 0};
  const Reference parabola = Reference::cubic_spline(t3.data(), p3.data(), y3.data(), 3);
  for (double ti : {0.5, 2.0, 2.9}) EXPECT_NEAR(at(parabola, ti)[0], ti * ti, 1e-12);  // x = t^2
}

TEST(Reference, EvaluatingOutsideTheSpanIsAnError) {
  const std::vector<double> t{0.0, 1.0}, p{0, 0, 0, 1, 1, 1}, y{0, 0};
  const Reference reference = Reference::cubic_spline(t.data(), p.data(), y.data(), 2);
  double sample[kSampleSize];
  try {
    reference.evaluate(1.0 + 1e-12, sample);
    FAIL();
  } catch (const Error& error) {
    EXPECT_EQ(error.status(), Status::kOutOfRange);
  }
  EXPECT_THROW(reference.evaluate(-0.1, sample), Error);
  EXPECT_THROW(reference.evaluate(std::nan(""), sample), Error);
  // A batch with one bad time writes nothing.
  const double times[3] = {0.5, 0.7, 2.0};
  std::vector<double> out(3 * kSampleSize, 42.0);
  EXPECT_THROW(reference.evaluate_many(times, 3, out.data()), Error);
  for (double v : out) EXPECT_EQ(v, 42.0);
}

TEST(Reference, BadSamplesAreRejected) {
  const std::vector<double> t{0.0, 1.0, 1.0}, p(9, 0.0), y(3, 0.0);
  try {
    Reference::cubic_spline(t.data(), p.data(), y.data(), 3);
    FAIL();
  } catch (const Error& error) {
    EXPECT_EQ(error.status(), Status::kNotIncreasing);
  }
  std::vector<double> bad_p(9, 0.0);
  bad_p[4] = INFINITY;
  const std::vector<double> t_ok{0.0, 1.0, 2.0};
  EXPECT_THROW(Reference::cubic_spline(t_ok.data(), bad_p.data(), y.data(), 3), Error);
  EXPECT_THROW(Reference::cubic_spline(t_ok.data(), p.data(), y.data(), 1), Error);
}

TEST(Reference, RetimingKeepsThePathAndScalesTheDerivatives) {
  std::vector<double> t;
  for (int k = 0; k < 12; ++k) t.push_back(10.0 + 0.4 * k);
  const Samples s = sample(t, wiggle, [](double ti) { return std::cos(ti); });
  const Reference reference = Reference::cubic_spline(s.t.data(), s.p.data(), s.yaw.data(), t.size());
  const double factor = 1.6;
  const Reference faster = reference.retimed(factor);
  EXPECT_EQ(faster.start_s(), reference.start_s());
  EXPECT_NEAR(faster.expiry_s(), 10.0 + 4.4 / factor, 1e-12);
  for (double ti = 10.0; ti <= 14.4; ti += 0.05) {
    const auto slow = at(reference, ti);
    const auto fast = at(faster, 10.0 + (ti - 10.0) / factor);
    for (int axis = 0; axis < 3; ++axis) {
      EXPECT_NEAR(fast[kSamplePosition + axis], slow[kSamplePosition + axis], 1e-11);
      EXPECT_NEAR(fast[kSampleVelocity + axis], factor * slow[kSampleVelocity + axis], 1e-10);
      EXPECT_NEAR(fast[kSampleAcceleration + axis], factor * factor * slow[kSampleAcceleration + axis], 1e-9);
    }
    EXPECT_NEAR(fast[kSampleYaw], slow[kSampleYaw], 1e-11);
    EXPECT_NEAR(fast[kSampleYawRate], factor * slow[kSampleYawRate], 1e-10);
  }
  EXPECT_THROW(reference.retimed(0.0), Error);
  EXPECT_THROW(reference.retimed(-1.0), Error);
}

// One cubic segment per axis on [t0, t1] with the given (p, v, a, j) at t0 on every axis.
Reference segment(double t0, double t1, double p, double v, double a, double j, double yaw) {
  std::vector<double> coefficients(kReferenceAxes * kCoefficients, 0.0);
  for (int axis = 0; axis < 3; ++axis) {
    double* c = coefficients.data() + axis * kCoefficients;
    c[0] = p;
    c[1] = v;
    c[2] = a / 2;
    c[3] = j / 6;
  }
  coefficients[3 * kCoefficients] = yaw;
  return Reference({t0, t1}, coefficients);
}

TEST(Reference, ConcatenationChecksContinuityAtTheJoin) {
  const ContinuityTolerance tolerance{1e-6, 1e-6, 1e-6, 1e-6, 1e-6};
  const Reference first = segment(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 3.1);
  // Continuous in p, v, a: p(1) = 1, v = 1, a = 0; yaw 3.1 - 2 pi is the same heading.
  const Reference second = segment(1.0, 2.0, 1.0, 1.0, 0.0, 5.0, 3.1 - 2 * kPi);
  const Reference joined = Reference::concatenate(first, second, tolerance);
  EXPECT_EQ(joined.segment_count(), 2u);
  EXPECT_EQ(joined.expiry_s(), 2.0);
  EXPECT_NEAR(at(joined, 1.5)[0], 1.5 + 5.0 * 0.125 / 6, 1e-12);
  EXPECT_NEAR(at(joined, 1.5)[kSampleYaw], 3.1, 1e-12);

  struct Case {
    Reference second;
    const char* derivative;
  };
  const Case cases[] = {
      {segment(1.0, 2.0, 1.2, 1.0, 0.0, 0.0, 3.1), "position jumps by 0.34641"},  // 0.2 on 3 axes
      {segment(1.0, 2.0, 1.0, 1.5, 0.0, 0.0, 3.1), "velocity jumps by"},
      {segment(1.0, 2.0, 1.0, 1.0, 0.3, 0.0, 3.1), "acceleration jumps by"},
      {segment(1.0, 2.0, 1.0, 1.0, 0.0, 0.0, 2.0), "yaw jumps by"},
      {segment(1.5, 2.0, 1.0, 1.0, 0.0, 0.0, 3.1), "not where the first expires"},
  };
  for (const Case& c : cases) {
    try {
      Reference::concatenate(first, c.second, tolerance);
      ADD_FAILURE() << "accepted a join that should fail with " << c.derivative;
    } catch (const Error& error) {
      EXPECT_EQ(error.status(), Status::kDiscontinuous);
      EXPECT_NE(std::string(error.what()).find(c.derivative), std::string::npos) << error.what();
    }
  }
}

TEST(Reference, WrapAngle) {
  EXPECT_DOUBLE_EQ(wrap_angle(kPi), kPi);
  EXPECT_DOUBLE_EQ(wrap_angle(-kPi), kPi);
  EXPECT_NEAR(wrap_angle(3 * kPi / 2), -kPi / 2, 1e-15);
  EXPECT_NEAR(wrap_angle(-7.0), -7.0 + 2 * kPi, 1e-15);
}

TEST(Reference, ExtremaOfAQuinticAreAtTheRootsOfItsDerivatives) {
  // p(t) = t^5 - 2.5 t^4 + 2 t^3 on [0, 2] (north): v = 5t^4 - 10t^3 + 6t^2,
  // a = 20t^3 - 30t^2 + 12t (extremes at t = (3 +- sqrt 3) / 6 inside), j = 60t^2 - 60t + 12.
  std::vector<double> coefficients(kReferenceAxes * kCoefficients, 0.0);
  coefficients[3] = 2.0;
  coefficients[4] = -2.5;
  coefficients[5] = 1.0;
  coefficients[2 * kCoefficients] = -3.0;  // down: a constant -3 m
  const Reference reference({0.0, 2.0}, coefficients);
  const ReferenceExtrema extrema = reference.extrema();
  auto a = [](double t) { return 20 * t * t * t - 30 * t * t + 12 * t; };
  const double a_inside = std::max(std::abs(a((3 - std::sqrt(3.0)) / 6)), std::abs(a((3 + std::sqrt(3.0)) / 6)));
  EXPECT_NEAR(extrema.peak[0][0], 5 * 16 - 10 * 8 + 6 * 4, 1e-12);  // |v| largest at t = 2
  EXPECT_NEAR(extrema.peak[1][0], std::max(a_inside, a(2.0)), 1e-12);
  EXPECT_NEAR(extrema.peak[2][0], 132.0, 1e-12);
  EXPECT_EQ(extrema.peak[0][1], 0.0);
  EXPECT_EQ(extrema.min_down_m, -3.0);
  EXPECT_EQ(extrema.max_down_m, -3.0);
}

TEST(Reference, ExtremaFindTheSplinesAccelerationPeakOnAKnotBetweenGridSamples) {
  const std::vector<double> t{0.0, 1.005, 2.005, 3.005, 4.0};
  std::vector<double> p, yaw(5, 0.0);
  const double down[] = {-10.0, -9.0, -11.0, -9.0, -10.0};
  for (int k = 0; k < 5; ++k) {
    p.push_back(0.0);
    p.push_back(0.0);
    p.push_back(down[k]);
  }
  const Reference reference = Reference::cubic_spline(t.data(), p.data(), yaw.data(), 5);
  double at_knots = 0.0;
  for (double tk : t) at_knots = std::max(at_knots, std::abs(at(reference, tk)[kSampleAcceleration + 2]));
  double on_grid = 0.0;
  for (int i = 0; i < 400; ++i) on_grid = std::max(on_grid, std::abs(at(reference, 0.01 * i)[kSampleAcceleration + 2]));
  EXPECT_NEAR(reference.extrema().peak[1][2], at_knots, 1e-12 * at_knots);
  EXPECT_LT(on_grid, at_knots - 1e-4);  // what a 10 ms grid saw
  // The spline overshoots its samples between the knots: the range holds the dense grid's.
  double lowest = -1e9, highest = 1e9;
  for (int i = 0; i <= 400000; ++i) {
    const double down = at(reference, 1e-5 * i)[kSamplePosition + 2];
    lowest = std::max(lowest, down);
    highest = std::min(highest, down);
  }
  EXPECT_GE(reference.extrema().max_down_m, lowest);
  EXPECT_NEAR(reference.extrema().max_down_m, lowest, 1e-9);
  EXPECT_LE(reference.extrema().min_down_m, highest);
  EXPECT_NEAR(reference.extrema().min_down_m, highest, 1e-9);
}

}  // namespace
}  // namespace diffwam
