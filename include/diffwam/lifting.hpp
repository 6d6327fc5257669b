// Capture-time lifting of a proposal (paper eq:world_transform and eq:body_transform).
#pragma once

#include <cstddef>

#include "diffwam/se3.hpp"

namespace diffwam {

// Largest proposal the core accepts in one call (the paper's is 39 poses).
constexpr std::size_t kMaxProposalPoses = 4096;

// Lifting for one camera mounting: the extrinsic B_T_C is validated and inverted once (it is a
// calibration, fixed for a flight), then each proposal costs only its own checks and products.
class Lifter {
 public:
  explicit Lifter(const double* T_b_c);  // throws unless T_b_c is a valid pose
  // W_T_Ck = W_T_B(t_n) B_T_C Cn_T_Ck and W_T_Bk = W_T_Ck (B_T_C)^-1 for k < n, plus the yaw of
  // each W_T_Bk in NED. Arrays as in c_api.h. Validates every input before writing any output.
  void lift(const double* T_w_b_capture, const double* T_cn_ck, std::size_t n, double* T_w_ck, double* T_w_bk,
            double* yaw_ned_rad) const;

 private:
  SE3 B_T_C_;
  SE3 C_T_B_;
};

// The same with the extrinsic given per call.
void lift_proposal(const double* T_w_b_capture, const double* T_b_c, const double* T_cn_ck,
                   std::size_t n, double* T_w_ck, double* T_w_bk, double* yaw_ned_rad);

}  // namespace diffwam
