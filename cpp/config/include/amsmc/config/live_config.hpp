#pragma once
// The controller's configuration as it is now, and live changes to it: the
// receiving side of config_set_t. A change is TOML, `table.key = value` lines;
// it is checked exactly as the file is at load (the schema's types and ranges,
// then every cross-key condition, on a copy of the whole configuration), and
// only keys the schema marks live may change (the laws' gains; see
// controller_schema.cpp for which and why). The loop never sees a
// LiveConfig: an accepted change hands it the running law rebuilt from the new
// configuration (ControlLoop::offer_change), and commit() makes it current.

#include <memory>
#include <string>

#include "amsmc/config/process_config.hpp"
#include "amsmc/core/control_law.hpp"

namespace amsmc {

class LiveConfig {
 public:
  explicit LiveConfig(ProcessConfig config);

  /// What propose() made of a change; nothing changes until commit().
  struct Proposal {
    bool accepted = false;
    std::string reason;                  ///< why it is refused ("" when accepted)
    ProcessConfig config;                ///< the whole configuration with the change
    std::unique_ptr<ControlLaw<3>> law;  ///< the running law rebuilt from it
    std::string text;                    ///< its effective text
    std::string sha256;                  ///< and that text's hash
  };

  /// Checks `assignments` (named `source` in the reason) against the configuration now.
  /// Refused: not TOML, no key, an unknown key or table, a key that is not live, a wrong
  /// type, a value out of range, or a cross-key condition the result breaks.
  [[nodiscard]] Proposal propose(const std::string& assignments, const std::string& source) const;
  /// Makes an accepted proposal the configuration now; `assignments` is kept as the last change.
  void commit(Proposal&& proposal, const std::string& assignments);
  /// Counts a change refused (by propose, or because the loop could not take it).
  void count_refused() { ++refused_; }

  [[nodiscard]] const ProcessConfig& config() const { return config_; }
  [[nodiscard]] const std::string& text() const { return text_; }
  [[nodiscard]] const std::string& sha256() const { return sha256_; }
  [[nodiscard]] const std::string& last_change() const { return last_change_; }
  [[nodiscard]] int64_t accepted() const { return accepted_; }
  [[nodiscard]] int64_t refused() const { return refused_; }

 private:
  ProcessConfig config_;
  std::string text_;
  std::string sha256_;
  std::string last_change_;
  int64_t accepted_ = 0;
  int64_t refused_ = 0;
};

}  // namespace amsmc
