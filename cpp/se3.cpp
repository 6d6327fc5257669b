#include "diffwam/se3.hpp"

#include <cmath>
#include <sstream>
#include <string>

#include "diffwam/error.hpp"

namespace diffwam {
namespace {

std::string describe(const char* what, const std::string& problem) {
  return std::string(what) + ": " + problem;
}

void check_finite(const double* values, int count, const char* what) {
  for (int i = 0; i < count; ++i) {
    if (!std::isfinite(values[i])) {
      std::ostringstream message;
      message << "element " << i << " is " << values[i] << " (NaN or Inf)";
      throw Error(DWM_E_NON_FINITE, describe(what, message.str()));
    }
  }
}

void check_tolerance(double tolerance) {
  if (!(std::isfinite(tolerance) && tolerance > 0.0 && tolerance <= 0.1)) {
    std::ostringstream message;
    message << "rotation tolerance " << tolerance << " outside (0, 0.1]";
    throw Error(DWM_E_INVALID_ARGUMENT, message.str());
  }
}

void check_rotation_matrix(const Eigen::Matrix3d& R, double tolerance, const char* what) {
  const double orthonormality_error =
      (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (orthonormality_error > tolerance) {
    std::ostringstream message;
    message << "rotation is not orthonormal: max|R^T R - I| = " << orthonormality_error
            << " > tolerance " << tolerance;
    throw Error(DWM_E_NOT_ROTATION, describe(what, message.str()));
  }
  if (R.determinant() < 0.0) {
    throw Error(DWM_E_NOT_ROTATION, describe(what, "rotation is a reflection (det R = -1)"));
  }
}

// Unit quaternion with w >= 0 (the same rotation as q, on the short arc).
Eigen::Quaterniond canonical(const Eigen::Quaterniond& q) {
  return q.w() < 0.0 ? Eigen::Quaterniond(-q.coeffs()) : q;
}

}  // namespace

SE3 SE3::from_row_major(const double* T) {
  const Eigen::Map<const Matrix4RowMajor> M(T);
  return SE3{M.topLeftCorner<3, 3>(), M.topRightCorner<3, 1>()};
}

void SE3::to_row_major(double* T) const {
  Eigen::Map<Matrix4RowMajor> M(T);
  M.topLeftCorner<3, 3>() = R;
  M.topRightCorner<3, 1>() = p;
  M.row(3) << 0.0, 0.0, 0.0, 1.0;
}

void check_pose(const double* T, double tolerance, const char* what) {
  check_tolerance(tolerance);
  check_finite(T, 16, what);
  const Eigen::Map<const Matrix4RowMajor> M(T);
  const double bottom_row_error =
      (M.row(3) - Eigen::RowVector4d(0.0, 0.0, 0.0, 1.0)).cwiseAbs().maxCoeff();
  if (bottom_row_error > tolerance) {
    std::ostringstream message;
    message << "bottom row of the 4x4 transform is not (0, 0, 0, 1): max error "
            << bottom_row_error;
    throw Error(DWM_E_NOT_ROTATION, describe(what, message.str()));
  }
  check_rotation_matrix(M.topLeftCorner<3, 3>(), tolerance, what);
  const double largest_translation = M.topRightCorner<3, 1>().cwiseAbs().maxCoeff();
  if (largest_translation > DWM_MAX_TRANSLATION_M) {
    std::ostringstream message;
    message << "translation component " << largest_translation << " m exceeds "
            << DWM_MAX_TRANSLATION_M << " m";
    throw Error(DWM_E_INVALID_ARGUMENT, describe(what, message.str()));
  }
}

void check_poses(const double* T, std::size_t n, double tolerance, const char* what) {
  for (std::size_t k = 0; k < n; ++k) {
    try {
      check_pose(T + 16 * k, tolerance, what);
    } catch (const Error& error) {
      // Only a failure pays for formatting the index.
      throw Error(error.status(), std::string(error.what()) + " (k = " + std::to_string(k) + ")");
    }
  }
}

void check_rotation(const double* R, double tolerance, const char* what) {
  check_tolerance(tolerance);
  check_finite(R, 9, what);
  check_rotation_matrix(Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R),
                        tolerance, what);
}

SE3 pose_from_row_major(const double* T, const char* what, double tolerance) {
  check_pose(T, tolerance, what);
  return SE3::from_row_major(T);
}

Eigen::Matrix3d so3_exp(const Eigen::Vector3d& omega) {
  const double angle = omega.norm();
  if (angle < 1e-300) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(angle, omega / angle).toRotationMatrix();
}

Eigen::Vector3d so3_log(const Eigen::Matrix3d& R) {
  const Eigen::Quaterniond q = canonical(Eigen::Quaterniond(R).normalized());
  const double sin_half = q.vec().norm();
  if (sin_half < 1e-300) return Eigen::Vector3d::Zero();
  // atan2 keeps full precision at small angles, where acos(w) would not.
  const double angle = 2.0 * std::atan2(sin_half, q.w());
  return q.vec() * (angle / sin_half);
}

SE3 interpolate(const SE3& T0, const SE3& T1, double alpha) {
  if (!(alpha >= 0.0 && alpha <= 1.0)) {
    std::ostringstream message;
    message << "interpolation fraction " << alpha << " outside [0, 1]";
    throw Error(DWM_E_INVALID_ARGUMENT, message.str());
  }
  if (alpha == 0.0) return T0;
  if (alpha == 1.0) return T1;
  const Eigen::Vector3d omega = so3_log(T0.R.transpose() * T1.R);
  return SE3{T0.R * so3_exp(alpha * omega), (1.0 - alpha) * T0.p + alpha * T1.p};
}

double yaw_ned(const Eigen::Matrix3d& R_w_b) { return std::atan2(R_w_b(1, 0), R_w_b(0, 0)); }

}  // namespace diffwam
