#include "diffwam/mavlink_setpoint.hpp"

#include <cfloat>
#include <cmath>
#include <cstring>
#include <string>

#include "diffwam/error.hpp"

namespace diffwam::mavlink {

namespace {

// Little-endian stores, independent of the host's byte order.
void put_u16(std::uint8_t* out, std::uint16_t value) {
  out[0] = static_cast<std::uint8_t>(value);
  out[1] = static_cast<std::uint8_t>(value >> 8);
}

void put_u32(std::uint8_t* out, std::uint32_t value) {
  for (int i = 0; i < 4; ++i) out[i] = static_cast<std::uint8_t>(value >> (8 * i));
}

void put_float(std::uint8_t* out, double value, const char* name) {
  if (!std::isfinite(value)) throw Error(Status::kNonFinite, std::string(name) + " is not finite");
  if (std::fabs(value) > FLT_MAX) {
    throw Error(Status::kInvalidArgument, std::string(name) + " = " + std::to_string(value) + " does not fit a float32");
  }
  const float narrowed = static_cast<float>(value);  // round to nearest, as struct.pack('<f')
  std::uint32_t bits;
  std::memcpy(&bits, &narrowed, sizeof bits);
  put_u32(out, bits);
}

}  // namespace

std::uint16_t crc_accumulate(const std::uint8_t* data, std::size_t n, std::uint16_t crc) {
  for (std::size_t i = 0; i < n; ++i) {
    std::uint8_t tmp = data[i] ^ static_cast<std::uint8_t>(crc & 0xFF);
    tmp ^= static_cast<std::uint8_t>(tmp << 4);
    crc = static_cast<std::uint16_t>((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4));
  }
  return crc;
}

std::size_t encode_set_position_target_local_ned(const FrameIds& ids, std::uint32_t time_boot_ms, const double p_ned[3],
                                                  const double v_ned[3], const double a_ned[3], double yaw_rad,
                                                  std::uint8_t* frame) {
  // Payload in MAVLink wire order (fields sorted by size): time_boot_ms, x y z, vx vy vz,
  // afx afy afz, yaw, yaw_rate, type_mask, target_system, target_component, coordinate_frame.
  std::uint8_t payload[kSetPositionTargetLocalNedPayload];
  static const char* const kNames[11] = {"x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"};
  const double values[11] = {p_ned[0], p_ned[1], p_ned[2], v_ned[0], v_ned[1], v_ned[2],
                             a_ned[0], a_ned[1], a_ned[2], yaw_rad,  0.0};
  put_u32(payload, time_boot_ms);
  for (int i = 0; i < 11; ++i) put_float(payload + 4 + 4 * i, values[i], kNames[i]);
  put_u16(payload + 48, kTypeMaskPositionVelocityAccelerationYaw);
  payload[50] = ids.target_system;
  payload[51] = ids.target_component;
  payload[52] = kFrameLocalNed;

  std::size_t length = kSetPositionTargetLocalNedPayload;
  while (length > 1 && payload[length - 1] == 0) --length;  // MAVLink 2 payload truncation

  frame[0] = kStxV2;
  frame[1] = static_cast<std::uint8_t>(length);
  frame[2] = 0;  // incompat_flags: unsigned
  frame[3] = 0;  // compat_flags
  frame[4] = ids.seq;
  frame[5] = ids.system_id;
  frame[6] = ids.component_id;
  frame[7] = static_cast<std::uint8_t>(kSetPositionTargetLocalNedId);
  frame[8] = static_cast<std::uint8_t>(kSetPositionTargetLocalNedId >> 8);
  frame[9] = static_cast<std::uint8_t>(kSetPositionTargetLocalNedId >> 16);
  std::memcpy(frame + kHeaderSize, payload, length);
  // The checksum covers the header after STX, the payload, then the message's CRC_EXTRA byte.
  std::uint16_t crc = crc_accumulate(frame + 1, kHeaderSize - 1 + length);
  crc = crc_accumulate(&kSetPositionTargetLocalNedCrcExtra, 1, crc);
  put_u16(frame + kHeaderSize + length, crc);
  return kHeaderSize + length + kChecksumSize;
}

}  // namespace diffwam::mavlink
