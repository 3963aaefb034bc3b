#pragma once
// What the driver and the controller both speak on LCM: the channel names
// behind a prefix, and the sensor sample as sensor_t (the driver publishes it,
// the controller's bridge takes it in). The rest of the controller's
// translation is the LCM bridge's (amsmc/bridge/lcm_bridge.hpp).

#include <string>

#include "amsmc/base/sensor_sample.hpp"
#include "amsmc/sensor_t.hpp"

namespace amsmc {

/// Channel names behind an optional prefix.
struct Channels {
  std::string sensor, command, trajectory, request, status;
  std::string config;         ///< config_t: the effective configuration
  std::string config_set;     ///< config_set_t: live changes to it
  std::string config_answer;  ///< config_answer_t: the answers
  static Channels with_prefix(const std::string& prefix);
};

SensorSample from_lcm(const sensor_t& m);
void to_lcm(const SensorSample& s, sensor_t& m);

}  // namespace amsmc
