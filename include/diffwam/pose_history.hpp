// Timestamped world-frame body poses W_T_B(t) with interpolated lookup. Used to find the camera
// pose at an image's capture time t_n (sec:handoff, "Capture-time coordinate grounding").
#pragma once

#include <cstddef>
#include <deque>

#include "diffwam/se3.hpp"

namespace diffwam {

class PoseHistory {
 public:
  // capacity >= 2 samples (oldest dropped when full); tolerance_s >= 0: how far a query may lie
  // outside [oldest, newest] and still be answered with the end sample (never extrapolated).
  PoseHistory(std::size_t capacity, double tolerance_s);

  // Appends n samples; t_s strictly increasing and later than the newest. All or nothing.
  void push(const double* t_s, const double* T_w_b, std::size_t n);
  SE3 at(double t_s) const;

  std::size_t size() const { return samples_.size(); }
  std::size_t capacity() const { return capacity_; }
  double tolerance_s() const { return tolerance_s_; }
  double oldest_s() const;
  double newest_s() const;
  void clear() { samples_.clear(); }

 private:
  struct Sample {
    double t_s;
    SE3 T_w_b;
  };
  std::size_t capacity_;
  double tolerance_s_;
  std::deque<Sample> samples_;
};

}  // namespace diffwam
