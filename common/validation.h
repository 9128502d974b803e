// Checks shared by every boundary: numeric ranges (NaN and the infinities fail both predicates)
// and the alphabet of tokens, ids and gRPC metadata values (printable ASCII without spaces).
#pragma once

#include <cmath>
#include <cstddef>

#include "absl/status/status.h"
#include "absl/strings/str_format.h"
#include "absl/strings/string_view.h"

namespace viper {

// A finite number > 0.
inline bool IsFinitePositive(double x) { return std::isfinite(x) && x > 0; }

// A finite number >= 0.
inline bool IsFiniteNonNegative(double x) { return std::isfinite(x) && x >= 0; }

// The position of the first byte outside 0x21..0x7e, or npos.
inline size_t FindNonTokenByte(absl::string_view value) {
  for (size_t k = 0; k < value.size(); ++k) {
    const unsigned char c = static_cast<unsigned char>(value[k]);
    if (c < 0x21 || c > 0x7e) return k;
  }
  return absl::string_view::npos;
}

// OK when FindNonTokenByte finds nothing; otherwise INVALID_ARGUMENT "<field> has character 0x..
// at position k (allowed: printable ASCII without spaces)".
inline absl::Status CheckPrintableToken(absl::string_view value, absl::string_view field) {
  const size_t k = FindNonTokenByte(value);
  if (k == absl::string_view::npos) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrFormat(
      "%s has character 0x%02x at position %d (allowed: printable ASCII without spaces)", field,
      static_cast<unsigned char>(value[k]), k));
}

}  // namespace viper
