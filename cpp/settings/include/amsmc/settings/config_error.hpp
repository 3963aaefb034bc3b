#pragma once
// The error every configuration file's reader throws: its message names the
// file (and the line when it has one), the key and the offending value.

#include <stdexcept>

namespace amsmc {

class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace amsmc
