// Predicates for range checks of numeric options; NaN and the infinities fail both.
#pragma once

#include <cmath>

namespace viper {

// A finite number > 0.
inline bool IsFinitePositive(double x) { return std::isfinite(x) && x > 0; }

// A finite number >= 0.
inline bool IsFiniteNonNegative(double x) { return std::isfinite(x) && x >= 0; }

}  // namespace viper
