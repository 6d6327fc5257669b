// The C ABI of capture-time lifting (eq:world_transform, eq:body_transform).
#include "c_api/abi.hpp"

#include "diffwam/lifting.hpp"

using namespace diffwam::abi;  // NOLINT: the ABI layer's own helpers

extern "C" {

int dwm_lift_proposal(const double* T_w_b_capture, const double* T_b_c, const double* T_cn_ck,
                      size_t n, double* T_w_ck, double* T_w_bk, double* yaw_ned) {
  return guarded("dwm_lift_proposal", [&] {
    require(T_w_b_capture, "T_w_b_capture");
    require(T_b_c, "T_b_c");
    require(T_cn_ck, "T_cn_ck");
    require(T_w_ck, "T_w_ck");
    require(T_w_bk, "T_w_bk");
    require(yaw_ned, "yaw_ned");
    diffwam::lift_proposal(T_w_b_capture, T_b_c, T_cn_ck, n, T_w_ck, T_w_bk, yaw_ned);
  });
}

int dwm_lifter_create(const double* T_b_c, dwm_lifter** out) {
  return guarded("dwm_lifter_create", [&] {
    require(T_b_c, "T_b_c");
    require(out, "out");
    *out = new dwm_lifter{diffwam::Lifter(T_b_c)};
  });
}

void dwm_lifter_destroy(dwm_lifter* lifter) { delete lifter; }

int dwm_lifter_lift(const dwm_lifter* lifter, const double* T_w_b_capture, const double* T_cn_ck, size_t n,
                    double* out) {
  return guarded("dwm_lifter_lift", [&] {
    require(lifter, "lifter");
    require(T_w_b_capture, "T_w_b_capture");
    require(T_cn_ck, "T_cn_ck");
    require(out, "out");
    if (n == 0 || n > diffwam::kMaxProposalPoses) {  // before any pointer arithmetic on out
      throw diffwam::Error(diffwam::Status::kInvalidSize, "proposal has " + std::to_string(n) + " poses; expected 1 to " +
                                                   std::to_string(diffwam::kMaxProposalPoses));
    }
    lifter->lifter.lift(T_w_b_capture, T_cn_ck, n, out, out + 16 * n, out + 32 * n);
  });
}

}  // extern "C"
