#pragma once
// Typed reads out of a parsed TOML file, with the dotted key and the offending
// value in every error (ConfigError: "<file>: <key> must be ..., got ...").
// Shared by the controller's and the I/O driver's configuration loaders.

#include <initializer_list>
#include <sstream>
#include <string>
#include <utility>

#include <Eigen/Core>
#include <toml++/toml.h>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/config/process_config.hpp"

namespace amsmc {

/// Parses `path`; a syntax error becomes a ConfigError with line and column.
inline toml::table parse_toml_file(const std::string& path) {
  try {
    return toml::parse_file(path);
  } catch (const toml::parse_error& e) {
    std::ostringstream out;
    out << path << ":" << e.source().begin.line << ":" << e.source().begin.column << ": " << e.description();
    throw ConfigError(out.str());
  }
}

/// Parses TOML `text`; `source` names it in errors (a file name, or e.g. "<text>").
inline toml::table parse_toml_text(const std::string& text, const std::string& source) {
  try {
    return toml::parse(text, source);
  } catch (const toml::parse_error& e) {
    std::ostringstream out;
    out << source << ":" << e.source().begin.line << ":" << e.source().begin.column << ": " << e.description();
    throw ConfigError(out.str());
  }
}

// Reads typed values out of a parsed file, with the dotted key in every error.
class TomlReader {
 public:
  TomlReader(const toml::table& root, std::string source) : root_(root), source_(std::move(source)) {}

  [[noreturn]] void fail(const std::string& message) const { throw ConfigError(source_ + ": " + message); }

  const toml::node* find(const std::string& key) const { return root_.at_path(key).node(); }

  double number(const std::string& key) const {
    const toml::node* n = find(key);
    if (n == nullptr) fail("missing key " + key + " (a number)");
    if (auto v = n->value<double>()) return *v;
    fail(key + " must be a number, got " + describe(*n));
  }

  double number_or(const std::string& key, double fallback) const {
    return find(key) == nullptr ? fallback : number(key);
  }

  int integer_or(const std::string& key, int fallback) const {
    const toml::node* n = find(key);
    if (n == nullptr) return fallback;
    if (auto v = n->value_exact<int64_t>()) return static_cast<int>(*v);
    fail(key + " must be an integer, got " + describe(*n));
  }

  bool boolean_or(const std::string& key, bool fallback) const {
    const toml::node* n = find(key);
    if (n == nullptr) return fallback;
    if (auto v = n->value_exact<bool>()) return *v;
    fail(key + " must be true or false, got " + describe(*n));
  }

  std::string string_or(const std::string& key, const std::string& fallback) const {
    const toml::node* n = find(key);
    if (n == nullptr) return fallback;
    if (auto v = n->value_exact<std::string>()) return *v;
    fail(key + " must be a string, got " + describe(*n));
  }

  /// The value of the string at `key` (`fallback` when absent) among `choices`;
  /// any other string fails naming them: `key must be "a", "b" or "c", got "x"`.
  template <typename E>
  E choice_or(const std::string& key, const std::string& fallback,
              std::initializer_list<std::pair<const char*, E>> choices) const {
    const std::string value = string_or(key, fallback);
    std::string names;
    std::size_t i = 0;
    for (const auto& [name, choice] : choices) {
      if (value == name) return choice;
      names += (i == 0 ? "" : (i + 1 == choices.size() ? " or " : ", ")) + ("\"" + std::string(name) + "\"");
      ++i;
    }
    fail(key + " must be " + names + ", got \"" + value + "\"");
  }

  template <int M>
  Eigen::Matrix<double, M, 1> vector(const std::string& key) const {
    const toml::node* n = find(key);
    if (n == nullptr) fail("missing key " + key + " (an array of " + std::to_string(M) + " numbers)");
    const toml::array* a = n->as_array();
    if (a == nullptr || static_cast<int>(a->size()) != M) {
      fail(key + " must be an array of " + std::to_string(M) + " numbers, got " + describe(*n));
    }
    Eigen::Matrix<double, M, 1> out;
    for (int i = 0; i < M; ++i) {
      auto v = (*a)[static_cast<std::size_t>(i)].value<double>();
      if (!v) fail(key + "[" + std::to_string(i) + "] must be a number, got " + describe((*a)[static_cast<std::size_t>(i)]));
      out(i) = *v;
    }
    return out;
  }

  static std::string describe(const toml::node& n) {
    std::ostringstream out;
    n.visit([&out](const auto& value) { out << value; });
    return out.str();
  }

 private:
  const toml::table& root_;
  std::string source_;
};

/// [lcm] and [realtime], the same in every process's file; the values passed in are the defaults.
inline void read_process_settings(const TomlReader& r, LcmSettings& lcm, RealtimeSettings& realtime) {
  lcm.url = r.string_or("lcm.url", lcm.url);
  lcm.channel_prefix = r.string_or("lcm.channel_prefix", lcm.channel_prefix);
  realtime.priority = r.integer_or("realtime.priority", realtime.priority);
  if (realtime.priority < 0 || realtime.priority > 99) {
    r.fail("realtime.priority must be in [0, 99], got " + std::to_string(realtime.priority));
  }
  realtime.cpu = r.integer_or("realtime.cpu", realtime.cpu);
  realtime.mlock = r.boolean_or("realtime.mlock", realtime.mlock);
  realtime.require = r.boolean_or("realtime.require", realtime.require);
}

}  // namespace amsmc
