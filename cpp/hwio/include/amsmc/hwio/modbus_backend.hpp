#pragma once
// IoBackend over Modbus/TCP (libmodbus): the three analog inputs are input
// registers read in one transaction (function 0x04), the valve voltage one
// holding register (function 0x06). Scaling per HwioConfig.

#include "amsmc/hwio/hwio_config.hpp"
#include "amsmc/hwio/io_backend.hpp"

struct _modbus;

namespace amsmc {

class ModbusTcpBackend final : public IoBackend {
 public:
  explicit ModbusTcpBackend(const HwioConfig& config);
  ~ModbusTcpBackend() override;
  ModbusTcpBackend(const ModbusTcpBackend&) = delete;
  ModbusTcpBackend& operator=(const ModbusTcpBackend&) = delete;

  bool connect() override;
  void disconnect() override;
  [[nodiscard]] bool connected() const override { return connected_; }
  bool read_inputs(RigInputs& out) override;
  bool write_valve(double u_v) override;
  [[nodiscard]] const std::string& last_error() const override { return last_error_; }

 private:
  void fail(const char* what);

  HwioConfig config_;
  _modbus* ctx_ = nullptr;
  bool connected_ = false;
  std::string last_error_;
};

}  // namespace amsmc
