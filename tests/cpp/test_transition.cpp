// The handoff transition (eq:handoff_continuity) against what it promises: the committed state at
// t_h, the proposal's at t_h + T, the limits, least jerk for an already continuous motion, and a
// refusal with the failing axis when the limits cannot hold.
#include <array>
#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "diffwam/c_api.h"
#include "diffwam/error.hpp"
#include "diffwam/transition.hpp"

namespace diffwam {
namespace {

// One segment on [t0, t1] per axis: p(t) = p0 + v (t - t0) (north, east, down; yaw constant).
Reference line(double t0, double t1, const std::array<double, 3>& p0, const std::array<double, 3>& v) {
  std::vector<double> coefficients(kReferenceAxes * kCoefficients, 0.0);
  for (int axis = 0; axis < 3; ++axis) {
    coefficients[axis * kCoefficients + 0] = p0[axis];
    coefficients[axis * kCoefficients + 1] = v[axis];
  }
  return Reference({t0, t1}, coefficients);
}

TransitionSettings generous() {
  TransitionSettings settings;
  settings.max_velocity = {5.0, 5.0, 3.0, 2.0};
  settings.max_acceleration = {4.0, 4.0, 3.0, 2.0};
  settings.max_jerk = {10.0, 10.0, 10.0, 5.0};
  return settings;
}

std::array<double, kSampleSize> sample_at(const Reference& reference, double t) {
  std::array<double, kSampleSize> sample{};
  reference.evaluate(t, sample.data());
  return sample;
}

TEST(Transition, JoinsTheCommittedStateAndTheProposalsInPositionVelocityAndAcceleration) {
  const Reference committed = line(0.0, 10.0, {0.0, 0.0, -10.0}, {1.0, 0.0, 0.0});
  // The proposal runs 0.4 m east of the committed path, already shifted so it is joined at t = 4.
  const Reference proposal = line(0.0, 12.0, {0.0, 0.4, -10.0}, {1.0, 0.0, 0.0});
  TransitionResult result;
  const Reference segment = plan_transition(committed, proposal, 2.0, 2.0, generous(), result);
  EXPECT_EQ(result.status, QpStatus::kSolved);
  EXPECT_EQ(result.failed_axis, -1);
  EXPECT_TRUE(result.acceleration_continuous);
  EXPECT_GE(result.objective, 0.0);
  EXPECT_DOUBLE_EQ(segment.start_s(), 2.0);
  EXPECT_DOUBLE_EQ(segment.expiry_s(), 4.0);
  const auto start = sample_at(segment, 2.0), from = sample_at(committed, 2.0);
  const auto end = sample_at(segment, 4.0), to = sample_at(proposal, 4.0);
  for (int i = kSamplePosition; i < kSampleJerk; ++i) {
    EXPECT_NEAR(start[i], from[i], 1e-9) << "index " << i;
    EXPECT_NEAR(end[i], to[i], 1e-9) << "index " << i;
  }
  // Between the ends it moves east monotonically from 0 to 0.4 m (a smooth lane change).
  double east = 0.0;
  for (double t = 2.0; t <= 4.0; t += 0.01) {
    const auto s = sample_at(segment, t);
    EXPECT_GE(s[kSamplePosition + 1], east - 1e-9);
    east = s[kSamplePosition + 1];
  }
}

TEST(Transition, KeepsEveryLimitAtItsExactExtremes) {
  const Reference committed = line(0.0, 10.0, {0.0, 0.0, -10.0}, {1.0, 0.0, 0.0});
  const Reference proposal = line(0.0, 12.0, {0.0, 1.0, -10.5}, {1.0, 0.5, 0.0});
  TransitionSettings settings = generous();
  TransitionResult result;
  const double free_peak_jerk = plan_transition(committed, proposal, 2.0, 2.5, settings, result).extrema().peak[2][1];
  settings.max_jerk[1] = 0.7 * free_peak_jerk;  // binding: the unbounded solution's east jerk would break it
  const Reference segment = plan_transition(committed, proposal, 2.0, 2.5, settings, result);
  const ReferenceExtrema extrema = segment.extrema();
  EXPECT_GT(extrema.peak[2][1], 0.9 * settings.max_jerk[1]);  // the bound is active
  const std::array<std::array<double, kReferenceAxes>, 3> limits = {settings.max_velocity, settings.max_acceleration,
                                                                     settings.max_jerk};
  for (int derivative = 0; derivative < 3; ++derivative) {
    for (int axis = 0; axis < kReferenceAxes; ++axis) {
      // The QP bounds samples; between them the polynomial may pass a bound by a sliver only.
      EXPECT_LE(extrema.peak[derivative][axis], limits[derivative][axis] * 1.05)
          << "derivative " << derivative + 1 << ", axis " << axis;
    }
  }
}

TEST(Transition, AnAlreadyContinuousMotionNeedsNoJerk) {
  const Reference committed = line(0.0, 10.0, {1.0, -2.0, -10.0}, {1.0, 0.5, -0.2});
  const Reference proposal = line(0.0, 12.0, {1.0, -2.0, -10.0}, {1.0, 0.5, -0.2});
  TransitionResult result;
  const Reference segment = plan_transition(committed, proposal, 3.0, 1.5, generous(), result);
  EXPECT_NEAR(result.objective, 0.0, 1e-9);
  for (double t = 3.0; t <= 4.5; t += 0.05) {
    const auto s = sample_at(segment, t), c = sample_at(committed, t);
    for (int i = kSamplePosition; i < kSampleYaw; ++i) EXPECT_NEAR(s[i], c[i], 1e-7) << "t " << t << " index " << i;
  }
}

TEST(Transition, LimitsThatCannotHoldAreInfeasibleOnTheAxisThatBreaksThem) {
  const Reference committed = line(0.0, 10.0, {0.0, 0.0, -10.0}, {1.0, 0.0, 0.0});
  const Reference proposal = line(0.0, 12.0, {0.0, 5.0, -10.0}, {1.0, 0.0, 0.0});  // 5 m east in 0.5 s
  TransitionSettings settings = generous();
  settings.max_jerk = {10.0, 1.0, 10.0, 5.0};
  TransitionResult result;
  try {
    plan_transition(committed, proposal, 2.0, 0.5, settings, result);
    FAIL() << "expected an infeasible transition";
  } catch (const Error& error) {
    EXPECT_EQ(error.status(), Status::kInfeasible);
  }
  EXPECT_EQ(result.status, QpStatus::kInfeasible);
  EXPECT_EQ(result.failed_axis, 1);  // east
}

TEST(Transition, TheQpHasTheDocumentedShape) {
  const Reference committed = line(0.0, 10.0, {0.0, 0.0, -10.0}, {1.0, 0.0, 0.0});
  const Reference proposal = line(0.0, 12.0, {0.0, 0.4, -10.0}, {1.0, 0.0, 0.0});
  TransitionSettings settings = generous();
  for (const bool continuous : {true, false}) {
    settings.continuous_acceleration = continuous;
    const QpProblem qp = transition_qp(committed, proposal, 2.0, 2.0, settings, 1);
    EXPECT_EQ(qp.P.rows(), kTransitionCoefficients);
    EXPECT_EQ(qp.P.cols(), kTransitionCoefficients);
    EXPECT_LT((qp.P - qp.P.transpose()).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_EQ(qp.A_eq.rows(), continuous ? 6 : 4);
    EXPECT_EQ(qp.A_in.rows(), 3 * settings.bound_samples);
    EXPECT_EQ(qp.l_in.size(), qp.A_in.rows());
  }
}

TEST(Transition, RefusesSettingsOutsideTheirDomain) {
  const Reference committed = line(0.0, 10.0, {0.0, 0.0, -10.0}, {1.0, 0.0, 0.0});
  const Reference proposal = line(0.0, 12.0, {0.0, 0.4, -10.0}, {1.0, 0.0, 0.0});
  auto status = [&](const TransitionSettings& settings, double duration_s) {
    TransitionResult result;
    try {
      plan_transition(committed, proposal, 2.0, duration_s, settings, result);
    } catch (const Error& error) {
      return error.status();
    }
    return Status::kOk;
  };
  EXPECT_EQ(status(generous(), 2.0), Status::kOk);
  EXPECT_EQ(status(TransitionSettings{}, 2.0), Status::kInvalidArgument);  // the limits are the caller's
  EXPECT_EQ(status(generous(), 0.0), Status::kInvalidArgument);
  EXPECT_EQ(status(generous(), std::nan("")), Status::kInvalidArgument);
  TransitionSettings no_weight = generous();
  no_weight.tracking_weight = 0.0;
  EXPECT_EQ(status(no_weight, 2.0), Status::kInvalidArgument);
}

TEST(Transition, TheAbisDefaultsAreTheCoresAndLeaveTheLimitsToTheCaller) {
  EXPECT_EQ(dwm_transition_default_settings(nullptr), DWM_E_NULL_POINTER);
  dwm_transition_settings settings;
  settings.tracking_weight = -1.0;
  ASSERT_EQ(dwm_transition_default_settings(&settings), DWM_OK);
  const TransitionSettings core;
  EXPECT_EQ(settings.tracking_weight, core.tracking_weight);
  EXPECT_EQ(settings.bound_samples, core.bound_samples);
  EXPECT_EQ(settings.continuous_acceleration, core.continuous_acceleration ? 1 : 0);
  EXPECT_EQ(settings.qp.max_iterations, QpSettings{}.max_iterations);
  EXPECT_EQ(settings.qp.feasibility_tolerance, QpSettings{}.feasibility_tolerance);
  for (int axis = 0; axis < 4; ++axis) {
    EXPECT_EQ(settings.max_velocity[axis], 0.0);
    EXPECT_EQ(settings.max_acceleration[axis], 0.0);
    EXPECT_EQ(settings.max_jerk[axis], 0.0);
  }
}

}  // namespace
}  // namespace diffwam
