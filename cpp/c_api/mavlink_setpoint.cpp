// The C ABI of the MAVLink setpoint frame (SET_POSITION_TARGET_LOCAL_NED).
#include "c_api/abi.hpp"

#include <cstdint>
#include <cstring>

#include "diffwam/mavlink_setpoint.hpp"
#include "diffwam/reference.hpp"

using namespace diffwam::abi;  // NOLINT: the ABI layer's own helpers

namespace {

diffwam::mavlink::FrameIds frame_ids(const dwm_mavlink_ids& ids) {
  const int values[5] = {ids.seq, ids.system_id, ids.component_id, ids.target_system, ids.target_component};
  static const char* const kNames[5] = {"seq", "system_id", "component_id", "target_system", "target_component"};
  for (int i = 0; i < 5; ++i) {
    if (values[i] < 0 || values[i] > 255) {
      throw diffwam::Error(diffwam::Status::kInvalidArgument, std::string(kNames[i]) + " = " + std::to_string(values[i]) +
                                                       " outside 0..255");
    }
  }
  return {static_cast<uint8_t>(ids.seq), static_cast<uint8_t>(ids.system_id), static_cast<uint8_t>(ids.component_id),
          static_cast<uint8_t>(ids.target_system), static_cast<uint8_t>(ids.target_component)};
}

// Encodes into a local frame first: the caller's buffers are written only on success.
size_t encode_sample_frame(const double* sample, uint32_t time_boot_ms, const dwm_mavlink_ids* ids,
                           size_t frame_capacity, uint8_t* local_frame) {
  require(ids, "ids");
  if (frame_capacity < DWM_MAVLINK_SETPOINT_FRAME_MAX) {
    throw diffwam::Error(diffwam::Status::kInvalidSize, "frame_capacity " + std::to_string(frame_capacity) +
                                                 " below DWM_MAVLINK_SETPOINT_FRAME_MAX (65)");
  }
  return diffwam::mavlink::encode_set_position_target_local_ned(
      frame_ids(*ids), time_boot_ms, sample + diffwam::kSamplePosition, sample + diffwam::kSampleVelocity,
      sample + diffwam::kSampleAcceleration, sample[diffwam::kSampleYaw], local_frame);
}

}  // namespace

extern "C" {

int dwm_mavlink_setpoint_frame(const double* sample, uint32_t time_boot_ms, const dwm_mavlink_ids* ids,
                               unsigned char* frame, size_t frame_capacity, size_t* frame_length) {
  return guarded("dwm_mavlink_setpoint_frame", [&] {
    require(sample, "sample");
    require(frame, "frame");
    require(frame_length, "frame_length");
    uint8_t local[DWM_MAVLINK_SETPOINT_FRAME_MAX];
    const size_t length = encode_sample_frame(sample, time_boot_ms, ids, frame_capacity, local);
    std::copy(local, local + length, frame);
    *frame_length = length;
  });
}

int dwm_reference_setpoint_frame(const dwm_reference* reference, double t_s, uint32_t time_boot_ms,
                                 const dwm_mavlink_ids* ids, double* sample, unsigned char* frame,
                                 size_t frame_capacity, size_t* frame_length) {
  return guarded("dwm_reference_setpoint_frame", [&] {
    require(reference, "reference");
    require(sample, "sample");
    require(frame, "frame");
    require(frame_length, "frame_length");
    const std::array<double, DWM_SAMPLE_SIZE> local_sample = finite_sample(*reference, t_s);
    uint8_t local[DWM_MAVLINK_SETPOINT_FRAME_MAX];
    const size_t length = encode_sample_frame(local_sample.data(), time_boot_ms, ids, frame_capacity, local);
    std::copy(local_sample.begin(), local_sample.end(), sample);
    std::copy(local, local + length, frame);
    *frame_length = length;
  });
}

}  // extern "C"
