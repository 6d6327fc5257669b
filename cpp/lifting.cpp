#include "diffwam/lifting.hpp"

#include <algorithm>
#include <sstream>

#include "diffwam/error.hpp"

namespace diffwam {

Lifter::Lifter(const double* T_b_c)
    : B_T_C_(pose_from_row_major(T_b_c, "camera-to-body extrinsic B_T_C")), C_T_B_(B_T_C_.inverse()) {}

void Lifter::lift(const double* T_w_b_capture, const double* T_cn_ck, std::size_t n, double* T_w_ck,
                  double* T_w_bk, double* yaw_ned_rad) const {
  if (n == 0 || n > kMaxProposalPoses) {
    std::ostringstream message;
    message << "proposal has " << n << " poses; expected 1 to " << kMaxProposalPoses;
    throw Error(Status::kInvalidSize, message.str());
  }
  const SE3 W_T_B = pose_from_row_major(T_w_b_capture, "capture-time body pose W_T_B(t_n)");
  check_poses(T_cn_ck, n, kRotationTolerance, "proposal pose Cn_T_Ck");
  const SE3 first = SE3::from_row_major(T_cn_ck);
  const double first_error = std::max((first.R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff(),
                                      first.p.cwiseAbs().maxCoeff());
  if (first_error > kRotationTolerance) {
    std::ostringstream message;
    message << "proposal pose k = 0 must be the identity (Cn_T_C0 = I); max error " << first_error;
    throw Error(Status::kInvalidArgument, message.str());
  }

  const SE3 W_T_Cn = W_T_B * B_T_C_;
  for (std::size_t k = 0; k < n; ++k) {
    const SE3 W_T_Ck = W_T_Cn * SE3::from_row_major(T_cn_ck + 16 * k);  // eq:world_transform
    const SE3 W_T_Bk = W_T_Ck * C_T_B_;                                // eq:body_transform
    W_T_Ck.to_row_major(T_w_ck + 16 * k);
    W_T_Bk.to_row_major(T_w_bk + 16 * k);
    yaw_ned_rad[k] = yaw_ned(W_T_Bk.R);
  }
}

void lift_proposal(const double* T_w_b_capture, const double* T_b_c, const double* T_cn_ck,
                   std::size_t n, double* T_w_ck, double* T_w_bk, double* yaw_ned_rad) {
  Lifter(T_b_c).lift(T_w_b_capture, T_cn_ck, n, T_w_ck, T_w_bk, yaw_ned_rad);
}

}  // namespace diffwam
