#include <cmath>
#include <limits>

#include <gtest/gtest.h>

#include "diffwam/dense_qp.hpp"

namespace diffwam {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

QpProblem projection_problem() {
  // min (x - 3)^2 + (y - 1)^2  s.t.  x + y = 2,  x <= 1.5   ->  (1.5, 0.5)
  QpProblem p;
  p.P = 2.0 * Eigen::MatrixXd::Identity(2, 2);
  p.q = Eigen::Vector2d(-6.0, -2.0);
  p.constant = 10.0;  // (x - 3)^2 + (y - 1)^2 expanded
  p.A_eq = Eigen::RowVector2d(1.0, 1.0);
  p.b_eq = Eigen::VectorXd::Constant(1, 2.0);
  p.A_in = Eigen::RowVector2d(1.0, 0.0);
  p.l_in = Eigen::VectorXd::Constant(1, -kInf);
  p.u_in = Eigen::VectorXd::Constant(1, 1.5);
  return p;
}

TEST(DenseQp, KnownSolutionWithAnActiveBound) {
  const QpResult r = solve_dense_qp(projection_problem());
  ASSERT_EQ(r.status, QpStatus::kSolved);
  EXPECT_NEAR(r.x[0], 1.5, 1e-14);
  EXPECT_NEAR(r.x[1], 0.5, 1e-14);
  EXPECT_NEAR(r.objective, 1.5 * 1.5 + 0.5 * 0.5, 1e-12);  // distance^2 from (3, 1)
  EXPECT_LT(r.max_violation, 1e-14);
}

TEST(DenseQp, InactiveBoundsLeaveTheEqualityOptimum) {
  QpProblem p = projection_problem();
  p.u_in[0] = 10.0;
  const QpResult r = solve_dense_qp(p);
  ASSERT_EQ(r.status, QpStatus::kSolved);
  EXPECT_NEAR(r.x[0], 2.0, 1e-14);  // the projection of (3, 1) onto x + y = 2
  EXPECT_NEAR(r.x[1], 0.0, 1e-14);
}

TEST(DenseQp, ContradictionsAreInfeasible) {
  QpProblem p = projection_problem();
  p.A_in.resize(2, 2);
  p.A_in << 1.0, 0.0, 1.0, 0.0;
  p.l_in = Eigen::Vector2d(2.0, -kInf);
  p.u_in = Eigen::Vector2d(kInf, 1.0);  // x >= 2 and x <= 1
  const QpResult r = solve_dense_qp(p);
  EXPECT_EQ(r.status, QpStatus::kInfeasible);
  EXPECT_GT(r.max_violation, 0.5);
}

TEST(DenseQp, NotConvexAndBadSizes) {
  QpProblem p = projection_problem();
  p.P(1, 1) = -1.0;
  EXPECT_EQ(solve_dense_qp(p).status, QpStatus::kNotConvex);
  p = projection_problem();
  p.q.resize(3);
  EXPECT_ANY_THROW(solve_dense_qp(p));
}

}  // namespace
}  // namespace diffwam
