// The C ABI's common part: statuses and their names, the last error, versions, the no-op calls
// that measure the call overhead; and the compile-time ties of c_api.h's constants to the core's.
#include "c_api/abi.hpp"

#include "diffwam/mavlink_setpoint.hpp"
#include "diffwam/se3.hpp"
#include "diffwam/transition.hpp"

namespace diffwam::abi {

// Each status and constant of c_api.h is the core's own value: a change on one side only fails
// the build instead of mistranslating a status or a buffer size.
static_assert(DWM_OK == status_code(Status::kOk), "DWM_OK is Status::kOk");
static_assert(DWM_E_NULL_POINTER == status_code(Status::kNullPointer), "DWM_E_NULL_POINTER is Status::kNullPointer");
static_assert(DWM_E_INVALID_SIZE == status_code(Status::kInvalidSize), "DWM_E_INVALID_SIZE is Status::kInvalidSize");
static_assert(DWM_E_NON_FINITE == status_code(Status::kNonFinite), "DWM_E_NON_FINITE is Status::kNonFinite");
static_assert(DWM_E_NOT_ROTATION == status_code(Status::kNotRotation), "DWM_E_NOT_ROTATION is Status::kNotRotation");
static_assert(DWM_E_NOT_INCREASING == status_code(Status::kNotIncreasing), "DWM_E_NOT_INCREASING is Status::kNotIncreasing");
static_assert(DWM_E_OUT_OF_RANGE == status_code(Status::kOutOfRange), "DWM_E_OUT_OF_RANGE is Status::kOutOfRange");
static_assert(DWM_E_INVALID_ARGUMENT == status_code(Status::kInvalidArgument), "DWM_E_INVALID_ARGUMENT is Status::kInvalidArgument");
static_assert(DWM_E_EMPTY == status_code(Status::kEmpty), "DWM_E_EMPTY is Status::kEmpty");
static_assert(DWM_E_DISCONTINUOUS == status_code(Status::kDiscontinuous), "DWM_E_DISCONTINUOUS is Status::kDiscontinuous");
static_assert(DWM_E_INFEASIBLE == status_code(Status::kInfeasible), "DWM_E_INFEASIBLE is Status::kInfeasible");
static_assert(DWM_E_NOT_CONVERGED == status_code(Status::kNotConverged), "DWM_E_NOT_CONVERGED is Status::kNotConverged");
static_assert(DWM_E_NOT_CONVEX == status_code(Status::kNotConvex), "DWM_E_NOT_CONVEX is Status::kNotConvex");
static_assert(DWM_E_OVERFLOW == status_code(Status::kOverflow), "DWM_E_OVERFLOW is Status::kOverflow");
static_assert(DWM_E_INTERNAL == status_code(Status::kInternal), "DWM_E_INTERNAL is Status::kInternal");
static_assert(DWM_ROTATION_TOLERANCE == kRotationTolerance, "DWM_ROTATION_TOLERANCE is kRotationTolerance");
static_assert(DWM_MAX_TRANSLATION_M == kMaxTranslationM, "DWM_MAX_TRANSLATION_M is kMaxTranslationM");
static_assert(DWM_REFERENCE_AXES == kReferenceAxes, "DWM_REFERENCE_AXES is kReferenceAxes");
static_assert(DWM_MAX_DEGREE == kMaxDegree, "DWM_MAX_DEGREE is kMaxDegree");
static_assert(DWM_COEFFICIENTS == kCoefficients, "DWM_COEFFICIENTS is kCoefficients");
static_assert(DWM_SAMPLE_SIZE == kSampleSize, "DWM_SAMPLE_SIZE is kSampleSize");
static_assert(DWM_TRANSITION_COEFFICIENTS == kTransitionCoefficients, "DWM_TRANSITION_COEFFICIENTS is kTransitionCoefficients");
static_assert(DWM_MAVLINK_SETPOINT_FRAME_MAX == mavlink::kSetPositionTargetLocalNedFrameMax,
              "DWM_MAVLINK_SETPOINT_FRAME_MAX is the frame's length");
static_assert(DWM_QP_SOLVED == static_cast<int>(QpStatus::kSolved) && DWM_QP_INFEASIBLE == static_cast<int>(QpStatus::kInfeasible) &&
                  DWM_QP_MAX_ITERATIONS == static_cast<int>(QpStatus::kMaxIterations) &&
                  DWM_QP_NOT_CONVEX == static_cast<int>(QpStatus::kNotConvex),
              "DWM_QP_* are the QpStatus values");

namespace {
thread_local std::string t_last_error;
}  // namespace

int fail(int status, const char* message) noexcept {
  try {
    t_last_error = message;
  } catch (...) {
    // Out of memory for the message itself: the status still says what happened.
  }
  return status;
}

const char* last_error() noexcept { return t_last_error.c_str(); }

void require_batch(std::size_t n, const char* what) {
  if (n > kMaxBatch) {
    throw Error(Status::kInvalidSize, std::string(what) + " " + std::to_string(n) + " above DWM_MAX_BATCH (2^24)");
  }
}

void require(const void* pointer, const char* name) {
  if (pointer == nullptr) {
    throw Error(Status::kNullPointer, std::string(name) + " is NULL");
  }
}

std::array<double, DWM_SAMPLE_SIZE> finite_sample(const dwm_reference& reference, double t_s) {
  std::array<double, DWM_SAMPLE_SIZE> sample;
  reference.reference.evaluate(t_s, sample.data());
  require_finite_result(sample, "the sample");
  return sample;
}

}  // namespace diffwam::abi

using namespace diffwam::abi;  // NOLINT: the ABI layer's own helpers

extern "C" {

const char* dwm_last_error(void) { return diffwam::abi::last_error(); }

const char* dwm_status_name(int status) {
  switch (status) {
    case DWM_OK: return "DWM_OK";
    case DWM_E_NULL_POINTER: return "DWM_E_NULL_POINTER";
    case DWM_E_INVALID_SIZE: return "DWM_E_INVALID_SIZE";
    case DWM_E_NON_FINITE: return "DWM_E_NON_FINITE";
    case DWM_E_NOT_ROTATION: return "DWM_E_NOT_ROTATION";
    case DWM_E_NOT_INCREASING: return "DWM_E_NOT_INCREASING";
    case DWM_E_OUT_OF_RANGE: return "DWM_E_OUT_OF_RANGE";
    case DWM_E_INVALID_ARGUMENT: return "DWM_E_INVALID_ARGUMENT";
    case DWM_E_EMPTY: return "DWM_E_EMPTY";
    case DWM_E_DISCONTINUOUS: return "DWM_E_DISCONTINUOUS";
    case DWM_E_INFEASIBLE: return "DWM_E_INFEASIBLE";
    case DWM_E_NOT_CONVERGED: return "DWM_E_NOT_CONVERGED";
    case DWM_E_NOT_CONVEX: return "DWM_E_NOT_CONVEX";
    case DWM_E_OVERFLOW: return "DWM_E_OVERFLOW";
    case DWM_E_INTERNAL: return "DWM_E_INTERNAL";
    default: return "unknown status";
  }
}

int dwm_abi_version(void) { return DWM_ABI_VERSION; }

const char* dwm_version(void) { return DIFFWAM_VERSION; }

int dwm_noop(void) { return DWM_OK; }

int dwm_noop3(const double* a, const double* b, double* out) {
  if (a == nullptr || b == nullptr || out == nullptr) {
    return fail(DWM_E_NULL_POINTER, "dwm_noop3: NULL argument");
  }
  return DWM_OK;
}

}  // extern "C"
