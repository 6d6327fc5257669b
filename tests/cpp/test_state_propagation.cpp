#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "diffwam/error.hpp"
#include "diffwam/state_propagation.hpp"

namespace diffwam {
namespace {

// A straight reference: 2 m/s north, 1 m/s down-accelerating... a cubic per axis over [0, 10] s.
Reference straight_reference() {
  std::vector<double> coefficients(kReferenceAxes * kCoefficients, 0.0);
  coefficients[0 * kCoefficients + 1] = 2.0;   // north: 2 m/s
  coefficients[1 * kCoefficients + 2] = 0.1;   // east: 0.2 m/s^2
  coefficients[2 * kCoefficients + 0] = -10.0; // down: 10 m up
  coefficients[2 * kCoefficients + 3] = 0.01;  // with a small jerk
  return Reference({0.0, 10.0}, coefficients);
}

State reference_state_at(const Reference& reference, double t) {
  double sample[kSampleSize];
  reference.evaluate(t, sample);
  State s;
  for (int i = 0; i < 9; ++i) s[i] = sample[i];
  return s;
}

TrackingModel default_model(double q = 0.5) {
  return TrackingModel::second_order({2.0, 2.0, 3.0}, {0.8, 0.8, 0.9}, {0.1, 0.1, 0.05}, {q, q, q});
}

TEST(StatePropagation, ZeroHorizonReturnsTheState) {
  const Reference reference = straight_reference();
  State s = reference_state_at(reference, 2.0);
  s += (State() << 0.3, -0.2, 0.1, 0.5, 0.0, -0.4, 1.0, 2.0, -3.0).finished();
  const StateCovariance P = StateCovariance::Identity() * 0.04;
  const PropagatedState out = propagate_state(reference, default_model(), 2.0, s, P, 0.0);
  EXPECT_LT((out.s - s).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_LT((out.P - P).cwiseAbs().maxCoeff(), 1e-15);
}

TEST(StatePropagation, ZeroErrorStaysOnTheReference) {
  const Reference reference = straight_reference();
  const State s = reference_state_at(reference, 1.0);
  const PropagatedState out = propagate_state(reference, default_model(), 1.0, s, StateCovariance::Zero(), 3.7);
  EXPECT_LT((out.s - reference_state_at(reference, 4.7)).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(StatePropagation, ErrorDecaysTowardsTheReference) {
  const Reference reference = straight_reference();
  State s = reference_state_at(reference, 0.0);
  s[0] += 1.0;  // 1 m north of the reference
  double previous = 1.0, total = 0.0;
  for (double horizon : {1.0, 2.0, 4.0, 8.0}) {
    const PropagatedState out = propagate_state(reference, default_model(), 0.0, s, StateCovariance::Zero(), horizon);
    const State error = out.s - reference_state_at(reference, horizon);
    EXPECT_LT(std::abs(error[0]), previous) << "position error at horizon " << horizon;
    previous = std::abs(error[0]);
    total = error.norm();
  }
  EXPECT_LT(total, 1e-3);  // velocity and acceleration errors too, once the transient is over
}

TEST(StatePropagation, IntegratorChainMatchesKinematicsAndItsNoiseFormula) {
  // With A the pure integrator chain the error moves with constant acceleration, and white jerk
  // of PSD q gives Q = q [[h^5/20, h^4/8, h^3/6], [h^4/8, h^3/3, h^2/2], [h^3/6, h^2/2, h]].
  TrackingModel model;
  for (auto& A : model.error_dynamics) A << 0, 1, 0, 0, 0, 1, 0, 0, 0;
  model.jerk_noise_psd = {0.7, 0.7, 0.7};
  const Reference reference = straight_reference();
  State s = reference_state_at(reference, 1.0);
  const State error = (State() << 0.5, -1.0, 2.0, 0.1, 0.2, 0.3, -0.2, 0.4, 0.05).finished();
  s += error;
  const double h = 1.5, q = 0.7;
  const PropagatedState out = propagate_state(reference, model, 1.0, s, StateCovariance::Zero(), h);
  const State expected_error = out.s - reference_state_at(reference, 1.0 + h);
  for (int axis = 0; axis < 3; ++axis) {
    const double ep = error[axis], ev = error[3 + axis], ea = error[6 + axis];
    EXPECT_NEAR(expected_error[axis], ep + ev * h + 0.5 * ea * h * h, 1e-12);
    EXPECT_NEAR(expected_error[3 + axis], ev + ea * h, 1e-12);
    EXPECT_NEAR(expected_error[6 + axis], ea, 1e-12);
    const double Q[3][3] = {{std::pow(h, 5) / 20, std::pow(h, 4) / 8, std::pow(h, 3) / 6},
                            {std::pow(h, 4) / 8, std::pow(h, 3) / 3, h * h / 2},
                            {std::pow(h, 3) / 6, h * h / 2, h}};
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) EXPECT_NEAR(out.P(3 * i + axis, 3 * j + axis), q * Q[i][j], 1e-12);
    }
  }
  EXPECT_EQ(out.P(0, 1), 0.0);  // axes stay independent
}

TEST(StatePropagation, BadInputsAreErrors) {
  const Reference reference = straight_reference();
  const State s = reference_state_at(reference, 1.0);
  const StateCovariance P = StateCovariance::Identity();
  auto status = [&](auto&& call) {
    try {
      call();
    } catch (const Error& error) {
      return error.status();
    }
    return Status::kOk;
  };
  EXPECT_EQ(status([&] { propagate_state(reference, default_model(), 1.0, s, P, -0.1); }), Status::kInvalidArgument);
  EXPECT_EQ(status([&] { propagate_state(reference, default_model(), 1.0, s, P, 9.5); }), Status::kOutOfRange);
  State nan_state = s;
  nan_state[4] = std::nan("");
  EXPECT_EQ(status([&] { propagate_state(reference, default_model(), 1.0, nan_state, P, 1.0); }), Status::kNonFinite);
  StateCovariance asymmetric = P;
  asymmetric(0, 3) = 0.5;
  EXPECT_EQ(status([&] { propagate_state(reference, default_model(), 1.0, s, asymmetric, 1.0); }), Status::kInvalidArgument);
  EXPECT_EQ(status([&] { TrackingModel::second_order({0.0, 1, 1}, {1, 1, 1}, {0.1, 0.1, 0.1}, {0, 0, 0}); }),
            Status::kInvalidArgument);
  EXPECT_EQ(status([&] { default_model(-1.0); }), Status::kInvalidArgument);
  // Finite inputs whose result is beyond float64 (an unstable model, e^(100 x 8.9) per axis): an
  // overflow, as c_api.h names it, not an argument outside its domain.
  TrackingModel unstable{};
  for (auto& A : unstable.error_dynamics) A = 100.0 * Eigen::Matrix3d::Identity();
  unstable.jerk_noise_psd = {0.0, 0.0, 0.0};
  EXPECT_EQ(status([&] { propagate_state(reference, unstable, 1.0, s, P, 8.9); }), Status::kOverflow);
}

}  // namespace
}  // namespace diffwam
