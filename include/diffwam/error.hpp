// Errors of the C++ core. Functions throw diffwam::Error; the C ABI (cpp/c_api/) turns each
// into its dwm_status (the same value as its Status) and the thread's last-error message, so
// nothing escapes as an exception.
#pragma once

#include <stdexcept>
#include <string>

#include "diffwam/status.hpp"

namespace diffwam {

class Error : public std::runtime_error {
 public:
  Error(Status status, const std::string& message)
      : std::runtime_error(message), status_(status) {}
  Status status() const noexcept { return status_; }

 private:
  Status status_;
};

}  // namespace diffwam
