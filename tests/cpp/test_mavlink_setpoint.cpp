// The setpoint frame: the checksum's standard check value, a frame pymavlink 2.4.50 produced
// (golden bytes), and the C ABI's refusals (nothing written on failure).
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "diffwam/c_api.h"
#include "diffwam/mavlink_setpoint.hpp"

namespace {

// MAVLINK20=1 pymavlink: srcSystem 255, srcComponent 191, seq 7,
// set_position_target_local_ned_encode(123456, 1, 1, 1, 2048, 1.5, -2.25, -3.0, 0.5, 0.25, -0.125,
// 0.1, -0.2, 0.3, 1.0, 0.0).pack(mav)
const std::vector<std::uint8_t> kPymavlinkFrame = {
    0xfd, 0x35, 0x00, 0x00, 0x07, 0xff, 0xbf, 0x54, 0x00, 0x00, 0x40, 0xe2, 0x01, 0x00, 0x00, 0x00, 0xc0,
    0x3f, 0x00, 0x00, 0x10, 0xc0, 0x00, 0x00, 0x40, 0xc0, 0x00, 0x00, 0x00, 0x3f, 0x00, 0x00, 0x80, 0x3e,
    0x00, 0x00, 0x00, 0xbe, 0xcd, 0xcc, 0xcc, 0x3d, 0xcd, 0xcc, 0x4c, 0xbe, 0x9a, 0x99, 0x99, 0x3e, 0x00,
    0x00, 0x80, 0x3f, 0x00, 0x00, 0x00, 0x00, 0x00, 0x08, 0x01, 0x01, 0x01, 0xec, 0x1c};

// p, v, a, j, yaw, yaw rate as dwm_reference_evaluate lays them out (jerk and yaw rate unused).
std::vector<double> golden_sample() {
  return {1.5, -2.25, -3.0, 0.5, 0.25, -0.125, 0.1, -0.2, 0.3, 9.0, 9.0, 9.0, 1.0, 5.0};
}

const dwm_mavlink_ids kGoldenIds = {7, 255, 191, 1, 1};

TEST(MavlinkSetpoint, ChecksumIsCrc16Mcrf4xx) {
  const char* check = "123456789";  // the catalogue's check input for CRC-16/MCRF4XX: 0x6F91
  EXPECT_EQ(diffwam::mavlink::crc_accumulate(reinterpret_cast<const std::uint8_t*>(check), 9), 0x6F91);
}

TEST(MavlinkSetpoint, MatchesPymavlinkBytes) {
  const std::vector<double> sample = golden_sample();
  unsigned char frame[DWM_MAVLINK_SETPOINT_FRAME_MAX];
  size_t length = 0;
  ASSERT_EQ(dwm_mavlink_setpoint_frame(sample.data(), 123456, &kGoldenIds, frame, sizeof frame, &length), DWM_OK)
      << dwm_last_error();
  ASSERT_EQ(length, kPymavlinkFrame.size());
  EXPECT_EQ(std::vector<std::uint8_t>(frame, frame + length), kPymavlinkFrame);
}

TEST(MavlinkSetpoint, ReferenceFrameIsEvaluateThenEncode) {
  // A constant-velocity reference: north = 2 t, yaw = 0.3.
  const double knots[2] = {0.0, 4.0};
  std::vector<double> coefficients(DWM_REFERENCE_AXES * DWM_COEFFICIENTS, 0.0);
  coefficients[0 * DWM_COEFFICIENTS + 1] = 2.0;
  coefficients[2 * DWM_COEFFICIENTS + 0] = -3.0;
  coefficients[3 * DWM_COEFFICIENTS + 0] = 0.3;
  dwm_reference* reference = nullptr;
  ASSERT_EQ(dwm_reference_create(knots, 1, coefficients.data(), &reference), DWM_OK) << dwm_last_error();
  const dwm_mavlink_ids ids = {200, 1, 191, 1, 1};
  double sample[DWM_SAMPLE_SIZE];
  unsigned char frame[DWM_MAVLINK_SETPOINT_FRAME_MAX];
  size_t length = 0;
  ASSERT_EQ(dwm_reference_setpoint_frame(reference, 1.25, 1250, &ids, sample, frame, sizeof frame, &length), DWM_OK)
      << dwm_last_error();
  double expected_sample[DWM_SAMPLE_SIZE];
  ASSERT_EQ(dwm_reference_evaluate(reference, 1.25, expected_sample), DWM_OK);
  for (int i = 0; i < DWM_SAMPLE_SIZE; ++i) EXPECT_EQ(sample[i], expected_sample[i]) << i;
  EXPECT_DOUBLE_EQ(sample[0], 2.5);
  unsigned char expected[DWM_MAVLINK_SETPOINT_FRAME_MAX];
  size_t expected_length = 0;
  ASSERT_EQ(dwm_mavlink_setpoint_frame(expected_sample, 1250, &ids, expected, sizeof expected, &expected_length),
            DWM_OK);
  ASSERT_EQ(length, expected_length);
  EXPECT_EQ(std::memcmp(frame, expected, length), 0);
  float north;
  std::memcpy(&north, frame + 10 + 4, sizeof north);  // x follows time_boot_ms (little-endian host)
  EXPECT_EQ(north, 2.5f);
  // Outside the span: refused, nothing written.
  std::memset(frame, 0xAB, sizeof frame);
  length = 99;
  EXPECT_EQ(dwm_reference_setpoint_frame(reference, 5.0, 5000, &ids, sample, frame, sizeof frame, &length),
            DWM_E_OUT_OF_RANGE);
  EXPECT_EQ(length, 99u);
  EXPECT_EQ(frame[0], 0xAB);
  dwm_reference_destroy(reference);
}

TEST(MavlinkSetpoint, RefusalsWriteNothing) {
  unsigned char frame[DWM_MAVLINK_SETPOINT_FRAME_MAX];
  size_t length = 99;
  auto refused = [&](const std::vector<double>& sample, const dwm_mavlink_ids& ids, size_t capacity) {
    std::memset(frame, 0xAB, sizeof frame);
    length = 99;
    const int status = dwm_mavlink_setpoint_frame(sample.data(), 1, &ids, frame, capacity, &length);
    EXPECT_EQ(frame[0], 0xAB);
    EXPECT_EQ(length, 99u);
    return status;
  };
  std::vector<double> sample = golden_sample();
  EXPECT_EQ(refused(sample, kGoldenIds, DWM_MAVLINK_SETPOINT_FRAME_MAX - 1), DWM_E_INVALID_SIZE);
  dwm_mavlink_ids ids = kGoldenIds;
  ids.seq = 256;
  EXPECT_EQ(refused(sample, ids, sizeof frame), DWM_E_INVALID_ARGUMENT);
  EXPECT_NE(std::string(dwm_last_error()).find("seq"), std::string::npos) << dwm_last_error();
  ids = kGoldenIds;
  ids.target_component = -1;
  EXPECT_EQ(refused(sample, ids, sizeof frame), DWM_E_INVALID_ARGUMENT);
  sample[4] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(refused(sample, kGoldenIds, sizeof frame), DWM_E_NON_FINITE);
  EXPECT_NE(std::string(dwm_last_error()).find("vy"), std::string::npos) << dwm_last_error();
  sample = golden_sample();
  sample[12] = 1e39;  // beyond float32
  EXPECT_EQ(refused(sample, kGoldenIds, sizeof frame), DWM_E_INVALID_ARGUMENT);
  sample = golden_sample();
  sample[9] = std::numeric_limits<double>::infinity();  // jerk is not sent: not checked
  EXPECT_EQ(dwm_mavlink_setpoint_frame(sample.data(), 1, &kGoldenIds, frame, sizeof frame, &length), DWM_OK);
  EXPECT_EQ(dwm_mavlink_setpoint_frame(nullptr, 1, &kGoldenIds, frame, sizeof frame, &length), DWM_E_NULL_POINTER);
  EXPECT_EQ(dwm_mavlink_setpoint_frame(sample.data(), 1, nullptr, frame, sizeof frame, &length), DWM_E_NULL_POINTER);
}

}  // namespace
