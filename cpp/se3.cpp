#include "diffwam/se3.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>

#include "diffwam/error.hpp"

namespace diffwam {
namespace {

std::string describe(const char* what, const std::string& problem) {
  return std::string(what) + ": " + problem;
}

void throw_first_non_finite(const double* values, int count, const char* what) {
  for (int i = 0; i < count; ++i) {
    if (!std::isfinite(values[i])) {
      std::ostringstream message;
      message << "element " << i << " is " << values[i] << " (NaN or Inf)";
      throw Error(Status::kNonFinite, describe(what, message.str()));
    }
  }
}

// |x| <= DBL_MAX is false exactly for NaN and +-Inf, and vectorises, unlike std::isfinite.
bool all_finite(const double* values, int count) {
  bool finite = true;
  for (int i = 0; i < count; ++i) finite &= std::abs(values[i]) <= std::numeric_limits<double>::max();
  return finite;
}

void check_tolerance(double tolerance) {
  if (!(std::isfinite(tolerance) && tolerance > 0.0 && tolerance <= 0.1)) {
    std::ostringstream message;
    message << "rotation tolerance " << tolerance << " outside (0, 0.1]";
    throw Error(Status::kInvalidArgument, message.str());
  }
}

// det R by the triple product r0 . (r1 x r2) of its rows.
double determinant(const double* r0, const double* r1, const double* r2) {
  return r0[0] * (r1[1] * r2[2] - r1[2] * r2[1]) - r0[1] * (r1[0] * r2[2] - r1[2] * r2[0]) +
         r0[2] * (r1[0] * r2[1] - r1[1] * r2[0]);
}

// What the checks measure of a row-major 3x3 rotation R whose rows are `row_stride` apart.
struct RotationMeasures {
  double orthonormality_error;  // max |(R^T R - I)_ij|
  double determinant;
};

RotationMeasures measure_rotation(const double* R, int row_stride) {
  const double* r0 = R;
  const double* r1 = R + row_stride;
  const double* r2 = R + 2 * row_stride;
  double error = 0.0;
  for (int i = 0; i < 3; ++i) {
    for (int j = i; j < 3; ++j) {  // R^T R is symmetric: the upper triangle is all of it
      const double dot = r0[i] * r0[j] + r1[i] * r1[j] + r2[i] * r2[j];
      error = std::max(error, std::abs(dot - (i == j ? 1.0 : 0.0)));
    }
  }
  return {error, determinant(r0, r1, r2)};
}

void check_rotation_measures(const RotationMeasures& measures, double tolerance, const char* what) {
  if (measures.orthonormality_error > tolerance) {
    std::ostringstream message;
    message << "rotation is not orthonormal: max|R^T R - I| = " << measures.orthonormality_error
            << " > tolerance " << tolerance;
    throw Error(Status::kNotRotation, describe(what, message.str()));
  }
  if (measures.determinant < 0.0) {
    throw Error(Status::kNotRotation, describe(what, "rotation is a reflection (det R = -1)"));
  }
}

// Unit quaternion with w >= 0 (the same rotation as q, on the short arc).
Eigen::Quaterniond canonical(const Eigen::Quaterniond& q) {
  return q.w() < 0.0 ? Eigen::Quaterniond(-q.coeffs()) : q;
}

}  // namespace

namespace {

// The whole pose check without branches or messages: the fast path of check_pose(s). Every one
// of the 16 entries enters a comparison that NaN or Inf fails, so no separate finiteness pass.
bool pose_is_valid(const double* T, double tolerance) {
  bool ok = (std::abs(T[12]) <= tolerance) & (std::abs(T[13]) <= tolerance) &
            (std::abs(T[14]) <= tolerance) & (std::abs(T[15] - 1.0) <= tolerance) &
            (std::abs(T[3]) <= kMaxTranslationM) & (std::abs(T[7]) <= kMaxTranslationM) &
            (std::abs(T[11]) <= kMaxTranslationM);
  const double* r0 = T;
  const double* r1 = T + 4;
  const double* r2 = T + 8;
  for (int i = 0; i < 3; ++i) {
    for (int j = i; j < 3; ++j) {
      const double dot = r0[i] * r0[j] + r1[i] * r1[j] + r2[i] * r2[j];
      ok &= std::abs(dot - (i == j ? 1.0 : 0.0)) <= tolerance;
    }
  }
  return ok & (determinant(r0, r1, r2) >= 0.0);
}

// Throws the error of the first failing check, in the order the header documents.
void diagnose_pose(const double* T, double tolerance, const char* what) {
  if (!all_finite(T, 16)) throw_first_non_finite(T, 16, what);
  const double bottom_row_error = std::max(std::max(std::abs(T[12]), std::abs(T[13])),
                                           std::max(std::abs(T[14]), std::abs(T[15] - 1.0)));
  if (bottom_row_error > tolerance) {
    std::ostringstream message;
    message << "bottom row of the 4x4 transform is not (0, 0, 0, 1): max error "
            << bottom_row_error;
    throw Error(Status::kNotRotation, describe(what, message.str()));
  }
  check_rotation_measures(measure_rotation(T, 4), tolerance, what);
  const double largest_translation =
      std::max(std::max(std::abs(T[3]), std::abs(T[7])), std::abs(T[11]));
  if (largest_translation > kMaxTranslationM) {
    std::ostringstream message;
    message << "translation component " << largest_translation << " m exceeds "
            << kMaxTranslationM << " m";
    throw Error(Status::kInvalidArgument, describe(what, message.str()));
  }
  throw Error(Status::kInternal, describe(what, "pose check disagrees with its diagnosis"));
}

}  // namespace

void check_pose(const double* T, double tolerance, const char* what) {
  check_tolerance(tolerance);
  if (!pose_is_valid(T, tolerance)) diagnose_pose(T, tolerance, what);
}

void check_poses(const double* T, std::size_t n, double tolerance, const char* what) {
  check_tolerance(tolerance);
  for (std::size_t k = 0; k < n; ++k) {
    if (pose_is_valid(T + 16 * k, tolerance)) continue;
    try {
      diagnose_pose(T + 16 * k, tolerance, what);
    } catch (const Error& error) {
      // Only a failure pays for formatting the index.
      throw Error(error.status(), std::string(error.what()) + " (k = " + std::to_string(k) + ")");
    }
  }
}

void check_rotation(const double* R, double tolerance, const char* what) {
  check_tolerance(tolerance);
  if (!all_finite(R, 9)) throw_first_non_finite(R, 9, what);
  check_rotation_measures(measure_rotation(R, 3), tolerance, what);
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
    throw Error(Status::kInvalidArgument, message.str());
  }
  if (alpha == 0.0) return T0;
  if (alpha == 1.0) return T1;
  const Eigen::Vector3d omega = so3_log(T0.R.transpose() * T1.R);
  return SE3{T0.R * so3_exp(alpha * omega), (1.0 - alpha) * T0.p + alpha * T1.p};
}

}  // namespace diffwam
