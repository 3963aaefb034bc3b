#include "amsmc/settings/realtime.hpp"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>
#include <time.h>

#include <cerrno>
#include <cstring>
#include <sstream>

namespace amsmc {
namespace {

// Touch a stack region once so that page faults do not happen in the loop.
void prefault_stack() {
  constexpr std::size_t kBytes = 256 * 1024;
  volatile unsigned char buffer[kBytes];
  for (std::size_t i = 0; i < kBytes; i += 4096) buffer[i] = 0;
  (void)buffer[kBytes - 1];
}

}  // namespace

int64_t monotonic_us() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<int64_t>(ts.tv_sec) * 1000000 + ts.tv_nsec / 1000;
}

RealtimeReport apply_realtime(const RealtimeSettings& s) {
  RealtimeReport r;
  if (s.mlock) {
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) {
      r.memory_locked = true;
    } else {
      r.warnings.push_back(std::string("mlockall failed: ") + std::strerror(errno) +
                           " (raise LimitMEMLOCK / ulimit -l, or pass --no-mlock)");
    }
  }
  if (s.cpu >= 0) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(s.cpu, &set);
    if (pthread_setaffinity_np(pthread_self(), sizeof set, &set) == 0) {
      r.cpu = s.cpu;
    } else {
      r.warnings.push_back("CPU affinity to CPU " + std::to_string(s.cpu) + " failed: " + std::strerror(errno));
    }
  }
  if (s.priority > 0) {
    sched_param param{};
    param.sched_priority = s.priority;
    const int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &param);
    if (rc == 0) {
      r.priority = s.priority;
    } else {
      r.warnings.push_back("SCHED_FIFO priority " + std::to_string(s.priority) + " failed: " + std::strerror(rc) +
                           " (needs root or LimitRTPRIO)");
    }
  }
  prefault_stack();
  return r;
}

std::string RealtimeReport::summary() const {
  std::ostringstream out;
  out << "mlockall " << (memory_locked ? "yes" : "no") << ", SCHED_FIFO "
      << (priority > 0 ? std::to_string(priority) : std::string("no")) << ", CPU "
      << (cpu >= 0 ? std::to_string(cpu) : std::string("any"));
  return out.str();
}

}  // namespace amsmc
