#pragma once
// The keys every process's file shares: [lcm] and [realtime]. A file's Root
// struct provides lcm_of(root) and realtime_of(root) (found by argument-
// dependent lookup), so that one declaration serves every schema.

#include <vector>

#include "amsmc/settings/process_settings.hpp"
#include "amsmc/settings/schema.hpp"

namespace amsmc {

/// `controller`: also the keys only the controller has (it listens for another controller
/// before it starts, and takes requests).
template <class Root>
void append_process_keys(std::vector<Key<Root>>& k, bool controller) {
  k.push_back(string_key<Root>("lcm.url", "the LCM provider URL (udpm with ttl=0 keeps the traffic on this host)",
                               [](Root& c) { return &lcm_of(c).url; })
                  .text_check(check_lcm_url));
  k.push_back(string_key<Root>("lcm.channel_prefix", "prepended to AMSMC_SENSOR, AMSMC_COMMAND, ...",
                               [](Root& c) { return &lcm_of(c).channel_prefix; })
                  .text_check(check_channel_prefix));
  if (controller) {
    k.push_back(number_key<Root>(
        "lcm.startup_listen_s", "s", closed(0.0, 60.0),
        "before ready, listen this long for another controller on these channels (exit 5); 0 = off",
        [](Root& c, int) { return &lcm_of(c).startup_listen_s; }));
  }
  k.push_back(string_key<Root>("lcm.key_file",
                               "the shared key file (mode 0600, `python -m pybench keygen PATH`): every message is "
                               "signed and verified; \"\" = unsigned, refused on a URL that leaves this host",
                               [](Root& c) { return &lcm_of(c).key_file; }));
  if (controller) {
    k.push_back(boolean_key<Root>("lcm.unsigned_estop",
                                  "with a key: honour an unsigned ESTOP request too (anyone on the network can then "
                                  "stop the rig, no one can move it)",
                                  [](Root& c) { return &lcm_of(c).unsigned_estop; }));
  }
  k.push_back(integer_key<Root>("realtime.priority", "", closed(0, 99),
                                "SCHED_FIFO priority of the loop's thread, 0 = leave the scheduler alone",
                                [](Root& c) { return &realtime_of(c).priority; }));
  k.push_back(integer_key<Root>("realtime.cpu", "", closed(-1, 1023), "CPU to pin the loop's thread to, -1 = none",
                                [](Root& c) { return &realtime_of(c).cpu; }));
  k.push_back(boolean_key<Root>("realtime.mlock", "mlockall(MCL_CURRENT | MCL_FUTURE) before the loop starts",
                                [](Root& c) { return &realtime_of(c).mlock; }));
  k.push_back(boolean_key<Root>("realtime.require", "true: a failed real-time set-up is fatal (exit 3), else a warning",
                                [](Root& c) { return &realtime_of(c).require; }));
}

}  // namespace amsmc
