#pragma once
// The settings every process of the rig has, the driver's and the controller's
// alike: LCM ([lcm]) and the real-time set-up of its loop's thread ([realtime]).
// Their keys are declared once (amsmc/settings/process_keys.hpp).

#include <string>

namespace amsmc {

struct LcmSettings {
  std::string url = "udpm://239.255.76.67:7667?ttl=0";
  std::string channel_prefix;          ///< prepended to AMSMC_SENSOR, AMSMC_COMMAND, ...
  /// The controller listens this long before it reports ready, and refuses to
  /// start if another controller publishes on its channels (0 = do not listen).
  double startup_listen_s = 0.2;
  /// The shared key that signs and verifies every message (a file of mode 0600 written by
  /// `python -m pybench keygen`); "" = unsigned, allowed only on a URL that stays on this host.
  std::string key_file;
  /// With a key: an unsigned ESTOP request is honoured too (every other unsigned message is dropped).
  bool unsigned_estop = false;
};

struct RealtimeSettings {
  int priority = 80;                   ///< SCHED_FIFO priority, 0 = leave the scheduler alone
  int cpu = -1;                        ///< CPU to pin to, -1 = none
  bool mlock = true;                   ///< mlockall(MCL_CURRENT | MCL_FUTURE)
  bool require = false;                ///< a failed set-up is fatal instead of a warning
};

}  // namespace amsmc
