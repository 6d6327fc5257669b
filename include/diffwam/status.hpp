// The core's failure kinds. The C ABI's dwm_status (c_api.h) has the same values, which
// cpp/c_api/status.cpp checks one by one at compile time, so no inner header needs the ABI header.
#pragma once

namespace diffwam {

enum class Status : int {
  kOk = 0,
  kNullPointer = -1,
  kInvalidSize = -2,
  kNonFinite = -3,
  kNotRotation = -4,
  kNotIncreasing = -5,
  kOutOfRange = -6,
  kInvalidArgument = -7,
  kEmpty = -8,
  kDiscontinuous = -9,
  kInfeasible = -10,
  kNotConverged = -11,
  kNotConvex = -12,
  kOverflow = -13,
  kInternal = -100,
};

}  // namespace diffwam
