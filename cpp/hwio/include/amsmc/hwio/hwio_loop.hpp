#pragma once
// HwioLoop: the driver's logic, with no clock and no LCM (the app passes the
// time in and publishes what comes out), so tests drive it with a fake backend.
//
//  1. Every sample period, on_tick() reads the inputs once and returns a
//     sensor sample (seq + 1 per sample; utime = the driver's monotonic time,
//     or on the sample clock with sampling.clock = "lockstep", see 7).
//  2. on_command() writes the valve voltage at once, on receipt; a non-finite
//     one is written as the safe voltage (counted, invalid_commands), a finite
//     one beyond the output's span as its nearest end (the register's count is
//     clamped to 0..65535). A command_t that does not decode is counted
//     (on_undecodable_command) and ignored.
//  3. Command watchdog: after watchdog.command_timeout_periods periods with no
//     command, the safe voltage is written (once) and reported; the next
//     command ends it.
//  4. A failed read or write drops the link and counts the error; while it is
//     down no sample is published (so the controller's own watchdog faults it),
//     and on_tick() reconnects every modbus.reconnect_interval_s. After a
//     reconnection the safe voltage is written first.
//  5. shutdown() writes the safe voltage (on exit and on a signal).
//  6. One command source at a time: the driver latches to the instance id of
//     the first command after start or after its watchdog tripped. A command
//     from any other source is never written; it is counted, and it is a fault
//     of the chain: the safe voltage is written and held, whatever the latched
//     source sends, until the latched source is gone (the command watchdog
//     trips), which unlatches; the next command's source is latched then.
//  7. sampling.clock = "lockstep" (an I/O module that samples per read):
//     samples are stamped kLockstepEpochUs + (seq - 1) * period_s, and while
//     awaits_answer() the app holds the next read back until the latched
//     source's command answering the last sample (its sensor_seq) has been
//     written; a sensor_seq beyond the last sample published answers nothing. If none comes within the command watchdog's time (at least
//     kLockstepMinAnswerWaitS of wall time), the app calls on_answer_timeout(),
//     which trips the watchdog as 3 does; with the
//     watchdog tripped, or no source latched, nothing is awaited.

#include <cstdint>

#include "amsmc/base/sensor_sample.hpp"
#include "amsmc/hwio/hwio_config.hpp"
#include "amsmc/hwio/io_backend.hpp"

namespace amsmc {

struct HwioCounters {
  int64_t samples = 0;
  int64_t missed_periods = 0;
  int64_t read_errors = 0;
  int64_t write_errors = 0;
  int64_t reconnects = 0;
  int64_t connect_failures = 0;
  int64_t watchdog_trips = 0;
  int64_t commands_written = 0;
  int64_t foreign_commands = 0;  ///< commands from another source than the latched one
  int64_t undecodable_commands = 0;  ///< packets on the command channel that do not decode as command_t
  int64_t invalid_commands = 0;      ///< commands with a non-finite voltage: the safe voltage was written
};

class HwioLoop {
 public:
  HwioLoop(const HwioConfig& config, IoBackend& backend);

  /// One sample period at monotonic time now_us; `missed` whole periods were
  /// skipped before it. True when `out` holds a new sample to publish.
  bool on_tick(int64_t now_us, int64_t missed, SensorSample& out);
  /// A command_t from controller `source_id` arrived, answering sample
  /// `sensor_seq` (-1: not known): write it (see 6 for other sources).
  void on_command(double u_v, int64_t source_id, int64_t sensor_seq = -1);
  /// A packet on the command channel that does not decode: counted, nothing written.
  void on_undecodable_command() { ++counters_.undecodable_commands; }
  /// Lockstep (7): whether the next read must wait for the answer to the last sample.
  [[nodiscard]] bool awaits_answer() const;
  /// Lockstep (7): no answer came within the command watchdog's time: trip it.
  void on_answer_timeout();
  /// Write the safe voltage (exit, signal).
  void shutdown();

  [[nodiscard]] bool connected() const { return backend_.connected(); }
  [[nodiscard]] bool watchdog_active() const { return watchdog_active_; }
  [[nodiscard]] int64_t latched_source_id() const { return latched_source_; }
  [[nodiscard]] bool foreign_fault() const { return foreign_fault_; }
  [[nodiscard]] int64_t foreign_source_id() const { return foreign_source_; }
  /// The voltage the valve's register holds since the last write (its count's value).
  [[nodiscard]] double last_written_v() const { return last_written_v_; }
  [[nodiscard]] const HwioCounters& counters() const { return counters_; }
  [[nodiscard]] const std::string& last_error() const { return backend_.last_error(); }
  /// True once after the link or the watchdog changed state (to report at once).
  bool take_state_change();

 private:
  bool write(double u_v);
  void trip_watchdog();

  HwioConfig config_;
  IoBackend& backend_;
  HwioCounters counters_;
  int64_t periods_without_command_ = 0;
  bool watchdog_active_ = false;
  bool latched_ = false;
  int64_t latched_source_ = 0;
  bool foreign_fault_ = false;
  int64_t foreign_source_ = 0;
  bool ever_connected_ = false;
  bool state_changed_ = true;
  int64_t next_connect_us_ = 0;
  int64_t seq_ = 0;
  int64_t answered_seq_ = 0;
  double last_written_v_;
};

}  // namespace amsmc
