// Errors of the C++ core. Functions throw diffwam::Error; the C ABI (cpp/c_api.cpp) turns each
// into its dwm_status and the thread's last-error message, so nothing escapes as an exception.
#pragma once

#include <stdexcept>
#include <string>

#include "diffwam/c_api.h"

namespace diffwam {

class Error : public std::runtime_error {
 public:
  Error(dwm_status status, const std::string& message)
      : std::runtime_error(message), status_(status) {}
  dwm_status status() const noexcept { return status_; }

 private:
  dwm_status status_;
};

}  // namespace diffwam
