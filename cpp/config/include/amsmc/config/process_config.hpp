#pragma once
// Settings of the controller process: the loop's limits and timing, and the
// LCM and real-time settings every process has (amsmc/settings/process_settings.hpp).
// They live in the same TOML file as the model and gains ([loop], [limits],
// [lcm], [realtime]); the command line overrides them.

#include <cstdint>
#include <string>
#include <vector>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/settings/process_settings.hpp"
#include "amsmc/settings/provenance.hpp"

namespace amsmc {

enum class ClockMode { kSensor, kInternal };

struct LoopSettings {
  ClockMode clock = ClockMode::kSensor;
  double period_s = 1.0e-3;            ///< internal clock period; nominal sample period
  double watchdog_timeout_s = 0.05;    ///< no valid sample for this long while RUNNING: FAULT
  /// A sample whose utime advances more than this many periods is a gap: the laws
  /// integrate one period, the filters are re-seeded; beyond the watchdog, a FAULT.
  double max_dt_periods = 10.0;
  int overrun_fault_streak = 10;       ///< this many missed deadlines in a row: FAULT
  // Soft stroke: RUNNING faults beyond it, trajectories must stay inside it.
  double soft_stroke_min_m = -0.24;
  double soft_stroke_max_m = 0.24;
  double velocity_max_m_s = 1.0;       ///< trajectory limit
  double acceleration_max_m_s2 = 20.0; ///< trajectory limit
  double start_tolerance_m = 0.005;    ///< first knot vs measured position
  // Plausible sensor ranges: a sample outside is rejected.
  double position_range_min_m = -0.26;
  double position_range_max_m = 0.26;
  double pressure_range_min_pa = 0.0;
  double pressure_range_max_pa = 1.0e6;
  double velocity_range_m_s = 5.0;     ///< |v| above this (from a velocity channel) is rejected
};

struct ProcessConfig {
  ControllerConfig controller;
  LoopSettings loop;
  LcmSettings lcm;
  RealtimeSettings realtime;
  std::vector<Provenance> provenance;  ///< per key of controller_schema(): where its value came from
};

inline LcmSettings& lcm_of(ProcessConfig& c) { return c.lcm; }
inline RealtimeSettings& realtime_of(ProcessConfig& c) { return c.realtime; }

template <class Root>
class Schema;
/// Every key of the controller file (cpp/config/src/controller_schema.cpp).
const Schema<ProcessConfig>& controller_schema();

/// The whole file; throws ConfigError naming the file, the line, the key and the
/// value. An unknown key or table is refused, with the nearest valid name.
ProcessConfig load_process_config(const std::string& path);

/// The same from TOML text; `source` stands for the file name in every error.
ProcessConfig load_process_config_text(const std::string& text, const std::string& source);

/// Sets the key `name` from command-line text, checked as the file's value would
/// be (its origin becomes "command line"); call finish_process_config afterwards.
void override_setting(ProcessConfig& config, const std::string& name, const std::string& value,
                      const std::string& source = "command line");

/// What loading does once every value is read: the settings every law shares
/// (controller.u_max_v, controller.g_min), the surfaces taken from [surface], and
/// the cross-key conditions. Throws ConfigError naming `source`, the key and the value,
/// and the line of the key when `source` gave it (`lines`: the origin whose lines are
/// `source`'s, the file's or a live change's).
void finish_process_config(ProcessConfig& config, const std::string& source, Origin lines = Origin::kFile);

/// The effective configuration as canonical TOML: every key of the schema with its
/// value, in the schema's order. Equal values give equal text, whatever the file's
/// layout, comments or which keys it left to their defaults; config_sha256 is its hash.
std::string effective_text(const ProcessConfig& config);
/// The same, each line saying where its value came from (--check-config).
std::string annotated_text(const ProcessConfig& config);
/// SHA-256 of effective_text (64 lowercase hex digits).
std::string config_sha256(const ProcessConfig& config);

/// Validates lcm.startup_listen_s (also after a command-line override).
void validate_startup_listen(double seconds, const std::string& source);

/// Validates loop settings (also after command-line overrides).
void validate_loop_settings(const LoopSettings& loop, const std::string& source);

}  // namespace amsmc
