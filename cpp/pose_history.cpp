#include "diffwam/pose_history.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <vector>

#include "diffwam/error.hpp"

namespace diffwam {

PoseHistory::PoseHistory(std::size_t capacity, double tolerance_s)
    : capacity_(capacity), tolerance_s_(tolerance_s) {
  if (capacity < 2 || capacity > (std::size_t{1} << 24)) {
    std::ostringstream message;
    message << "pose history capacity " << capacity << " outside [2, 2^24]";
    throw Error(Status::kInvalidSize, message.str());
  }
  if (!(std::isfinite(tolerance_s) && tolerance_s >= 0.0)) {
    std::ostringstream message;
    message << "pose history tolerance " << tolerance_s << " s must be finite and >= 0";
    throw Error(Status::kInvalidArgument, message.str());
  }
}

void PoseHistory::push(const double* t_s, const double* T_w_b, std::size_t n) {
  if (n == 0) throw Error(Status::kInvalidSize, "pose history push: no samples (n = 0)");
  check_poses(T_w_b, n, kRotationTolerance, "pose history push: pose W_T_B");
  // Validate the whole batch before touching the history, so a bad sample changes nothing.
  std::vector<Sample> batch;
  batch.reserve(n);
  double previous_s = samples_.empty() ? -INFINITY : samples_.back().t_s;
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(t_s[i])) {
      std::ostringstream message;
      message << "pose history push: timestamp " << i << " is " << t_s[i];
      throw Error(Status::kNonFinite, message.str());
    }
    if (!(t_s[i] > previous_s)) {
      std::ostringstream message;
      message.precision(17);
      message << "pose history push: timestamp " << i << " (" << t_s[i]
              << " s) is not after the previous sample (" << previous_s << " s)";
      throw Error(Status::kNotIncreasing, message.str());
    }
    batch.push_back(Sample{t_s[i], SE3::from_row_major(T_w_b + 16 * i)});
    previous_s = t_s[i];
  }
  for (const Sample& sample : batch) {
    if (samples_.size() == capacity_) samples_.pop_front();
    samples_.push_back(sample);
  }
}

SE3 PoseHistory::at(double t_s) const {
  if (!std::isfinite(t_s)) {
    std::ostringstream message;
    message << "pose history query time is " << t_s;
    throw Error(Status::kNonFinite, message.str());
  }
  if (samples_.empty()) throw Error(Status::kEmpty, "pose history is empty");
  const Sample& oldest = samples_.front();
  const Sample& newest = samples_.back();
  if (t_s < oldest.t_s - tolerance_s_ || t_s > newest.t_s + tolerance_s_) {
    std::ostringstream message;
    message.precision(17);
    message << "time " << t_s << " s is outside the pose history [" << oldest.t_s << ", "
            << newest.t_s << "] s (tolerance " << tolerance_s_ << " s)";
    throw Error(Status::kOutOfRange, message.str());
  }
  if (t_s <= oldest.t_s) return oldest.T_w_b;
  if (t_s >= newest.t_s) return newest.T_w_b;
  // First sample strictly after t_s; its predecessor is at or before t_s.
  const auto after = std::upper_bound(samples_.begin(), samples_.end(), t_s,
                                      [](double t, const Sample& s) { return t < s.t_s; });
  const Sample& before = *(after - 1);
  const double alpha = (t_s - before.t_s) / (after->t_s - before.t_s);
  return interpolate(before.T_w_b, after->T_w_b, alpha);
}

double PoseHistory::oldest_s() const {
  if (samples_.empty()) throw Error(Status::kEmpty, "pose history is empty");
  return samples_.front().t_s;
}

double PoseHistory::newest_s() const {
  if (samples_.empty()) throw Error(Status::kEmpty, "pose history is empty");
  return samples_.back().t_s;
}

}  // namespace diffwam
