#pragma once
// What the command lines of amsmc-controller and amsmc-hwio share: errors that
// print the usage and exit 2, strict number parsing, and the stop signals.

#include <signal.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <iostream>
#include <stdexcept>
#include <string>

namespace amsmc {

class CommandLine {
 public:
  CommandLine(const char* program, const char* usage) : program_(program), usage_(usage) {}

  /// Prints "<program>: <message>", the usage, and exits with code 2.
  [[noreturn]] void fail(const std::string& message) const {
    std::cerr << program_ << ": " << message << "\n\n" << usage_;
    std::exit(2);
  }

  /// The whole of `text` as a finite number, or fail() naming the option.
  [[nodiscard]] double number(const std::string& option, const std::string& text) const {
    try {
      std::size_t used = 0;
      const double v = std::stod(text, &used);
      if (used != text.size() || !std::isfinite(v)) throw std::invalid_argument(text);
      return v;
    } catch (const std::exception&) {
      fail(option + " needs a number, got \"" + text + "\"");
    }
  }

  [[nodiscard]] const char* program() const { return program_; }
  [[nodiscard]] const char* usage() const { return usage_; }

  [[nodiscard]] int integer(const std::string& option, const std::string& text) const {
    const double v = number(option, text);
    if (v != std::floor(v) || std::abs(v) > 1e9) fail(option + " needs an integer, got \"" + text + "\"");
    return static_cast<int>(v);
  }

 private:
  const char* program_;
  const char* usage_;
};

/// Set on SIGINT or SIGTERM; the loops poll it and shut down cleanly.
inline std::atomic<bool>& stop_requested() {
  static std::atomic<bool> flag{false};
  return flag;
}

inline void install_stop_signals() {
  struct sigaction action {};
  action.sa_handler = [](int) { stop_requested().store(true); };
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
  sigaction(SIGTERM, &action, nullptr);
}

}  // namespace amsmc
