#pragma once
// Real-time set-up of the calling thread: mlockall, SCHED_FIFO, CPU affinity,
// and pre-faulting the stack. Each step is optional and reports what it got;
// a failure is a warning unless the settings require real time.

#include <cstdint>
#include <string>
#include <vector>

#include "amsmc/settings/process_settings.hpp"

namespace amsmc {

struct RealtimeReport {
  bool memory_locked = false;
  int priority = 0;         ///< SCHED_FIFO priority in force, 0 = not real-time
  int cpu = -1;             ///< pinned CPU, -1 = not pinned
  std::vector<std::string> warnings;
  [[nodiscard]] std::string summary() const;
};

/// Applies `settings` to the calling thread.
RealtimeReport apply_realtime(const RealtimeSettings& settings);

/// CLOCK_MONOTONIC in microseconds.
int64_t monotonic_us();

}  // namespace amsmc
