// The transition segment of a handoff (paper sec:handoff, eq:handoff_continuity): one polynomial
// per axis on [t_h, t_h + T] that leaves the committed reference at t_h and joins the retained
// proposal at t_h + T with continuous position and velocity (and acceleration where feasible),
// within velocity, acceleration and jerk limits, found by a QP over its coefficients.
#pragma once

#include <array>

#include "diffwam/dense_qp.hpp"
#include "diffwam/reference.hpp"

namespace diffwam {

constexpr int kTransitionDegree = 7;  // septic: room for 6 end conditions and a shape to optimise
constexpr int kTransitionCoefficients = kTransitionDegree + 1;

struct TransitionSettings {
  std::array<double, kReferenceAxes> max_velocity{};      // north, east, down (m/s), yaw (rad/s)
  std::array<double, kReferenceAxes> max_acceleration{};  // m/s^2, rad/s^2
  std::array<double, kReferenceAxes> max_jerk{};          // m/s^3, rad/s^3
  double tracking_weight = 1.0;  // weight (1/s^6) of the distance to the blend, against jerk
  int bound_samples = 20;        // samples of |v|, |a|, |j| bounds over the segment, ends included
  bool continuous_acceleration = true;
  QpSettings qp;
};

// The QP of one axis in the coefficients a of p(s) = sum_k a_k L_k(s), L_k the shifted Legendre
// polynomials, s = (t - t_h) / T in [0, 1] (scaled time and an orthogonal basis keep the problem
// well conditioned):
//   minimise  integral of jerk^2 dt + w integral of (p - b)^2 dt  (Gauss-Legendre quadrature)
//   b(t) = (1 - sigma) committed(t) + sigma proposal(t), sigma the quintic smoothstep of s
//   subject to p, v (and a) equal to the committed reference's at t_h and the proposal's at
//   t_h + T, and |v|, |a|, |j| within the limits at `bound_samples` points.
// `proposal` is the new reference already shifted in time so that the retained part starts at
// t_h + T; both references are evaluated clamped to their spans for the blend.
QpProblem transition_qp(const Reference& committed, const Reference& proposal, double t_h, double duration_s,
                        const TransitionSettings& settings, int axis);

struct TransitionResult {
  QpStatus status = QpStatus::kSolved;     // the first failing axis's
  int failed_axis = -1;                    // first axis not solved, -1 if all were
  bool acceleration_continuous = false;    // false: the p+v-only problem was needed
  double objective = 0.0;                  // jerk energy + weighted blend distance, summed over axes
  double max_violation = 0.0;              // largest over axes (QP constraint residual)
  int iterations = 0;
};

// Solves the four axes; when the acceleration-continuous problem is infeasible on an axis and
// settings.continuous_acceleration is set, solves again with position and velocity continuity
// only (reported in acceleration_continuous). Returns the segment on [t_h, t_h + T] only when
// every axis was solved; otherwise throws Error(Status::kInfeasible, Status::kNotConverged or
// Status::kNotConvex) after filling `result`.
Reference plan_transition(const Reference& committed, const Reference& proposal, double t_h, double duration_s,
                          const TransitionSettings& settings, TransitionResult& result);

}  // namespace diffwam
