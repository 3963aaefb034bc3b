// The driver's file: its schema (every key once; see amsmc/settings/schema.hpp),
// loading and the cross-key conditions. The struct members' initialisers are
// the defaults; docs/reference/hwio_configuration.md is generated from this
// table (amsmc-hwio --print-schema markdown). No key of the driver changes
// while it runs.
#include "amsmc/hwio/hwio_config.hpp"

#include <algorithm>
#include <cmath>

#include "amsmc/settings/lcm_key.hpp"
#include "amsmc/settings/process_keys.hpp"
#include "amsmc/settings/toml_reader.hpp"

namespace amsmc {

uint16_t ChannelScaling::to_count(double value) const {
  const double count = std::nearbyint((value - offset) / scale);
  if (!(count > 0.0)) return 0;  // NaN too: the lowest count, never garbage
  return static_cast<uint16_t>(std::min(count, 65535.0));
}

namespace {

using H = HwioConfig;
using K = Key<H>;

// One analog channel: three keys under `table`, each reaching the ChannelScaling `at` gives.
template <ChannelScaling H::*Channel>
void channel_keys(std::vector<K>& k, const char* table_register, const char* table_scale, const char* table_offset,
                  const char* what, const char* unit) {
  k.push_back(integer_key<H>(table_register, "", closed(0, 65535), what,
                             [](H& c) { return &(c.*Channel).register_address; })
                  .needed()
                  .checked_with("the three inputs in first_register .. first_register + 2, each its own register"));
  k.push_back(number_key<H>(table_scale, unit, positive(), "engineering value = offset + scale x count (count: uint16)",
                            [](H& c, int) { return &(c.*Channel).scale; })
                  .needed());
  k.push_back(number_key<H>(table_offset, unit, finite(), "the value at count 0",
                            [](H& c, int) { return &(c.*Channel).offset; })
                  .needed());
}

const std::vector<K>& keys() {
  static const std::vector<K> table = [] {
    std::vector<K> k;
    k.push_back(string_key<H>("modbus.host", "the remote I/O module's Modbus/TCP server",
                              [](H& c) { return &c.host; })
                    .text_check(check_host));
    k.push_back(integer_key<H>("modbus.port", "", closed(1, 65535), "its TCP port (502 on a module)",
                               [](H& c) { return &c.port; }));
    k.push_back(integer_key<H>("modbus.unit_id", "", closed(0, 247), "the Modbus unit identifier",
                               [](H& c) { return &c.unit_id; }));
    k.push_back(number_key<H>("modbus.response_timeout_s", "s", open_closed(0.0, 10.0), "one transaction's time-out",
                              [](H& c, int) { return &c.response_timeout_s; }));
    k.push_back(number_key<H>("modbus.reconnect_interval_s", "s", positive(),
                              "between reconnection attempts after a link failure",
                              [](H& c, int) { return &c.reconnect_interval_s; }));
    k.push_back(integer_key<H>("inputs.first_register", "", closed(0, 65535),
                               "address of the first of the three input registers (function 0x04), read in one transaction",
                               [](H& c) { return &c.first_input_register; }));
    channel_keys<&H::position>(k, "inputs.position.register", "inputs.position.scale", "inputs.position.offset",
                               "input register of the position", "m");
    channel_keys<&H::pressure_p>(k, "inputs.pressure_p.register", "inputs.pressure_p.scale",
                                 "inputs.pressure_p.offset", "input register of chamber P's pressure (absolute)", "Pa");
    channel_keys<&H::pressure_n>(k, "inputs.pressure_n.register", "inputs.pressure_n.scale",
                                 "inputs.pressure_n.offset", "input register of chamber N's pressure (absolute)", "Pa");
    channel_keys<&H::valve>(k, "output.valve.register", "output.valve.scale", "output.valve.offset",
                            "holding register of the valve voltage (function 0x06); count = round((u - offset) / scale)",
                            "V");
    k.push_back(number_key<H>("sampling.period_s", "s", closed(1e-4, 1.0), "the driver's sample clock: a sensor_t every period",
                              [](H& c, int) { return &c.period_s; }));
    k.push_back(choice_key<H>(
        "sampling.clock", {"wall", "lockstep"},
        "\"wall\": a read at each deadline; \"lockstep\": for a module that samples per read, each read also "
        "waits for the last sample's command, and samples are stamped on the sample clock",
        [](const H& c) { return static_cast<int>(c.clock); },
        [](H& c, int i) { c.clock = static_cast<SampleClock>(i); }));
    k.push_back(integer_key<H>("watchdog.command_timeout_periods", "", at_least(1),
                               "periods with no command_t: write the safe voltage and report it",
                               [](H& c) { return &c.command_timeout_periods; }));
    k.push_back(number_key<H>("watchdog.safe_voltage_v", "V", finite(),
                              "written when the watchdog trips, on exit and on a signal",
                              [](H& c, int) { return &c.safe_voltage_v; })
                    .checked_with("within the valve output's range, offset .. offset + 65535 scale"));
    append_process_keys<H>(k, false);
    return k;
  }();
  return table;
}

}  // namespace

const Schema<HwioConfig>& hwio_schema() {
  static const Schema<HwioConfig> schema("driver's file", "amsmc-hwio", keys());
  return schema;
}

void finish_hwio_config(HwioConfig& c, const std::string& source) {
  auto at = [&](const char* key) {
    const int i = hwio_schema().index(key);
    const Provenance& p = c.provenance[static_cast<std::size_t>(i)];
    return p.origin == Origin::kFile ? source + ":" + std::to_string(p.line) + ":" + std::to_string(p.column) + ": "
                                     : source + ": ";
  };
  const std::pair<const ChannelScaling*, const char*> inputs[] = {{&c.position, "inputs.position.register"},
                                                                   {&c.pressure_p, "inputs.pressure_p.register"},
                                                                   {&c.pressure_n, "inputs.pressure_n.register"}};
  for (const auto& [ch, key] : inputs) {
    const int offset = ch->register_address - c.first_input_register;
    if (offset < 0 || offset > 2) {
      throw ConfigError(at(key) + key + " must lie in inputs.first_register .. first_register + 2 (one read), got " +
                        std::to_string(ch->register_address));
    }
  }
  if (c.position.register_address == c.pressure_p.register_address ||
      c.position.register_address == c.pressure_n.register_address ||
      c.pressure_p.register_address == c.pressure_n.register_address) {
    throw ConfigError(at("inputs.pressure_n.register") +
                      "inputs: position, pressure_p and pressure_n must use three different registers");
  }
  const double lo = c.valve.to_value(0), hi = c.valve.to_value(65535);
  if (!(c.safe_voltage_v >= lo && c.safe_voltage_v <= hi)) {
    throw ConfigError(at("watchdog.safe_voltage_v") + "watchdog.safe_voltage_v must be within the valve's range [" +
                      format_value(lo) + ", " + format_value(hi) + "] V, got " + format_value(c.safe_voltage_v));
  }
  // Before any socket opens: off the host, no start without a key.
  if (const std::string problem = lcm_key_problem(c.lcm); !problem.empty()) {
    throw ConfigError(at(c.lcm.key_file.empty() ? "lcm.url" : "lcm.key_file") + problem);
  }
}

HwioConfig load_hwio_config(const std::string& path) {
  const toml::table root = parse_toml_file(path);
  const Schema<HwioConfig>& schema = hwio_schema();
  schema.reject_unknown(root, path);
  HwioConfig c;
  c.source = path;
  schema.read(root, path, c, c.provenance, Origin::kFile, [](const K&, const toml::node&) {});
  finish_hwio_config(c, path);
  return c;
}

void override_setting(HwioConfig& config, const std::string& name, const std::string& value,
                      const std::string& source) {
  hwio_schema().set_from_text(config, config.provenance, name, value, source);
}

std::string annotated_text(const HwioConfig& config) {
  return hwio_schema().effective_toml(config, config.provenance, true);
}

}  // namespace amsmc
