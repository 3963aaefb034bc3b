#pragma once
// One sample of the rig's sensors as plain data: what the driver reads and the
// controller's loop consumes (the bridge translates it to and from sensor_t).

#include <cstdint>

namespace amsmc {

struct SensorSample {
  int64_t utime_us = 0;  ///< rig clock
  int64_t seq = 0;
  double position_m = 0.0;
  double velocity_m_s = 0.0;  ///< NaN when the rig has no velocity channel
  double pressure_p_pa = 0.0;
  double pressure_n_pa = 0.0;
};

}  // namespace amsmc
