// MAVLink 2 framing of the one message the control tick sends at its rate:
// SET_POSITION_TARGET_LOCAL_NED (#84) with position, velocity, acceleration and yaw.
//
// Why our own ~60 lines instead of a MAVLink library here: the control tick must stay well under
// 100 us on a busy companion computer, and pymavlink's per-message Python encoding (struct, CRC,
// object construction) is most of a tick; the official C library is a generated, header-only
// tree not packaged by Debian. The bytes are checked against pymavlink's encoder in
// tests/python/core/test_setpoint_frame.py. Unsigned frames only: a signed link uses pymavlink.
#pragma once

#include <cstddef>
#include <cstdint>

namespace diffwam::mavlink {

constexpr std::uint8_t kStxV2 = 0xFD;
constexpr std::size_t kHeaderSize = 10;  // STX, len, incompat, compat, seq, sysid, compid, msgid[3]
constexpr std::size_t kChecksumSize = 2;
constexpr std::uint32_t kSetPositionTargetLocalNedId = 84;
constexpr std::uint8_t kSetPositionTargetLocalNedCrcExtra = 143;
constexpr std::size_t kSetPositionTargetLocalNedPayload = 53;
constexpr std::size_t kSetPositionTargetLocalNedFrameMax =
    kHeaderSize + kSetPositionTargetLocalNedPayload + kChecksumSize;  // 65
constexpr std::uint16_t kTypeMaskPositionVelocityAccelerationYaw = 2048;  // ignore yaw rate only
constexpr std::uint8_t kFrameLocalNed = 1;

// Sender and addressee of a frame; seq counts the sender's frames on the link (mod 256).
struct FrameIds {
  std::uint8_t seq;
  std::uint8_t system_id;
  std::uint8_t component_id;
  std::uint8_t target_system;
  std::uint8_t target_component;
};

// CRC-16/MCRF4XX (MAVLink's "X.25" checksum): init 0xFFFF, reflected polynomial 0x1021.
std::uint16_t crc_accumulate(const std::uint8_t* data, std::size_t n, std::uint16_t crc = 0xFFFF);

// The frame of a setpoint in world NED: p, v, a (m, m/s, m/s^2) and yaw (rad); yaw rate is sent
// as 0 and ignored (type_mask 2048). Values must be finite and fit a float32 (checked: Error).
// Trailing zero payload bytes are dropped as MAVLink 2 requires (at least one byte stays).
// Writes at most kSetPositionTargetLocalNedFrameMax bytes to `frame`; returns the frame length.
std::size_t encode_set_position_target_local_ned(const FrameIds& ids, std::uint32_t time_boot_ms, const double p_ned[3],
                                                  const double v_ned[3], const double a_ned[3], double yaw_rad,
                                                  std::uint8_t* frame);

}  // namespace diffwam::mavlink
