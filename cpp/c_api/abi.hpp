// The C ABI layer's own pieces, shared by its files (cpp/c_api/*.cpp, one per domain): the opaque
// handles' definitions and the guard that turns every exception into a status and a thread-local
// message (the pattern of llama.h / OSQP: flat functions, opaque handles). Not installed.
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <exception>
#include <new>
#include <string>

#include "diffwam/c_api.h"
#include "diffwam/error.hpp"
#include "diffwam/lifting.hpp"
#include "diffwam/pose_history.hpp"
#include "diffwam/reference.hpp"

struct dwm_pose_history {
  diffwam::PoseHistory history;
};

struct dwm_reference {
  diffwam::Reference reference;
};

struct dwm_lifter {
  diffwam::Lifter lifter;
};

namespace diffwam::abi {

// Records `message` as the calling thread's last error (dwm_last_error) and returns `status`.
int fail(int status, const char* message) noexcept;
// The calling thread's last error message.
const char* last_error() noexcept;

constexpr int status_code(Status status) { return static_cast<int>(status); }

// Runs body() and maps any exception to a status; body returns nothing on success.
template <typename Body>
int guarded(const char* function, Body&& body) noexcept {
  try {
    body();
    return DWM_OK;
  } catch (const Error& error) {
    return fail(status_code(error.status()), (std::string(function) + ": " + error.what()).c_str());
  } catch (const std::bad_alloc&) {
    return fail(DWM_E_INTERNAL, "out of memory");
  } catch (const std::exception& error) {
    return fail(DWM_E_INTERNAL, (std::string(function) + ": internal error: " + error.what()).c_str());
  } catch (...) {
    return fail(DWM_E_INTERNAL, "unknown internal error");
  }
}

// A count no caller can mean (and whose buffers could not exist): refused before anything is
// read or allocated, rather than failing inside an allocation as an internal error.
constexpr std::size_t kMaxBatch = std::size_t{1} << 24;
static_assert(kMaxBatch == DWM_MAX_BATCH, "kMaxBatch is DWM_MAX_BATCH");
void require_batch(std::size_t n, const char* what);

void require(const void* pointer, const char* name);

// "No NaN leaves the library": finite inputs of extreme magnitude (coefficients near 1e308, a
// duration of 1e-70 s) can still overflow inside; such a result is refused before it is written.
template <typename Values>
void require_finite_result(const Values& values, const char* what) {
  for (double value : values) {
    if (!std::isfinite(value)) {
      throw Error(Status::kOverflow, std::string(what) + " overflows float64 (inputs of extreme magnitude)");
    }
  }
}

// One sample as dwm_reference_evaluate returns it: every value finite, or DWM_E_OVERFLOW.
std::array<double, DWM_SAMPLE_SIZE> finite_sample(const dwm_reference& reference, double t_s);

}  // namespace diffwam::abi
