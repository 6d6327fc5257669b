// The C ABI of SE(3) / SO(3): checks, compose, inverse, interpolate, quaternions, NED yaw.
#include "c_api/abi.hpp"

#include "diffwam/se3.hpp"

using namespace diffwam::abi;  // NOLINT: the ABI layer's own helpers

extern "C" {

int dwm_se3_check(const double* T, size_t n, double tolerance) {
  return guarded("dwm_se3_check", [&] {
    require(T, "T");
    if (n == 0 || n > (size_t{1} << 24)) {
      throw diffwam::Error(diffwam::Status::kInvalidSize, "pose count " + std::to_string(n) + " outside [1, 2^24]");
    }
    diffwam::check_poses(T, n, tolerance, "T");
  });
}

int dwm_se3_compose(const double* T_a_b, const double* T_b_c, double* T_a_c) {
  return guarded("dwm_se3_compose", [&] {
    require(T_a_b, "T_a_b");
    require(T_b_c, "T_b_c");
    require(T_a_c, "T_a_c");
    const diffwam::SE3 a_b = diffwam::pose_from_row_major(T_a_b, "T_a_b");
    const diffwam::SE3 b_c = diffwam::pose_from_row_major(T_b_c, "T_b_c");
    (a_b * b_c).to_row_major(T_a_c);
  });
}

int dwm_se3_inverse(const double* T_a_b, double* T_b_a) {
  return guarded("dwm_se3_inverse", [&] {
    require(T_a_b, "T_a_b");
    require(T_b_a, "T_b_a");
    diffwam::pose_from_row_major(T_a_b, "T_a_b").inverse().to_row_major(T_b_a);
  });
}

int dwm_se3_interpolate(const double* T0, const double* T1, double alpha, double* T_out) {
  return guarded("dwm_se3_interpolate", [&] {
    require(T0, "T0");
    require(T1, "T1");
    require(T_out, "T_out");
    const diffwam::SE3 a = diffwam::pose_from_row_major(T0, "T0");
    const diffwam::SE3 b = diffwam::pose_from_row_major(T1, "T1");
    diffwam::interpolate(a, b, alpha).to_row_major(T_out);
  });
}

int dwm_so3_from_quaternion(const double* q_wxyz, double* R) {
  return guarded("dwm_so3_from_quaternion", [&] {
    require(q_wxyz, "q_wxyz");
    require(R, "R");
    for (int i = 0; i < 4; ++i) {
      if (!std::isfinite(q_wxyz[i])) {
        throw diffwam::Error(diffwam::Status::kNonFinite, "quaternion has a NaN or Inf component");
      }
    }
    Eigen::Quaterniond q(q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]);
    const double norm = q.norm();
    if (!(norm > 1e-12) || !std::isfinite(norm)) {
      throw diffwam::Error(diffwam::Status::kInvalidArgument,
                           "quaternion norm " + std::to_string(norm) + " cannot be normalised");
    }
    q.coeffs() /= norm;
    Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R_out(R);
    R_out = q.toRotationMatrix();
  });
}

int dwm_so3_to_quaternion(const double* R, double* q_wxyz) {
  return guarded("dwm_so3_to_quaternion", [&] {
    require(R, "R");
    require(q_wxyz, "q_wxyz");
    diffwam::check_rotation(R, diffwam::kRotationTolerance, "R");
    const Eigen::Matrix3d rotation = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R);
    Eigen::Quaterniond q(rotation);
    q.normalize();
    if (q.w() < 0.0) q.coeffs() = -q.coeffs();
    q_wxyz[0] = q.w();
    q_wxyz[1] = q.x();
    q_wxyz[2] = q.y();
    q_wxyz[3] = q.z();
  });
}

int dwm_se3_yaw_ned(const double* T_w_b, double* yaw_rad) {
  return guarded("dwm_se3_yaw_ned", [&] {
    require(T_w_b, "T_w_b");
    require(yaw_rad, "yaw_rad");
    *yaw_rad = diffwam::yaw_ned(diffwam::pose_from_row_major(T_w_b, "T_w_b").R);
  });
}

}  // extern "C"
