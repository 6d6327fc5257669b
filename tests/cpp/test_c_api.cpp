// The ABI's contract: statuses, messages, NULL handling, no output written on failure.
#include <cmath>
#include <cstring>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include "diffwam/c_api.h"

namespace {

const double kIdentity[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};

TEST(CApi, VersionAndNames) {
  EXPECT_EQ(dwm_abi_version(), DWM_ABI_VERSION);
  EXPECT_STREQ(dwm_status_name(DWM_E_NON_FINITE), "DWM_E_NON_FINITE");
  EXPECT_STREQ(dwm_status_name(12345), "unknown status");
  EXPECT_EQ(dwm_noop(), DWM_OK);
}

TEST(CApi, FailureSetsMessageAndWritesNoOutput) {
  double bad[16];
  std::memcpy(bad, kIdentity, sizeof bad);
  bad[7] = NAN;
  double out[16];
  for (double& v : out) v = 42.0;
  EXPECT_EQ(dwm_se3_compose(kIdentity, bad, out), DWM_E_NON_FINITE);
  EXPECT_NE(std::string(dwm_last_error()).find("T_b_c"), std::string::npos) << dwm_last_error();
  for (double v : out) EXPECT_EQ(v, 42.0);
}

TEST(CApi, LastErrorIsPerThread) {
  double out[16];
  ASSERT_EQ(dwm_se3_inverse(nullptr, out), DWM_E_NULL_POINTER);
  const std::string here = dwm_last_error();
  std::string there;
  std::thread other([&] {
    double bad[16];
    std::memcpy(bad, kIdentity, sizeof bad);
    bad[0] = 3.0;
    dwm_se3_inverse(bad, out);
    there = dwm_last_error();
  });
  other.join();
  EXPECT_NE(here.find("T_a_b is NULL"), std::string::npos) << here;
  EXPECT_NE(there.find("not orthonormal"), std::string::npos) << there;
  EXPECT_EQ(std::string(dwm_last_error()), here);  // the other thread's failure did not touch ours
}

TEST(CApi, NullPointersAreStatuses) {
  double out[16];
  EXPECT_EQ(dwm_se3_compose(nullptr, kIdentity, out), DWM_E_NULL_POINTER);
  EXPECT_EQ(dwm_se3_inverse(kIdentity, nullptr), DWM_E_NULL_POINTER);
  EXPECT_EQ(dwm_pose_history_at(nullptr, 0.0, out), DWM_E_NULL_POINTER);
  EXPECT_EQ(dwm_lift_proposal(kIdentity, kIdentity, nullptr, 1, out, out, out), DWM_E_NULL_POINTER);
  dwm_pose_history_destroy(nullptr);  // allowed
}

TEST(CApi, QuaternionRoundTripAndNormalisation) {
  const double q_in[4] = {2.0, 0.0, 0.0, 2.0};  // 90 deg about z, not normalised
  double R[9], q[4];
  ASSERT_EQ(dwm_so3_from_quaternion(q_in, R), DWM_OK);
  EXPECT_NEAR(R[1], -1.0, 1e-15);  // R(0,1) = -sin 90
  EXPECT_NEAR(R[3], 1.0, 1e-15);
  ASSERT_EQ(dwm_so3_to_quaternion(R, q), DWM_OK);
  EXPECT_NEAR(q[0], std::sqrt(0.5), 1e-15);
  EXPECT_NEAR(q[3], std::sqrt(0.5), 1e-15);
  const double zero[4] = {0, 0, 0, 0};
  EXPECT_EQ(dwm_so3_from_quaternion(zero, R), DWM_E_INVALID_ARGUMENT);
  const double negative_w[4] = {-1, 0, 0, 0};
  ASSERT_EQ(dwm_so3_from_quaternion(negative_w, R), DWM_OK);
  ASSERT_EQ(dwm_so3_to_quaternion(R, q), DWM_OK);
  EXPECT_EQ(q[0], 1.0);  // canonical sign, w >= 0
}

TEST(CApi, PoseHistoryHandle) {
  dwm_pose_history* history = nullptr;
  EXPECT_EQ(dwm_pose_history_create(1, 0.0, &history), DWM_E_INVALID_SIZE);
  EXPECT_EQ(history, nullptr);
  ASSERT_EQ(dwm_pose_history_create(8, 0.01, &history), DWM_OK);
  double t_oldest = 0, t_newest = 0;
  EXPECT_EQ(dwm_pose_history_span(history, &t_oldest, &t_newest), DWM_E_EMPTY);
  double poses[32];
  std::memcpy(poses, kIdentity, sizeof kIdentity);
  std::memcpy(poses + 16, kIdentity, sizeof kIdentity);
  poses[16 + 3] = 4.0;
  const double times[2] = {10.0, 12.0};
  ASSERT_EQ(dwm_pose_history_push(history, times, poses, 2), DWM_OK);
  double T[16];
  ASSERT_EQ(dwm_pose_history_at(history, 11.5, T), DWM_OK);
  EXPECT_DOUBLE_EQ(T[3], 3.0);
  EXPECT_EQ(dwm_pose_history_at(history, 13.0, T), DWM_E_OUT_OF_RANGE);
  EXPECT_NE(std::string(dwm_last_error()).find("outside the pose history"), std::string::npos);
  size_t n = 0;
  ASSERT_EQ(dwm_pose_history_size(history, &n), DWM_OK);
  EXPECT_EQ(n, 2u);
  ASSERT_EQ(dwm_pose_history_span(history, &t_oldest, &t_newest), DWM_OK);
  EXPECT_EQ(t_oldest, 10.0);
  EXPECT_EQ(t_newest, 12.0);
  ASSERT_EQ(dwm_pose_history_clear(history), DWM_OK);
  ASSERT_EQ(dwm_pose_history_size(history, &n), DWM_OK);
  EXPECT_EQ(n, 0u);
  dwm_pose_history_destroy(history);
}

TEST(CApi, InterpolateAndYaw) {
  double T1[16];
  std::memcpy(T1, kIdentity, sizeof T1);
  T1[3] = 2.0;
  double T[16];
  ASSERT_EQ(dwm_se3_interpolate(kIdentity, T1, 0.25, T), DWM_OK);
  EXPECT_DOUBLE_EQ(T[3], 0.5);
  EXPECT_EQ(dwm_se3_interpolate(kIdentity, T1, 1.5, T), DWM_E_INVALID_ARGUMENT);
  double yaw = 1.0;
  ASSERT_EQ(dwm_se3_yaw_ned(kIdentity, &yaw), DWM_OK);
  EXPECT_EQ(yaw, 0.0);
}

TEST(CApi, LifterEqualsPerCallLiftingAndChecksItsInputs) {
  double T_b_c[16], T_w_b[16], proposal[32];
  std::memcpy(T_b_c, kIdentity, sizeof T_b_c);
  T_b_c[3] = 0.1;  // a lever arm
  std::memcpy(T_w_b, kIdentity, sizeof T_w_b);
  T_w_b[7] = -3.0;
  std::memcpy(proposal, kIdentity, sizeof kIdentity);
  std::memcpy(proposal + 16, kIdentity, sizeof kIdentity);
  proposal[16 + 11] = 2.0;
  dwm_lifter* lifter = nullptr;
  ASSERT_EQ(dwm_lifter_create(T_b_c, &lifter), DWM_OK);
  double block[66], T_w_ck[32], T_w_bk[32], yaw[2];
  ASSERT_EQ(dwm_lifter_lift(lifter, T_w_b, proposal, 2, block), DWM_OK);
  ASSERT_EQ(dwm_lift_proposal(T_w_b, T_b_c, proposal, 2, T_w_ck, T_w_bk, yaw), DWM_OK);
  for (int i = 0; i < 32; ++i) {
    EXPECT_EQ(block[i], T_w_ck[i]);
    EXPECT_EQ(block[32 + i], T_w_bk[i]);
  }
  EXPECT_EQ(block[64], yaw[0]);
  EXPECT_EQ(block[65], yaw[1]);
  EXPECT_EQ(dwm_lifter_lift(lifter, T_w_b, proposal, 0, block), DWM_E_INVALID_SIZE);
  dwm_lifter_destroy(lifter);
  double reflection[16];
  std::memcpy(reflection, kIdentity, sizeof reflection);
  reflection[0] = -1.0;
  dwm_lifter* bad = nullptr;
  EXPECT_EQ(dwm_lifter_create(reflection, &bad), DWM_E_NOT_ROTATION);
  EXPECT_EQ(bad, nullptr);
  dwm_lifter_destroy(nullptr);
}

TEST(CApi, ReferenceHandleAndPropagation) {
  const double t[3] = {0.0, 1.0, 2.0};
  const double p[9] = {0, 0, 0, 1, 0, 0, 2, 0, 0};
  const double yaw[3] = {0.0, 0.0, 0.0};
  dwm_reference* reference = nullptr;
  ASSERT_EQ(dwm_reference_create_cubic_spline(t, p, yaw, 3, &reference), DWM_OK);
  double start = -1, expiry = -1;
  ASSERT_EQ(dwm_reference_span(reference, &start, &expiry), DWM_OK);
  EXPECT_EQ(start, 0.0);
  EXPECT_EQ(expiry, 2.0);
  double sample[DWM_SAMPLE_SIZE];
  ASSERT_EQ(dwm_reference_evaluate(reference, 1.5, sample), DWM_OK);
  EXPECT_NEAR(sample[0], 1.5, 1e-15);
  EXPECT_NEAR(sample[3], 1.0, 1e-15);
  EXPECT_EQ(dwm_reference_evaluate(reference, 2.5, sample), DWM_E_OUT_OF_RANGE);
  EXPECT_EQ(dwm_reference_evaluate(nullptr, 1.0, sample), DWM_E_NULL_POINTER);

  dwm_reference* faster = nullptr;
  EXPECT_EQ(dwm_reference_retime(reference, -2.0, &faster), DWM_E_INVALID_ARGUMENT);
  EXPECT_EQ(faster, nullptr);
  dwm_reference* joined = nullptr;
  const dwm_continuity_tolerance tolerance{1e-6, 1e-6, 1e-6, 1e-6, 1e-6};
  EXPECT_EQ(dwm_reference_concatenate(reference, reference, &tolerance, &joined), DWM_E_DISCONTINUOUS);
  EXPECT_NE(std::string(dwm_last_error()).find("not where the first expires"), std::string::npos);
  const dwm_continuity_tolerance negative{-1.0, 1e-6, 1e-6, 1e-6, 1e-6};
  EXPECT_EQ(dwm_reference_concatenate(reference, reference, &negative, &joined), DWM_E_INVALID_ARGUMENT);

  const double omega[3] = {2, 2, 2}, zeta[3] = {0.8, 0.8, 0.8}, lag[3] = {0.1, 0.1, 0.1}, q[3] = {0, 0, 0};
  dwm_tracking_model model;
  ASSERT_EQ(dwm_tracking_model_second_order(omega, zeta, lag, q, &model), DWM_OK);
  EXPECT_EQ(model.error_dynamics[0][1], 1.0);
  EXPECT_NEAR(model.error_dynamics[0][6], -40.0, 1e-12);  // -omega^2 / lag
  double s[9] = {1.0, 0, 0, 1.0, 0, 0, 0, 0, 0}, P[81] = {0}, s_out[9], P_out[81];
  ASSERT_EQ(dwm_propagate_state(reference, &model, 1.0, s, P, 0.5, s_out, P_out), DWM_OK);
  EXPECT_NEAR(s_out[0], 1.5, 1e-12);  // on the reference at t = 1.5
  EXPECT_EQ(dwm_propagate_state(reference, &model, 1.0, s, P, 1.5, s_out, P_out), DWM_E_OUT_OF_RANGE);
  dwm_reference_destroy(reference);
}

}  // namespace
