#include <gtest/gtest.h>

#include "diffwam/error.hpp"
#include "diffwam/pose_history.hpp"
#include "test_helpers.hpp"

namespace diffwam::test {
namespace {

void push_one(PoseHistory& history, double t, const SE3& T) {
  double buffer[16];
  T.to_row_major(buffer);
  history.push(&t, buffer, 1);
}

Status status_of_push(PoseHistory& history, double t, const double* T) {
  try {
    history.push(&t, T, 1);
  } catch (const Error& error) {
    return error.status();
  }
  return Status::kOk;
}

TEST(PoseHistory, InterpolatesBetweenBracketingSamples) {
  PoseHistory history(16, 0.0);
  push_one(history, 1.0, pose(rot_z(0.0), {0, 0, 0}));
  push_one(history, 2.0, pose(rot_z(0.4), {2, 0, -1}));
  push_one(history, 4.0, pose(rot_z(1.2), {2, 4, -1}));
  expect_pose_near(history.at(1.0), pose(rot_z(0.0), {0, 0, 0}));
  expect_pose_near(history.at(1.5), pose(rot_z(0.2), {1, 0, -0.5}));
  expect_pose_near(history.at(2.0), pose(rot_z(0.4), {2, 0, -1}));
  expect_pose_near(history.at(3.0), pose(rot_z(0.8), {2, 2, -1}));
  expect_pose_near(history.at(4.0), pose(rot_z(1.2), {2, 4, -1}));
  EXPECT_EQ(history.oldest_s(), 1.0);
  EXPECT_EQ(history.newest_s(), 4.0);
}

TEST(PoseHistory, OutsideTheSpanIsAnErrorBeyondTheTolerance) {
  PoseHistory history(16, 0.05);
  push_one(history, 1.0, pose(rot_z(0.1), {1, 0, 0}));
  push_one(history, 2.0, pose(rot_z(0.2), {2, 0, 0}));
  // Within tolerance: the end sample itself, never an extrapolation.
  expect_pose_near(history.at(0.96), pose(rot_z(0.1), {1, 0, 0}));
  expect_pose_near(history.at(2.04), pose(rot_z(0.2), {2, 0, 0}));
  try {
    history.at(0.9);
    FAIL() << "expected an error";
  } catch (const Error& error) {
    EXPECT_EQ(error.status(), Status::kOutOfRange);
  }
  EXPECT_THROW(history.at(2.1), Error);
  EXPECT_THROW(history.at(std::nan("")), Error);
}

TEST(PoseHistory, RejectsNonIncreasingTimesAndLeavesStateIntact) {
  PoseHistory history(16, 0.0);
  push_one(history, 1.0, SE3::identity());
  double T[16];
  SE3::identity().to_row_major(T);
  EXPECT_EQ(status_of_push(history, 1.0, T), Status::kNotIncreasing);
  EXPECT_EQ(status_of_push(history, 0.5, T), Status::kNotIncreasing);
  EXPECT_EQ(status_of_push(history, std::nan(""), T), Status::kNonFinite);
  EXPECT_EQ(history.size(), 1u);

  // A batch whose third sample is bad changes nothing.
  const double times[3] = {2.0, 3.0, 2.5};
  double poses[48];
  for (int i = 0; i < 3; ++i) SE3::identity().to_row_major(poses + 16 * i);
  EXPECT_THROW(history.push(times, poses, 3), Error);
  EXPECT_EQ(history.size(), 1u);
  EXPECT_EQ(history.newest_s(), 1.0);
}

TEST(PoseHistory, RejectsInvalidPoses) {
  PoseHistory history(16, 0.0);
  double T[16];
  SE3::identity().to_row_major(T);
  T[0] = 2.0;
  EXPECT_EQ(status_of_push(history, 1.0, T), Status::kNotRotation);
  EXPECT_EQ(history.size(), 0u);
}

TEST(PoseHistory, DropsTheOldestWhenFull) {
  PoseHistory history(3, 0.0);
  for (int i = 0; i < 5; ++i) push_one(history, i, pose(Eigen::Matrix3d::Identity(), {double(i), 0, 0}));
  EXPECT_EQ(history.size(), 3u);
  EXPECT_EQ(history.oldest_s(), 2.0);
  EXPECT_THROW(history.at(1.5), Error);
  expect_pose_near(history.at(3.5), pose(Eigen::Matrix3d::Identity(), {3.5, 0, 0}));
}

TEST(PoseHistory, EmptyAndBadConstruction) {
  PoseHistory history(4, 0.0);
  try {
    history.at(0.0);
    FAIL();
  } catch (const Error& error) {
    EXPECT_EQ(error.status(), Status::kEmpty);
  }
  EXPECT_THROW(PoseHistory(1, 0.0), Error);
  EXPECT_THROW(PoseHistory(8, -1.0), Error);
  EXPECT_THROW(PoseHistory(8, INFINITY), Error);
}

}  // namespace
}  // namespace diffwam::test
