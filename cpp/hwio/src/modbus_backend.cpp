#include "amsmc/hwio/modbus_backend.hpp"

#include <modbus.h>

#include <cerrno>
#include <cmath>
#include <cstdint>

namespace amsmc {

ModbusTcpBackend::ModbusTcpBackend(const HwioConfig& config) : config_(config) {
  last_error_.reserve(256);
}

ModbusTcpBackend::~ModbusTcpBackend() { disconnect(); }

void ModbusTcpBackend::fail(const char* what) {
  last_error_.assign(what);
  last_error_.append(": ");
  last_error_.append(modbus_strerror(errno));
  disconnect();
}

bool ModbusTcpBackend::connect() {
  disconnect();
  ctx_ = modbus_new_tcp(config_.host.c_str(), config_.port);
  if (ctx_ == nullptr) {
    last_error_ = "modbus_new_tcp failed";
    return false;
  }
  modbus_set_slave(ctx_, config_.unit_id);
  const double t = config_.response_timeout_s;
  const auto seconds = static_cast<uint32_t>(t);
  const auto micros = static_cast<uint32_t>(std::lround((t - seconds) * 1e6));
  modbus_set_response_timeout(ctx_, seconds, micros);
  if (modbus_connect(ctx_) != 0) {
    fail("connect");
    return false;
  }
  connected_ = true;
  return true;
}

void ModbusTcpBackend::disconnect() {
  if (ctx_ != nullptr) {
    modbus_close(ctx_);
    modbus_free(ctx_);
    ctx_ = nullptr;
  }
  connected_ = false;
}

bool ModbusTcpBackend::read_inputs(RigInputs& out) {
  if (!connected_) return false;
  uint16_t regs[3];
  if (modbus_read_input_registers(ctx_, config_.first_input_register, 3, regs) != 3) {
    fail("read input registers");
    return false;
  }
  const int base = config_.first_input_register;
  out.position_m = config_.position.to_value(regs[config_.position.register_address - base]);
  out.pressure_p_pa = config_.pressure_p.to_value(regs[config_.pressure_p.register_address - base]);
  out.pressure_n_pa = config_.pressure_n.to_value(regs[config_.pressure_n.register_address - base]);
  return true;
}

bool ModbusTcpBackend::write_valve(double u_v) {
  if (!connected_) return false;
  if (modbus_write_register(ctx_, config_.valve.register_address, config_.valve.to_count(u_v)) != 1) {
    fail("write valve register");
    return false;
  }
  return true;
}

}  // namespace amsmc
