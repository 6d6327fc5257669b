#include <cmath>

#include <gtest/gtest.h>

#include "diffwam/error.hpp"
#include "diffwam/se3.hpp"
#include "test_helpers.hpp"

namespace diffwam::test {
namespace {

TEST(SE3, ComposeAppliesRightThenLeft) {
  const SE3 a_b = pose(rot_z(kPi / 2), {1, 0, 0});
  const SE3 b_c = pose(Eigen::Matrix3d::Identity(), {1, 0, 0});
  // A point at c's origin is 1 m along b's x, which is a's y, then shifted by 1 m in a's x.
  expect_pose_near(a_b * b_c, pose(rot_z(kPi / 2), {1, 1, 0}));
}

TEST(SE3, InverseRoundTrip) {
  const SE3 T = pose(rot_z(0.3) * rot_y(-0.7) * rot_x(1.1), {3, -2, 5});
  expect_pose_near(T * T.inverse(), SE3::identity());
  expect_pose_near(T.inverse() * T, SE3::identity());
  expect_pose_near(T.inverse().inverse(), T);
}

TEST(SE3, RowMajorRoundTrip) {
  const SE3 T = pose(rot_x(0.4) * rot_z(-2.0), {0.5, 1.5, -3});
  double buffer[16];
  T.to_row_major(buffer);
  EXPECT_EQ(buffer[3], 0.5);
  EXPECT_EQ(buffer[7], 1.5);
  EXPECT_EQ(buffer[11], -3.0);
  EXPECT_EQ(buffer[15], 1.0);
  EXPECT_EQ(buffer[1], T.R(0, 1));  // row-major: element (0, 1) is second
  expect_pose_near(SE3::from_row_major(buffer), T, 1e-300);
}

TEST(SO3, ExpLogRoundTripIncludingSmallAngles) {
  for (double angle : {1e-12, 1e-8, 1e-4, 0.5, 2.0, kPi - 1e-6}) {
    const Eigen::Vector3d omega = Eigen::Vector3d(0.3, -0.5, 0.81).normalized() * angle;
    const Eigen::Vector3d back = so3_log(so3_exp(omega));
    EXPECT_LT((back - omega).norm(), 1e-12 * std::max(1.0, angle)) << "angle " << angle;
  }
  EXPECT_EQ(so3_log(Eigen::Matrix3d::Identity()).norm(), 0.0);
}

TEST(SE3, InterpolationEndPointsAndMidpoint) {
  const SE3 T0 = pose(rot_z(0.2), {0, 0, 0});
  const SE3 T1 = pose(rot_z(1.0), {2, -4, 6});
  expect_pose_near(interpolate(T0, T1, 0.0), T0);
  expect_pose_near(interpolate(T0, T1, 1.0), T1);
  expect_pose_near(interpolate(T0, T1, 0.5), pose(rot_z(0.6), {1, -2, 3}));
  expect_pose_near(interpolate(T0, T1, 0.25), pose(rot_z(0.4), {0.5, -1, 1.5}));
}

TEST(SE3, InterpolationTakesTheShortArcAcrossPi) {
  const SE3 T0 = pose(rot_z(kPi - 0.1), {0, 0, 0});
  const SE3 T1 = pose(rot_z(-kPi + 0.1), {0, 0, 0});  // 0.2 rad away through +-pi
  expect_pose_near(interpolate(T0, T1, 0.5), pose(rot_z(kPi), {0, 0, 0}), 1e-12);
}

TEST(SE3, InterpolationRejectsExtrapolation) {
  const SE3 T = SE3::identity();
  EXPECT_THROW(interpolate(T, T, -0.01), Error);
  EXPECT_THROW(interpolate(T, T, 1.01), Error);
  EXPECT_THROW(interpolate(T, T, std::nan("")), Error);
}

TEST(SE3, YawNed) {
  EXPECT_NEAR(yaw_ned(rot_z(0.7)), 0.7, 1e-15);
  EXPECT_NEAR(yaw_ned(rot_z(-2.5) * rot_y(0.3) * rot_x(-0.4)), -2.5, 1e-14);  // ZYX: yaw first
  EXPECT_NEAR(std::abs(yaw_ned(rot_z(kPi))), kPi, 1e-15);
}

Status status_of(const double* T, double tolerance = kRotationTolerance) {
  try {
    check_pose(T, tolerance, "T");
  } catch (const Error& error) {
    return error.status();
  }
  return Status::kOk;
}

TEST(SE3, ChecksRejectInvalidPoses) {
  double T[16];
  pose(rot_x(0.3), {1, 2, 3}).to_row_major(T);
  EXPECT_EQ(status_of(T), Status::kOk);

  double nan_pose[16];
  std::copy(T, T + 16, nan_pose);
  nan_pose[5] = std::nan("");
  EXPECT_EQ(status_of(nan_pose), Status::kNonFinite);
  nan_pose[5] = INFINITY;
  EXPECT_EQ(status_of(nan_pose), Status::kNonFinite);

  double scaled[16];
  std::copy(T, T + 16, scaled);
  scaled[0] *= 1.001;
  EXPECT_EQ(status_of(scaled), Status::kNotRotation);
  EXPECT_EQ(status_of(scaled, 0.01), Status::kOk);  // within a looser stated tolerance

  double reflection[16];
  pose(Eigen::Matrix3d(Eigen::Vector3d(1, 1, -1).asDiagonal()), {0, 0, 0}).to_row_major(reflection);
  EXPECT_EQ(status_of(reflection), Status::kNotRotation);

  double bottom[16];
  std::copy(T, T + 16, bottom);
  bottom[12] = 0.5;
  EXPECT_EQ(status_of(bottom), Status::kNotRotation);

  double far[16];
  pose(rot_x(0.3), {kMaxTranslationM, 0, 0}).to_row_major(far);
  EXPECT_EQ(status_of(far), Status::kOk);
  far[7] = -2 * kMaxTranslationM;
  EXPECT_EQ(status_of(far), Status::kInvalidArgument);

  EXPECT_EQ(status_of(T, 0.0), Status::kInvalidArgument);
  EXPECT_EQ(status_of(T, -1.0), Status::kInvalidArgument);
}

TEST(SE3, FloatPrecisionRotationsPass) {
  // A rotation rounded to float32, as a network's output would be.
  const Eigen::Matrix3d R = (rot_z(0.9) * rot_x(-0.3)).cast<float>().cast<double>();
  double T[16];
  pose(R, {0, 0, 0}).to_row_major(T);
  EXPECT_EQ(status_of(T), Status::kOk);
}

}  // namespace
}  // namespace diffwam::test
