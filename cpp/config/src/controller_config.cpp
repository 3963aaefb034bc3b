#include "amsmc/config/controller_config.hpp"
#include "amsmc/settings/lcm_key.hpp"
#include "amsmc/config/process_config.hpp"

#include <algorithm>
#include <sstream>

#include "amsmc/config/parameter_keys.hpp"
#include "amsmc/settings/schema.hpp"
#include "amsmc/settings/toml_reader.hpp"

namespace amsmc {
namespace {

// Where a cross-key condition's message points: the line of the key it starts
// with, when `source` (the file, or a live change's text: `lines`) gave that key.
std::string where(const ProcessConfig& p, const std::string& source, Origin lines, const std::string& message) {
  const std::size_t end = message.find_first_of(" [/");
  const int i = controller_schema().index(message.substr(0, end));
  if (i >= 0 && static_cast<std::size_t>(i) < p.provenance.size() && p.provenance[i].line > 0 &&
      p.provenance[i].origin == lines) {
    return source + ":" + std::to_string(p.provenance[i].line) + ":" + std::to_string(p.provenance[i].column) + ": ";
  }
  return source + ": ";
}

bool is_controller_key(const std::string& name) { return controller_schema().index(name) >= 0; }

// Runs `build`, a construction in the core; its refusal becomes a ConfigError that names
// the parameters by their keys (`keys`) and the line of the first.
template <typename Build>
void check(const ProcessConfig& p, const std::string& source, Origin lines, const ParameterKeys& keys, Build build) {
  try {
    build();
  } catch (const std::invalid_argument& e) {
    const std::string message = with_file_keys(e.what(), keys, is_controller_key);
    throw ConfigError(where(p, source, lines, message) + message);
  }
}

// The table of a law's keys: its name with '_' for '-' ("smc-boundary": [smc_boundary]).
std::string law_table(std::string law) {
  std::replace(law.begin(), law.end(), '-', '_');
  return law;
}

std::string loop_settings_problem(const LoopSettings& l) {
  auto problem = [](bool ok, const std::string& key, const std::string& what, double value) {
    return ok ? std::string() : key + " must be " + what + ", got " + format_value(value);
  };
  for (const std::string& p : {
           problem(std::isfinite(l.period_s) && l.period_s >= 1e-5 && l.period_s <= 1.0, "loop.period_s",
                   "in [1e-05, 1] s", l.period_s),
           problem(std::isfinite(l.watchdog_timeout_s) && l.watchdog_timeout_s > l.period_s, "loop.watchdog_timeout_s",
                   "> loop.period_s = " + format_value(l.period_s), l.watchdog_timeout_s),
           problem(l.overrun_fault_streak >= 1, "loop.overrun_fault_streak", ">= 1", l.overrun_fault_streak),
           problem(std::isfinite(l.max_dt_periods) && l.max_dt_periods >= 1.0, "loop.max_dt_periods", ">= 1 periods",
                   l.max_dt_periods),
           problem(std::isfinite(l.soft_stroke_min_m), "limits.soft_stroke_m[0]", "finite", l.soft_stroke_min_m),
           problem(std::isfinite(l.soft_stroke_max_m) && l.soft_stroke_max_m > l.soft_stroke_min_m,
                   "limits.soft_stroke_m[1]", "> limits.soft_stroke_m[0] = " + format_value(l.soft_stroke_min_m),
                   l.soft_stroke_max_m),
           problem(std::isfinite(l.velocity_max_m_s) && l.velocity_max_m_s > 0, "limits.velocity_max_m_s", "> 0",
                   l.velocity_max_m_s),
           problem(std::isfinite(l.acceleration_max_m_s2) && l.acceleration_max_m_s2 > 0,
                   "limits.acceleration_max_m_s2", "> 0", l.acceleration_max_m_s2),
           problem(std::isfinite(l.start_tolerance_m) && l.start_tolerance_m > 0, "limits.start_tolerance_m", "> 0",
                   l.start_tolerance_m),
           problem(std::isfinite(l.position_range_max_m) && l.position_range_max_m > l.position_range_min_m,
                   "limits.position_range_m[1]", "> limits.position_range_m[0] = " + format_value(l.position_range_min_m),
                   l.position_range_max_m),
           problem(std::isfinite(l.pressure_range_max_pa) && l.pressure_range_max_pa > l.pressure_range_min_pa,
                   "limits.pressure_range_pa[1]",
                   "> limits.pressure_range_pa[0] = " + format_value(l.pressure_range_min_pa), l.pressure_range_max_pa),
           problem(std::isfinite(l.velocity_range_m_s) && l.velocity_range_m_s > 0, "limits.velocity_range_m_s", "> 0",
                   l.velocity_range_m_s)}) {
    if (!p.empty()) return p;
  }
  return "";
}

std::string startup_listen_problem(double seconds) {
  return std::isfinite(seconds) && seconds >= 0.0 && seconds <= 60.0
             ? std::string()
             : "lcm.startup_listen_s must be in [0, 60] s, got " + format_value(seconds);
}

ProcessConfig read_process_config(const toml::table& root, const std::string& source) {
  const Schema<ProcessConfig>& schema = controller_schema();
  schema.reject_unknown(root, source);
  ProcessConfig p;
  p.controller.source = source;
  schema.read(root, source, p, p.provenance, Origin::kFile, [](const Key<ProcessConfig>&, const toml::node&) {});
  finish_process_config(p, source);
  return p;
}

}  // namespace

void finish_process_config(ProcessConfig& p, const std::string& source, Origin lines) {
  controller_schema().apply_derived_defaults(p, p.provenance);
  ControllerConfig& c = p.controller;
  // The settings every law shares come from [controller].
  CommonLawParameters common;
  common.u_max = c.u_max_v;
  common.g_min = c.g_min;
  c.smc.common = c.smc_boundary.smc.common = c.super_twisting.common = c.amsmc.common = c.amsmc_paper.common =
      c.backstepping.common = c.passivity.common = common;

  // The conditions across keys; the constructors are the validation.
  check(p, source, lines, {}, [&] {
    if (!(std::abs(c.safe_command_v) <= c.u_max_v)) {
      throw std::invalid_argument("controller.safe_command_v must be within +-controller.u_max_v = " +
                                  format_value(c.u_max_v) + ", got " + format_value(c.safe_command_v));
    }
  });
  check(p, source, lines, {{"model."}, {}}, [&] { PneumaticControlModel model(c.model); });
  check(p, source, lines, {{"estimator."}, {}},
        [&] { FilteredDifferentiator d(c.velocity.tau_s, c.velocity.order, "velocity_filter"); });
  check(p, source, lines, {{"estimator."}, {}},
        [&] { FirstOrderLowPass f(c.velocity.pressure_filter_tau_s, "pressure_filter"); });
  check(p, source, lines, {{"estimator.inertia_"}, {}}, [&] { c.inertia.validate(); });
  check(p, source, lines, {{"estimator.dead_time_"}, {}}, [&] { c.dead_time.validate(); });
  check(p, source, lines, {{"estimator.oscillation_", "estimator.oscillation_backoff_"}, {}},
        [&] { c.backoff.validate(); });
  for (const std::string& law : law_names()) {
    check(p, source, lines, {{law_table(law) + "."}, common_law_aliases()}, [&] { (void)make_law(c, law); });
  }
  for (const std::string& problem : {loop_settings_problem(p.loop), startup_listen_problem(p.lcm.startup_listen_s)}) {
    if (!problem.empty()) throw ConfigError(where(p, source, lines, problem) + problem);
  }
  // The [lcm] keys are not live: the key is checked once, before any socket opens.
  if (lines != Origin::kLive) {
    if (const std::string problem = lcm_key_problem(p.lcm); !problem.empty()) {
      throw ConfigError(where(p, source, lines, problem) + problem);
    }
  }
}

void override_setting(ProcessConfig& config, const std::string& name, const std::string& value,
                      const std::string& source) {
  controller_schema().set_from_text(config, config.provenance, name, value, source);
}

std::string effective_text(const ProcessConfig& config) {
  return controller_schema().effective_toml(config, config.provenance, false);
}

std::string annotated_text(const ProcessConfig& config) {
  return controller_schema().effective_toml(config, config.provenance, true);
}

std::string config_sha256(const ProcessConfig& config) { return sha256_hex(effective_text(config)); }

ControllerConfig load_controller_config(const std::string& path) { return load_process_config(path).controller; }

void validate_loop_settings(const LoopSettings& l, const std::string& source) {
  const std::string problem = loop_settings_problem(l);
  if (!problem.empty()) throw ConfigError(source + ": " + problem);
}

void validate_startup_listen(double seconds, const std::string& source) {
  const std::string problem = startup_listen_problem(seconds);
  if (!problem.empty()) throw ConfigError(source + ": " + problem);
}

ProcessConfig load_process_config(const std::string& path) { return read_process_config(parse_toml_file(path), path); }

ProcessConfig load_process_config_text(const std::string& text, const std::string& source) {
  return read_process_config(parse_toml_text(text, source), source);
}

std::unique_ptr<ControlLaw<3>> make_law(const ControllerConfig& c, const std::string& law) {
  if (law == "smc") return std::make_unique<ClassicSmc<3>>(c.smc);
  if (law == "smc-boundary") return std::make_unique<BoundaryLayerSmc<3>>(c.smc_boundary);
  if (law == "super-twisting") return std::make_unique<SuperTwistingSmc<3>>(c.super_twisting);
  if (law == "amsmc") return std::make_unique<AdaptiveMovingSmc<3>>(c.amsmc);
  if (law == "amsmc-paper") return std::make_unique<PaperAmsmc<3>>(c.amsmc_paper);
  if (law == "backstepping") return std::make_unique<Backstepping<3>>(c.backstepping);
  if (law == "passivity") return std::make_unique<PassivityBasedControl<3>>(c.passivity);
  throw ConfigError("unknown law \"" + law + "\": expected " + law_list(" or "));
}

std::vector<TrajectoryKnot> load_trajectory_knots(const std::string& path) {
  const toml::table root = parse_toml_file(path);
  const toml::array* rows = root["knots"].as_array();
  if (rows == nullptr) throw ConfigError(path + ": missing key knots (an array of [t, y, v, a, j])");
  std::vector<TrajectoryKnot> knots;
  for (std::size_t i = 0; i < rows->size(); ++i) {
    const toml::array* row = (*rows)[i].as_array();
    double values[5];
    bool ok = row != nullptr && row->size() == 5;
    for (std::size_t j = 0; ok && j < 5; ++j) {
      auto v = (*row)[j].value<double>();
      ok = v.has_value();
      if (ok) values[j] = *v;
    }
    if (!ok) {
      throw ConfigError(path + ": knots[" + std::to_string(i) + "] must be [t_s, y_m, v_m_s, a_m_s2, j_m_s3], got " +
                        describe_node((*rows)[i]));
    }
    knots.push_back({values[0], values[1], values[2], values[3], values[4]});
  }
  const KnotCheck structure = check_knot_structure(knots.data(), static_cast<int>(knots.size()));
  if (!structure.ok()) throw ConfigError(path + ": " + structure.describe());
  return knots;
}

}  // namespace amsmc
