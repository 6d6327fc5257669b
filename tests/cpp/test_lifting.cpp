#include <vector>

#include <gtest/gtest.h>

#include "diffwam/error.hpp"
#include "diffwam/lifting.hpp"
#include "test_helpers.hpp"

namespace diffwam::test {
namespace {

struct Lifted {
  std::vector<SE3> W_T_C;
  std::vector<SE3> W_T_B;
  std::vector<double> yaw;
};

Lifted lift(const SE3& W_T_B, const SE3& B_T_C, const std::vector<SE3>& proposal) {
  std::vector<double> in(16 * proposal.size()), out_c(in.size()), out_b(in.size());
  std::vector<double> yaw(proposal.size());
  for (std::size_t k = 0; k < proposal.size(); ++k) proposal[k].to_row_major(in.data() + 16 * k);
  double wb[16], bc[16];
  W_T_B.to_row_major(wb);
  B_T_C.to_row_major(bc);
  lift_proposal(wb, bc, in.data(), proposal.size(), out_c.data(), out_b.data(), yaw.data());
  Lifted result;
  for (std::size_t k = 0; k < proposal.size(); ++k) {
    result.W_T_C.push_back(SE3::from_row_major(out_c.data() + 16 * k));
    result.W_T_B.push_back(SE3::from_row_major(out_b.data() + 16 * k));
  }
  result.yaw = yaw;
  return result;
}

const Eigen::Matrix3d I3 = Eigen::Matrix3d::Identity();

TEST(Lifting, IdentityEverywhere) {
  const Lifted out = lift(SE3::identity(), SE3::identity(), {SE3::identity(), pose(I3, {1, 2, 3})});
  expect_pose_near(out.W_T_C[1], pose(I3, {1, 2, 3}));
  expect_pose_near(out.W_T_B[1], pose(I3, {1, 2, 3}));
  EXPECT_EQ(out.yaw[0], 0.0);
}

TEST(Lifting, ForwardCameraMovesTheBodyAlongItsHeading) {
  const SE3 B_T_C = pose(R_b_c_forward(), {0, 0, 0});
  // Vehicle at (10, 20, -5) NED facing east (yaw +90 deg); the camera moves 2 m along its z.
  const SE3 W_T_B = pose(rot_z(kPi / 2), {10, 20, -5});
  const Lifted out = lift(W_T_B, B_T_C, {SE3::identity(), pose(I3, {0, 0, 2})});
  expect_pose_near(out.W_T_B[0], W_T_B);
  expect_pose_near(out.W_T_B[1], pose(rot_z(kPi / 2), {10, 22, -5}));
  EXPECT_NEAR(out.yaw[1], kPi / 2, 1e-15);
  // The camera frame itself is the body frame rotated into RDF.
  expect_pose_near(out.W_T_C[1], pose(rot_z(kPi / 2) * R_b_c_forward(), {10, 22, -5}));
}

TEST(Lifting, CameraYawAboutItsDownAxisYawsTheBody) {
  const SE3 B_T_C = pose(R_b_c_forward(), {0, 0, 0});
  const Lifted out = lift(SE3::identity(), B_T_C, {SE3::identity(), pose(rot_y(0.5), {0, 0, 0})});
  expect_pose_near(out.W_T_B[1], pose(rot_z(0.5), {0, 0, 0}));
  EXPECT_NEAR(out.yaw[1], 0.5, 1e-15);
}

TEST(Lifting, CameraPitchedDown30Degrees) {
  // Nose-down pitch is negative about body y (FRD): the optical axis points forward and down.
  const SE3 B_T_C = pose(rot_y(-kPi / 6) * R_b_c_forward(), {0, 0, 0});
  const SE3 W_T_B = pose(I3, {0, 0, -10});
  const Lifted out = lift(W_T_B, B_T_C, {SE3::identity(), pose(I3, {0, 0, 1})});
  // One metre along the optical axis: cos 30 north and sin 30 down (down is +z in NED).
  expect_pose_near(out.W_T_B[1], pose(I3, {std::cos(kPi / 6), 0, -10 + 0.5}));
  EXPECT_NEAR(out.yaw[1], 0.0, 1e-15);
}

TEST(Lifting, LeverArmMakesAnInPlaceCameraYawMoveTheBody) {
  // Camera 0.1 m ahead of and 0.05 m below the body origin; it yaws +90 deg about its own centre.
  const SE3 B_T_C = pose(R_b_c_forward(), {0.1, 0, 0.05});
  const Lifted out = lift(SE3::identity(), B_T_C, {SE3::identity(), pose(rot_y(kPi / 2), {0, 0, 0})});
  // Facing east now, the body origin lies 0.1 m behind (west of) the camera.
  expect_pose_near(out.W_T_B[1], pose(rot_z(kPi / 2), {0.1, -0.1, 0}));
  EXPECT_NEAR(out.yaw[1], kPi / 2, 1e-15);
  expect_pose_near(out.W_T_C[1].inverse() * out.W_T_B[1], B_T_C.inverse());
}

TEST(Lifting, RoundTripRecoversTheProposal) {
  const SE3 B_T_C = pose(rot_y(-0.2) * R_b_c_forward(), {0.12, -0.03, 0.04});
  const SE3 W_T_B = pose(rot_z(-2.2) * rot_y(0.05) * rot_x(-0.03), {5, -7, -12});
  std::vector<SE3> proposal{SE3::identity()};
  for (int k = 1; k < 39; ++k) proposal.push_back(pose(rot_y(0.02 * k) * rot_x(0.01 * k), {0.1 * k, 0.02 * k, 0.3 * k}));
  const Lifted out = lift(W_T_B, B_T_C, proposal);
  const SE3 W_T_Cn = W_T_B * B_T_C;
  for (int k = 0; k < 39; ++k) {
    expect_pose_near(W_T_Cn.inverse() * out.W_T_C[k], proposal[k]);
    expect_pose_near(out.W_T_B[k] * B_T_C, out.W_T_C[k]);
  }
}

Status status_of_lift(const double* wb, const double* bc, const std::vector<double>& in, std::size_t n) {
  std::vector<double> c(16 * std::max<std::size_t>(n, 1)), b(c.size()), yaw(std::max<std::size_t>(n, 1));
  try {
    lift_proposal(wb, bc, in.data(), n, c.data(), b.data(), yaw.data());
  } catch (const Error& error) {
    return error.status();
  }
  return Status::kOk;
}

TEST(Lifting, RejectsBadInputs) {
  double I[16];
  SE3::identity().to_row_major(I);
  std::vector<double> two(32);
  SE3::identity().to_row_major(two.data());
  SE3::identity().to_row_major(two.data() + 16);
  EXPECT_EQ(status_of_lift(I, I, two, 2), Status::kOk);
  EXPECT_EQ(status_of_lift(I, I, two, 0), Status::kInvalidSize);

  std::vector<double> bad = two;
  bad[16 + 3] = std::nan("");
  EXPECT_EQ(status_of_lift(I, I, bad, 2), Status::kNonFinite);
  bad = two;
  bad[16 + 0] = 1.5;
  EXPECT_EQ(status_of_lift(I, I, bad, 2), Status::kNotRotation);
  bad = two;
  bad[3] = 0.5;  // first pose not the identity
  EXPECT_EQ(status_of_lift(I, I, bad, 2), Status::kInvalidArgument);

  double bad_extrinsic[16];
  SE3::identity().to_row_major(bad_extrinsic);
  bad_extrinsic[0] = -1.0;  // a reflection
  EXPECT_EQ(status_of_lift(I, bad_extrinsic, two, 2), Status::kNotRotation);
}

}  // namespace
}  // namespace diffwam::test
