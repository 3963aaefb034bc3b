#pragma once
// Configuration of amsmc-hwio, the hardware I/O driver: the Modbus/TCP link,
// the register map with its scaling, the sample clock and the command
// watchdog (config/hwio_virtual_rig.toml is an example).

#include <cstdint>
#include <string>
#include <vector>

#include "amsmc/settings/config_error.hpp"
#include "amsmc/settings/process_settings.hpp"
#include "amsmc/settings/provenance.hpp"

namespace amsmc {

/// One analog channel: engineering value = offset + scale * count (count: uint16).
struct ChannelScaling {
  int register_address = 0;
  double scale = 1.0;
  double offset = 0.0;

  [[nodiscard]] double to_value(uint16_t count) const { return offset + scale * count; }
  /// Nearest count, clamped to 0..65535.
  [[nodiscard]] uint16_t to_count(double value) const;
};

/// What paces the driver's samples (`sampling.clock`).
///  - Wall: a read at every period deadline of the monotonic clock, stamped
///    with that clock, as on a rig whose I/O module samples on its own.
///  - Lockstep: for an I/O module that takes a sample per read (the virtual
///    rig with --lockstep): the next read waits for the command answering the
///    last sample as well as for the deadline (at most the command watchdog's
///    time or kLockstepMinAnswerWaitS of wall time, whichever is longer, which
///    then trips it), and samples are stamped on the sample clock,
///    kLockstepEpochUs + (seq - 1) * period_s. The chain then runs on
///    simulation time, whatever the machine's load, and a run's sample times
///    do not depend on when it started (a run can be replayed bit for bit).
enum class SampleClock { Wall, Lockstep };
/// us: the lockstep sample clock's first utime (1 s, not 0: a first utime of 0 reads as "none").
constexpr int64_t kLockstepEpochUs = 1000000;
/// s: the shortest wait for an answer in lockstep (a loaded machine delays a live source);
/// below the 0.2 s sensor time-outs of the controller and the commissioning bench, so
/// that a wait for one source never looks like a lost link to the others.
constexpr double kLockstepMinAnswerWaitS = 0.1;

struct HwioConfig {
  std::string source;
  std::string host = "127.0.0.1";
  int port = 502;
  int unit_id = 1;
  double response_timeout_s = 0.02;
  double reconnect_interval_s = 0.2;
  int first_input_register = 0;
  ChannelScaling position, pressure_p, pressure_n, valve;
  double period_s = 1.0e-3;
  SampleClock clock = SampleClock::Wall;
  int command_timeout_periods = 20;
  double safe_voltage_v = 0.0;
  LcmSettings lcm;
  RealtimeSettings realtime = RealtimeSettings{70};  ///< the driver's priority: below the controller's 80
  std::vector<Provenance> provenance;  ///< per key of hwio_schema(): where its value came from
};

inline LcmSettings& lcm_of(HwioConfig& c) { return c.lcm; }
inline RealtimeSettings& realtime_of(HwioConfig& c) { return c.realtime; }

template <class Root>
class Schema;
/// Every key of the driver's file (cpp/hwio/src/hwio_config.cpp).
const Schema<HwioConfig>& hwio_schema();

/// Reads and validates `path`; throws ConfigError naming the file, the line, the
/// key and the value. An unknown key or table is refused, with the nearest valid name.
HwioConfig load_hwio_config(const std::string& path);

/// Sets the key `name` from command-line text, checked as the file's value would
/// be; call finish_hwio_config afterwards.
void override_setting(HwioConfig& config, const std::string& name, const std::string& value,
                      const std::string& source = "command line");

/// The cross-key conditions (registers in one read, the safe voltage within the valve's range).
void finish_hwio_config(HwioConfig& config, const std::string& source);

/// Every key with its effective value, each line saying where it came from (--check-config).
std::string annotated_text(const HwioConfig& config);

}  // namespace amsmc
