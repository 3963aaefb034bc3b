#pragma once
// Numbers in messages: every layer's errors write a value the same way.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

namespace amsmc {

/// Formats a double with the fewest significant digits that read back to the
/// same value, without an exponent for 1 <= |v| < 1e16 ("100000", "0.8", "5e-05").
inline std::string format_value(double value) {
  if (std::isnan(value)) return "nan";
  if (std::isinf(value)) return value > 0 ? "inf" : "-inf";
  char buffer[32];
  int precision = 1;
  for (; precision < 17; ++precision) {
    std::snprintf(buffer, sizeof buffer, "%.*g", precision, value);
    if (std::strtod(buffer, nullptr) == value) break;
  }
  const double magnitude = std::abs(value);
  if (magnitude >= 1.0 && magnitude < 1e16) {
    precision = std::max(precision, static_cast<int>(std::floor(std::log10(magnitude))) + 1);
  }
  std::snprintf(buffer, sizeof buffer, "%.*g", precision, value);
  return buffer;
}

}  // namespace amsmc
