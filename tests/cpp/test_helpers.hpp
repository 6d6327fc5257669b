#pragma once

#include <cmath>

#include <Eigen/Geometry>
#include <gtest/gtest.h>

#include "diffwam/se3.hpp"

namespace diffwam::test {

constexpr double kPi = 3.14159265358979323846;

inline Eigen::Matrix3d rot_x(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitX()).toRotationMatrix(); }
inline Eigen::Matrix3d rot_y(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitY()).toRotationMatrix(); }
inline Eigen::Matrix3d rot_z(double a) { return Eigen::AngleAxisd(a, Eigen::Vector3d::UnitZ()).toRotationMatrix(); }

// Camera RDF -> body FRD for a camera looking along the body's x axis:
// camera x (right) = body y, camera y (down) = body z, camera z (forward) = body x.
inline Eigen::Matrix3d R_b_c_forward() {
  Eigen::Matrix3d R;
  R << 0, 0, 1,
       1, 0, 0,
       0, 1, 0;
  return R;
}

inline SE3 pose(const Eigen::Matrix3d& R, const Eigen::Vector3d& p) { return SE3{R, p}; }

inline void expect_pose_near(const SE3& actual, const SE3& expected, double tol = 1e-12) {
  EXPECT_LT((actual.R - expected.R).cwiseAbs().maxCoeff(), tol) << "R =\n" << actual.R << "\nexpected\n" << expected.R;
  EXPECT_LT((actual.p - expected.p).cwiseAbs().maxCoeff(), tol) << "p = " << actual.p.transpose() << " expected " << expected.p.transpose();
}

}  // namespace diffwam::test
