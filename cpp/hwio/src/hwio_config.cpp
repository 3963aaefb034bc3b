#include "amsmc/hwio/hwio_config.hpp"

#include <algorithm>
#include <cmath>

#include "amsmc/config/toml_reader.hpp"

namespace amsmc {

uint16_t ChannelScaling::to_count(double value) const {
  const double count = std::nearbyint((value - offset) / scale);
  if (!(count > 0.0)) return 0;  // NaN too: the lowest count, never garbage
  return static_cast<uint16_t>(std::min(count, 65535.0));
}

namespace {

ChannelScaling read_channel(const TomlReader& r, const std::string& key) {
  ChannelScaling c;
  const double address = r.number(key + ".register");
  if (!(address >= 0.0 && address <= 65535.0 && address == std::floor(address))) {
    r.fail(key + ".register must be an integer in [0, 65535], got " + format_value(address));
  }
  c.register_address = static_cast<int>(address);
  c.scale = r.number(key + ".scale");
  if (!(std::isfinite(c.scale) && c.scale > 0.0)) r.fail(key + ".scale must be > 0, got " + format_value(c.scale));
  c.offset = r.number(key + ".offset");
  if (!std::isfinite(c.offset)) r.fail(key + ".offset must be finite, got " + format_value(c.offset));
  return c;
}

}  // namespace

HwioConfig load_hwio_config(const std::string& path) {
  const toml::table root = parse_toml_file(path);
  const TomlReader r(root, path);
  HwioConfig c;
  c.source = path;
  c.host = r.string_or("modbus.host", c.host);
  c.port = r.integer_or("modbus.port", c.port);
  if (c.port < 1 || c.port > 65535) r.fail("modbus.port must be in [1, 65535], got " + std::to_string(c.port));
  c.unit_id = r.integer_or("modbus.unit_id", c.unit_id);
  if (c.unit_id < 0 || c.unit_id > 247) r.fail("modbus.unit_id must be in [0, 247], got " + std::to_string(c.unit_id));
  c.response_timeout_s = r.number_or("modbus.response_timeout_s", c.response_timeout_s);
  if (!(c.response_timeout_s > 0.0 && c.response_timeout_s <= 10.0)) {
    r.fail("modbus.response_timeout_s must be in (0, 10] s, got " + format_value(c.response_timeout_s));
  }
  c.reconnect_interval_s = r.number_or("modbus.reconnect_interval_s", c.reconnect_interval_s);
  if (!(c.reconnect_interval_s > 0.0)) {
    r.fail("modbus.reconnect_interval_s must be > 0, got " + format_value(c.reconnect_interval_s));
  }
  c.first_input_register = r.integer_or("inputs.first_register", c.first_input_register);
  c.position = read_channel(r, "inputs.position");
  c.pressure_p = read_channel(r, "inputs.pressure_p");
  c.pressure_n = read_channel(r, "inputs.pressure_n");
  c.valve = read_channel(r, "output.valve");
  for (const auto* ch : {&c.position, &c.pressure_p, &c.pressure_n}) {
    const int offset = ch->register_address - c.first_input_register;
    if (offset < 0 || offset > 2) {
      r.fail("inputs: registers must lie in inputs.first_register .. first_register + 2 (one read), got " +
             std::to_string(ch->register_address));
    }
  }
  if (c.position.register_address == c.pressure_p.register_address ||
      c.position.register_address == c.pressure_n.register_address ||
      c.pressure_p.register_address == c.pressure_n.register_address) {
    r.fail("inputs: position, pressure_p and pressure_n must use three different registers");
  }
  c.period_s = r.number_or("sampling.period_s", c.period_s);
  if (!(c.period_s >= 1e-4 && c.period_s <= 1.0)) {
    r.fail("sampling.period_s must be in [1e-4, 1] s, got " + format_value(c.period_s));
  }
  c.clock = r.choice_or("sampling.clock", "wall",
                        {std::pair{"wall", SampleClock::Wall}, std::pair{"lockstep", SampleClock::Lockstep}});
  c.command_timeout_periods = r.integer_or("watchdog.command_timeout_periods", c.command_timeout_periods);
  if (c.command_timeout_periods < 1) {
    r.fail("watchdog.command_timeout_periods must be >= 1, got " + std::to_string(c.command_timeout_periods));
  }
  c.safe_voltage_v = r.number_or("watchdog.safe_voltage_v", c.safe_voltage_v);
  const double lo = c.valve.to_value(0), hi = c.valve.to_value(65535);
  if (!(c.safe_voltage_v >= lo && c.safe_voltage_v <= hi)) {
    r.fail("watchdog.safe_voltage_v must be within the valve's range [" + format_value(lo) + ", " + format_value(hi) +
           "] V, got " + format_value(c.safe_voltage_v));
  }
  c.realtime.priority = 70;  // the driver's default: below the controller's 80
  read_process_settings(r, c.lcm, c.realtime);
  return c;
}

}  // namespace amsmc
