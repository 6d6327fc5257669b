// The C ABI of the pose history W_T_B(t).
#include "c_api/abi.hpp"

#include "diffwam/pose_history.hpp"

using namespace diffwam::abi;  // NOLINT: the ABI layer's own helpers

extern "C" {

int dwm_pose_history_create(size_t capacity, double tolerance_s, dwm_pose_history** out) {
  return guarded("dwm_pose_history_create", [&] {
    require(out, "out");
    *out = new dwm_pose_history{diffwam::PoseHistory(capacity, tolerance_s)};
  });
}

void dwm_pose_history_destroy(dwm_pose_history* history) { delete history; }

int dwm_pose_history_push(dwm_pose_history* history, const double* t_s, const double* T_w_b,
                          size_t n) {
  return guarded("dwm_pose_history_push", [&] {
    require_batch(n, "pose count");
    require(history, "history");
    require(t_s, "t_s");
    require(T_w_b, "T_w_b");
    history->history.push(t_s, T_w_b, n);
  });
}

int dwm_pose_history_at(const dwm_pose_history* history, double t_s, double* T_w_b) {
  return guarded("dwm_pose_history_at", [&] {
    require(history, "history");
    require(T_w_b, "T_w_b");
    history->history.at(t_s).to_row_major(T_w_b);
  });
}

int dwm_pose_history_size(const dwm_pose_history* history, size_t* n) {
  return guarded("dwm_pose_history_size", [&] {
    require(history, "history");
    require(n, "n");
    *n = history->history.size();
  });
}

int dwm_pose_history_span(const dwm_pose_history* history, double* t_oldest_s,
                          double* t_newest_s) {
  return guarded("dwm_pose_history_span", [&] {
    require(history, "history");
    require(t_oldest_s, "t_oldest_s");
    require(t_newest_s, "t_newest_s");
    const double oldest = history->history.oldest_s();
    const double newest = history->history.newest_s();
    *t_oldest_s = oldest;
    *t_newest_s = newest;
  });
}

int dwm_pose_history_clear(dwm_pose_history* history) {
  return guarded("dwm_pose_history_clear", [&] {
    require(history, "history");
    history->history.clear();
  });
}

}  // extern "C"
