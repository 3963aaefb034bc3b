#pragma once
// What a rig's I/O must offer the driver: read the position and pressures,
// write the valve voltage. The Modbus/TCP backend is one; a fake one drives
// the driver's tests.

#include <string>

namespace amsmc {

struct RigInputs {
  double position_m = 0.0;
  double pressure_p_pa = 0.0;
  double pressure_n_pa = 0.0;
};

class IoBackend {
 public:
  virtual ~IoBackend() = default;
  /// Opens the link; false (and last_error()) when it cannot.
  virtual bool connect() = 0;
  virtual void disconnect() = 0;
  [[nodiscard]] virtual bool connected() const = 0;
  /// One read of every input; false on a link or protocol error.
  virtual bool read_inputs(RigInputs& out) = 0;
  /// One write of the valve voltage (V); false on error.
  virtual bool write_valve(double u_v) = 0;
  [[nodiscard]] virtual const std::string& last_error() const = 0;
};

}  // namespace amsmc
