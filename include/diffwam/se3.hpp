// SO(3) / SE(3) in the notation of the paper: T_a_b maps frame-b coordinates into frame a,
// x_a = R x_b + p, and T_a_c = T_a_b * T_b_c.
#pragma once

#include <cmath>
#include <cstddef>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace diffwam {

// Default tolerance of the rotation checks: max |R^T R - I| entry, and |bottom row - (0,0,0,1)|
// (DWM_ROTATION_TOLERANCE). Loose enough for rotations produced in float32.
constexpr double kRotationTolerance = 1e-6;
// Largest translation component (m) a pose may have: keeps every product of poses finite
// (DWM_MAX_TRANSLATION_M).
constexpr double kMaxTranslationM = 1e7;

using Matrix4RowMajor = Eigen::Matrix<double, 4, 4, Eigen::RowMajor>;

struct SE3 {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p = Eigen::Vector3d::Zero();

  static SE3 identity() { return SE3{}; }
  SE3 operator*(const SE3& other) const { return SE3{R * other.R, R * other.p + p}; }
  SE3 inverse() const {
    const Eigen::Matrix3d Rt = R.transpose();
    return SE3{Rt, -(Rt * p)};
  }
  Eigen::Vector3d operator*(const Eigen::Vector3d& x) const { return R * x + p; }

  // Row-major 4x4 in / out, the ABI's layout. from_row_major does not check validity.
  // Inline: they sit in the core's per-pose loops.
  static SE3 from_row_major(const double* T) {
    const Eigen::Map<const Matrix4RowMajor> M(T);
    return SE3{M.topLeftCorner<3, 3>(), M.topRightCorner<3, 1>()};
  }
  void to_row_major(double* T) const {
    Eigen::Map<Matrix4RowMajor> M(T);
    M.topLeftCorner<3, 3>() = R;
    M.topRightCorner<3, 1>() = p;
    M.row(3) << 0.0, 0.0, 0.0, 1.0;
  }
};

// Throws Error(Status::kNonFinite / Status::kNotRotation) naming `what` unless T is a valid pose:
// finite, max|R^T R - I| <= tolerance, det R > 0, bottom row (0,0,0,1) within tolerance;
// Error(Status::kInvalidArgument) if a translation component exceeds kMaxTranslationM.
void check_pose(const double* T, double tolerance, const char* what);
// check_pose for each of n poses (n*16 values); the message names `what` and the failing index k.
void check_poses(const double* T, std::size_t n, double tolerance, const char* what);
// The same checks for a 3x3 rotation matrix (9 row-major values).
void check_rotation(const double* R, double tolerance, const char* what);
// Valid poses only: checks, then converts.
SE3 pose_from_row_major(const double* T, const char* what,
                        double tolerance = kRotationTolerance);

// Exp: rotation vector (axis * angle, rad) -> rotation. Log: rotation -> rotation vector with
// angle in [0, pi]. Both via unit quaternions with atan2, accurate at small angles.
Eigen::Matrix3d so3_exp(const Eigen::Vector3d& omega);
Eigen::Vector3d so3_log(const Eigen::Matrix3d& R);

// T0 -> T1 at alpha in [0, 1]: R0 Exp(alpha Log(R0^T R1)), (1 - alpha) p0 + alpha p1.
SE3 interpolate(const SE3& T0, const SE3& T1, double alpha);

// Yaw of a body FRD frame in world NED: atan2(R(1,0), R(0,0)) (ZYX decomposition).
inline double yaw_ned(const Eigen::Matrix3d& R_w_b) { return std::atan2(R_w_b(1, 0), R_w_b(0, 0)); }

}  // namespace diffwam
