#include "amsmc/bridge/channels.hpp"

namespace amsmc {

Channels Channels::with_prefix(const std::string& p) {
  return {p + "AMSMC_SENSOR", p + "AMSMC_COMMAND",    p + "AMSMC_TRAJECTORY",  p + "AMSMC_REQUEST",
          p + "AMSMC_STATUS", p + "AMSMC_CONFIG",     p + "AMSMC_CONFIG_SET", p + "AMSMC_CONFIG_ANSWER"};
}

SensorSample from_lcm(const sensor_t& m) {
  return {m.utime, m.seq, m.position_m, m.velocity_m_s, m.pressure_p_pa, m.pressure_n_pa};
}

void to_lcm(const SensorSample& s, sensor_t& m) {
  m.utime = s.utime_us;
  m.seq = s.seq;
  m.position_m = s.position_m;
  m.velocity_m_s = s.velocity_m_s;
  m.pressure_p_pa = s.pressure_p_pa;
  m.pressure_n_pa = s.pressure_n_pa;
}

}  // namespace amsmc
