// Lifts a one-pose proposal through the installed library's C ABI and its C++ API; exits 0 only
// if both give the expected world pose.
#include <cmath>
#include <cstdio>

#include <diffwam/c_api.h>
#include <diffwam/se3.hpp>

int main() {
  const double I[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  double T_w_b[16] = {1, 0, 0, 5, 0, 1, 0, -2, 0, 0, 1, -10, 0, 0, 0, 1};
  double T_w_ck[16], T_w_bk[16], yaw = 1.0;
  const int status = dwm_lift_proposal(T_w_b, I, I, 1, T_w_ck, T_w_bk, &yaw);
  if (status != DWM_OK) {
    std::printf("lift failed: %s\n", dwm_last_error());
    return 1;
  }
  const diffwam::SE3 cpp = diffwam::SE3::from_row_major(T_w_b) * diffwam::SE3::identity();
  const bool ok = T_w_bk[3] == 5.0 && T_w_bk[7] == -2.0 && T_w_bk[11] == -10.0 && yaw == 0.0 &&
                  cpp.p.x() == 5.0 && dwm_abi_version() == DWM_ABI_VERSION;
  std::printf("diffwam_core %s consumer: %s\n", dwm_version(), ok ? "ok" : "MISMATCH");
  return ok ? 0 : 1;
}
