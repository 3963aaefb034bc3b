#pragma once
// Construction-time validation helpers: every message names the parameter, as
// its parameter struct names it ("c_max[1]"), and the offending value; the
// configuration writes each name as its file's key (amsmc/config/parameter_keys.hpp).
// Only configuration code calls these; the compute path never checks or throws.

#include <cmath>
#include <sstream>
#include <stdexcept>
#include <string>

#include <Eigen/Core>

#include "amsmc/base/format_value.hpp"

namespace amsmc {

template <typename Derived>
std::string format_value(const Eigen::MatrixBase<Derived>& values) {
  std::string out = "[";
  for (Eigen::Index i = 0; i < values.size(); ++i) out += (i ? ", " : "") + format_value(values(i));
  return out + "]";
}

/// Throws std::invalid_argument "<name> must be <what>, got <value>" unless ok.
inline void require(bool ok, const std::string& name, const std::string& what, double value) {
  if (!ok) throw std::invalid_argument(name + " must be " + what + ", got " + format_value(value));
}

inline void require_finite(const std::string& name, double value) {
  require(std::isfinite(value), name, "finite", value);
}

inline void require_positive(const std::string& name, double value) {
  require(std::isfinite(value) && value > 0.0, name, "> 0", value);
}

inline void require_non_negative(const std::string& name, double value) {
  require(std::isfinite(value) && value >= 0.0, name, ">= 0", value);
}

/// Element-wise checks on a vector; the message names the index: "gamma_c[1]".
template <typename Derived, typename Check>
void require_each(const std::string& name, const Eigen::MatrixBase<Derived>& values, Check check) {
  for (Eigen::Index i = 0; i < values.size(); ++i) check(name + "[" + std::to_string(i) + "]", values(i));
}

}  // namespace amsmc
