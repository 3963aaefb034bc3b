#include "amsmc/config/controller_config.hpp"
#include "amsmc/config/process_config.hpp"

#include <algorithm>
#include <sstream>

#include "amsmc/config/toml_reader.hpp"

namespace amsmc {
namespace {

PneumaticParameters read_model(const TomlReader& r) {
  PneumaticParameters m;
  m.mass_kg = r.number("model.mass_kg");
  m.stroke_m = r.number("model.stroke_m");
  m.piston_area_p_m2 = r.number("model.piston_area_p_m2");
  m.piston_area_n_m2 = r.number("model.piston_area_n_m2");
  m.dead_volume_p_m3 = r.number("model.dead_volume_p_m3");
  m.dead_volume_n_m3 = r.number("model.dead_volume_n_m3");
  m.viscous_friction_n_s_per_m = r.number("model.viscous_friction_n_s_per_m");
  m.polytropic_k = r.number("model.polytropic_k");
  m.gas_constant_j_per_kg_k = r.number("model.gas_constant_j_per_kg_k");
  m.temperature_k = r.number("model.temperature_k");
  m.supply_pressure_pa = r.number("model.supply_pressure_pa");
  m.exhaust_pressure_pa = r.number("model.exhaust_pressure_pa");
  ValvePolynomials& v = m.valve;
  v.pressure_unit_pa = r.number("model.valve.pressure_unit_pa");
  const Eigen::Vector2d range = r.vector<2>("model.valve.working_range_pa");
  v.working_range_min_pa = range(0);
  v.working_range_max_pa = range(1);
  v.phi_kg_per_s = r.vector<6>("model.valve.phi_kg_per_s");
  v.psi_positive_kg_per_s_per_v = r.vector<6>("model.valve.psi_pos_kg_per_s_per_v");
  v.psi_negative_kg_per_s_per_v = r.vector<6>("model.valve.psi_neg_kg_per_s_per_v");
  return m;
}

// The robust-adaptation options of [amsmc]; each absent key keeps the
// core's default, which is the paper's law (README, "Where the paper is loose").
void read_robust_adaptation(const TomlReader& r, AdaptiveMovingSmcParameters<3>& a) {
  a.surface_set = r.choice_or("amsmc.surface_set", "box",
                               {std::pair{"box", SurfaceSet::kBox}, std::pair{"damped", SurfaceSet::kDamped}});
  a.zeta_min = r.number_or("amsmc.zeta_min", a.zeta_min);
  a.omega_min_rad_s = r.number_or("amsmc.omega_min_rad_s", a.omega_min_rad_s);
  a.omega_max_rad_s = r.number_or("amsmc.omega_max_rad_s", a.omega_max_rad_s);
  a.leakage_c = r.number_or("amsmc.leakage_c", a.leakage_c);
  a.leakage_theta = r.number_or("amsmc.leakage_theta", a.leakage_theta);
  a.theta_normalisation = r.number_or("amsmc.theta_normalisation", a.theta_normalisation);
  a.c_normalisation = r.number_or("amsmc.c_normalisation", a.c_normalisation);
  a.integral_gain = r.number_or("amsmc.integral_gain", a.integral_gain);
  a.integral_limit = r.number_or("amsmc.integral_limit", a.integral_limit);
  a.disturbance_observer_rad_s = r.number_or("amsmc.disturbance_observer_rad_s", a.disturbance_observer_rad_s);
  a.disturbance_observer_limit = r.number_or("amsmc.disturbance_observer_limit", a.disturbance_observer_limit);
  a.surface_bandwidth_ratio = r.number_or("amsmc.surface_bandwidth_ratio", a.surface_bandwidth_ratio);
  a.observer_bandwidth_ratio = r.number_or("amsmc.observer_bandwidth_ratio", a.observer_bandwidth_ratio);
  a.saturated_adaptation = r.choice_or(
      "amsmc.saturated_adaptation", "freeze",
      {std::pair{"freeze", SaturatedAdaptation::kFreeze}, std::pair{"leak", SaturatedAdaptation::kLeak},
       std::pair{"conditional", SaturatedAdaptation::kConditional}});
}

template <typename Build>
void check(const TomlReader& r, Build build) {
  try {
    build();
  } catch (const std::invalid_argument& e) {
    r.fail(e.what());
  }
}

}  // namespace

namespace {

ControllerConfig read_controller(const TomlReader& r, const std::string& path) {
  ControllerConfig c;
  c.source = path;
  c.law = r.string_or("controller.law", "amsmc");
  if (std::find(law_names().begin(), law_names().end(), c.law) == law_names().end()) {
    r.fail("controller.law must be one of " + law_list() + ", got \"" + c.law + "\"");
  }
  c.u_max_v = r.number_or("controller.u_max_v", 10.0);
  c.safe_command_v = r.number_or("controller.safe_command_v", 0.0);
  if (!(std::abs(c.safe_command_v) <= c.u_max_v)) {
    r.fail("controller.safe_command_v must be within +-controller.u_max_v = " + format_value(c.u_max_v) + ", got " +
           format_value(c.safe_command_v));
  }
  CommonLawParameters common;
  common.u_max = c.u_max_v;
  common.g_min = r.number_or("controller.g_min", 1.0e-6);

  c.model = read_model(r);
  c.velocity.tau_s = r.number_or("estimator.velocity_filter_tau_s", 0.002);
  c.velocity.order = r.integer_or("estimator.velocity_filter_order", 2);
  c.velocity.pressure_filter_tau_s = r.number_or("estimator.pressure_filter_tau_s", 0.0);
  InertiaEstimatorParameters& in = c.inertia;
  in.enabled = r.boolean_or("estimator.inertia", in.enabled);
  using P = InertiaEstimatorParameters;
  for (const auto& [key, field] :
       {std::pair{"filter_hz", &P::filter_hz}, std::pair{"memory_s", &P::memory_s},
        std::pair{"min_acceleration_m_s2", &P::min_acceleration_m_s2}, std::pair{"min_speed_m_s", &P::min_speed_m_s},
        std::pair{"ratio_min", &P::ratio_min}, std::pair{"ratio_max", &P::ratio_max},
        std::pair{"ratio_initial", &P::ratio_initial}, std::pair{"ratio_time_constant_s", &P::ratio_time_constant_s},
        std::pair{"ratio_rise_time_constant_s", &P::ratio_rise_time_constant_s},
        std::pair{"max_relative_std", &P::max_relative_std}}) {
    in.*field = r.number_or(std::string("estimator.inertia_") + key, in.*field);
  }
  in.min_updates = r.integer_or("estimator.inertia_min_updates", in.min_updates);
  DeadTimeEstimatorParameters& dt = c.dead_time;
  dt.enabled = r.boolean_or("estimator.dead_time", dt.enabled);
  using D = DeadTimeEstimatorParameters;
  for (const auto& [key, field] :
       {std::pair{"memory_s", &D::memory_s}, std::pair{"min_excitation", &D::min_excitation},
        std::pair{"min_gain", &D::min_gain}, std::pair{"max_std_s", &D::max_std_s}, std::pair{"initial_s", &D::initial_s},
        std::pair{"rise_time_constant_s", &D::rise_time_constant_s},
        std::pair{"fall_time_constant_s", &D::fall_time_constant_s},
        std::pair{"bandwidth_product", &D::bandwidth_product}}) {
    dt.*field = r.number_or(std::string("estimator.dead_time_") + key, dt.*field);
  }
  dt.min_updates = r.integer_or("estimator.dead_time_min_updates", dt.min_updates);
  OscillationBackoffParameters& ob = c.backoff;
  ob.enabled = r.boolean_or("estimator.oscillation_backoff", ob.enabled);
  ob.reversals = r.number_or("estimator.oscillation_reversals", ob.reversals);
  ob.memory_s = r.number_or("estimator.oscillation_memory_s", ob.memory_s);
  ob.step = r.number_or("estimator.oscillation_backoff_step", ob.step);
  ob.floor = r.number_or("estimator.oscillation_backoff_floor", ob.floor);

  // Each fixed-surface law may have its own c; [surface].c is the default.
  const Eigen::Vector2d surface = r.vector<2>("surface.c");
  auto surface_of = [&](const std::string& law) {
    return r.find(law + ".c") != nullptr ? r.vector<2>(law + ".c") : surface;
  };
  c.smc.c = surface_of("smc");
  c.smc.eta = r.number("smc.eta");
  c.smc.common = common;
  c.smc_boundary.smc.c = surface_of("smc_boundary");
  c.smc_boundary.smc.eta = r.number("smc_boundary.eta");
  c.smc_boundary.smc.common = common;
  c.smc_boundary.boundary_width = r.number("smc_boundary.boundary_width");
  c.super_twisting.c = surface_of("super_twisting");
  c.super_twisting.lambda = r.number("super_twisting.lambda");
  c.super_twisting.alpha = r.number("super_twisting.alpha");
  c.super_twisting.common = common;

  // The laws without a sliding surface of their own.
  c.backstepping.k = r.vector<3>("backstepping.k");
  c.backstepping.rho = r.number_or("backstepping.rho", 0.0);
  c.backstepping.epsilon = r.number_or("backstepping.epsilon", 1.0);
  c.backstepping.common = common;
  c.passivity.lambda = r.number("passivity.lambda");
  c.passivity.k_s = r.number("passivity.k_s");
  c.passivity.k_z = r.number("passivity.k_z");
  c.passivity.gamma = r.number("passivity.gamma");
  c.passivity.common = common;

  AdaptiveMovingSmcParameters<3>& a = c.amsmc;
  a.c_initial = r.vector<2>("amsmc.c_initial");
  a.gamma_c = r.vector<2>("amsmc.gamma_c");
  a.c_min = r.vector<2>("amsmc.c_min");
  a.c_max = r.vector<2>("amsmc.c_max");
  a.c_bound = r.vector<2>("amsmc.c_bound");
  a.theta_initial = r.vector<2>("amsmc.theta_initial");
  a.gamma_theta = r.vector<2>("amsmc.gamma_theta");
  a.theta_min = r.vector<2>("amsmc.theta_min");
  a.theta_max = r.vector<2>("amsmc.theta_max");
  a.theta_bound = r.number("amsmc.theta_bound");
  a.dead_zone = r.number("amsmc.dead_zone");
  a.s_dot_filter_tau_s = r.number("amsmc.s_dot_filter_tau_s");
  a.s_dot_filter_order = r.integer_or("amsmc.s_dot_filter_order", 1);
  read_robust_adaptation(r, a);
  a.common = common;

  // Construct everything once: the constructors are the validation.
  check(r, [&] { PneumaticControlModel model(c.model); });
  check(r, [&] { FilteredDifferentiator d(c.velocity.tau_s, c.velocity.order, "estimator.velocity_filter"); });
  check(r, [&] { FirstOrderLowPass f(c.velocity.pressure_filter_tau_s, "estimator.pressure_filter"); });
  check(r, [&] { c.inertia.validate(); });
  check(r, [&] { c.dead_time.validate(); });
  check(r, [&] { c.backoff.validate(); });
  for (const std::string& law : law_names()) check(r, [&] { (void)make_law(c, law); });
  return c;
}

void require_setting(bool ok, const std::string& source, const std::string& key, const std::string& what,
                     double value) {
  if (!ok) throw ConfigError(source + ": " + key + " must be " + what + ", got " + format_value(value));
}

}  // namespace

ControllerConfig load_controller_config(const std::string& path) {
  const toml::table root = parse_toml_file(path);
  return read_controller(TomlReader(root, path), path);
}

void validate_loop_settings(const LoopSettings& l, const std::string& source) {
  require_setting(std::isfinite(l.period_s) && l.period_s >= 1e-5 && l.period_s <= 1.0, source, "loop.period_s",
                  "in [1e-5, 1] s", l.period_s);
  require_setting(std::isfinite(l.watchdog_timeout_s) && l.watchdog_timeout_s > l.period_s, source,
                  "loop.watchdog_timeout_s", "> loop.period_s = " + format_value(l.period_s), l.watchdog_timeout_s);
  require_setting(l.overrun_fault_streak >= 1, source, "loop.overrun_fault_streak", ">= 1", l.overrun_fault_streak);
  require_setting(std::isfinite(l.max_dt_periods) && l.max_dt_periods >= 1.0, source, "loop.max_dt_periods", ">= 1",
                  l.max_dt_periods);
  require_setting(std::isfinite(l.soft_stroke_max_m) && l.soft_stroke_max_m > l.soft_stroke_min_m, source,
                  "limits.soft_stroke_m[1]", "> limits.soft_stroke_m[0] = " + format_value(l.soft_stroke_min_m),
                  l.soft_stroke_max_m);
  require_setting(std::isfinite(l.soft_stroke_min_m), source, "limits.soft_stroke_m[0]", "finite", l.soft_stroke_min_m);
  require_setting(std::isfinite(l.velocity_max_m_s) && l.velocity_max_m_s > 0, source, "limits.velocity_max_m_s",
                  "> 0", l.velocity_max_m_s);
  require_setting(std::isfinite(l.acceleration_max_m_s2) && l.acceleration_max_m_s2 > 0, source,
                  "limits.acceleration_max_m_s2", "> 0", l.acceleration_max_m_s2);
  require_setting(std::isfinite(l.start_tolerance_m) && l.start_tolerance_m > 0, source, "limits.start_tolerance_m",
                  "> 0", l.start_tolerance_m);
  require_setting(l.position_range_max_m > l.position_range_min_m, source, "limits.position_range_m[1]",
                  "> limits.position_range_m[0] = " + format_value(l.position_range_min_m), l.position_range_max_m);
  require_setting(l.pressure_range_max_pa > l.pressure_range_min_pa, source, "limits.pressure_range_pa[1]",
                  "> limits.pressure_range_pa[0] = " + format_value(l.pressure_range_min_pa), l.pressure_range_max_pa);
  require_setting(std::isfinite(l.velocity_range_m_s) && l.velocity_range_m_s > 0, source,
                  "limits.velocity_range_m_s", "> 0", l.velocity_range_m_s);
}

namespace {

ProcessConfig read_process_config(const toml::table& root, const std::string& path) {
  const TomlReader r(root, path);
  ProcessConfig p;
  p.controller = read_controller(r, path);
  LoopSettings& l = p.loop;
  l.clock = r.choice_or("loop.clock", "sensor",
                         {std::pair{"sensor", ClockMode::kSensor}, std::pair{"internal", ClockMode::kInternal}});
  l.period_s = r.number_or("loop.period_s", l.period_s);
  l.watchdog_timeout_s = r.number_or("loop.watchdog_timeout_s", l.watchdog_timeout_s);
  l.overrun_fault_streak = r.integer_or("loop.overrun_fault_streak", l.overrun_fault_streak);
  l.max_dt_periods = r.number_or("loop.max_dt_periods", l.max_dt_periods);
  if (r.find("limits.soft_stroke_m") != nullptr) {
    const Eigen::Vector2d v = r.vector<2>("limits.soft_stroke_m");
    l.soft_stroke_min_m = v(0);
    l.soft_stroke_max_m = v(1);
  }
  if (r.find("limits.position_range_m") != nullptr) {
    const Eigen::Vector2d v = r.vector<2>("limits.position_range_m");
    l.position_range_min_m = v(0);
    l.position_range_max_m = v(1);
  }
  if (r.find("limits.pressure_range_pa") != nullptr) {
    const Eigen::Vector2d v = r.vector<2>("limits.pressure_range_pa");
    l.pressure_range_min_pa = v(0);
    l.pressure_range_max_pa = v(1);
  }
  l.velocity_max_m_s = r.number_or("limits.velocity_max_m_s", l.velocity_max_m_s);
  l.acceleration_max_m_s2 = r.number_or("limits.acceleration_max_m_s2", l.acceleration_max_m_s2);
  l.start_tolerance_m = r.number_or("limits.start_tolerance_m", l.start_tolerance_m);
  l.velocity_range_m_s = r.number_or("limits.velocity_range_m_s", l.velocity_range_m_s);
  validate_loop_settings(l, path);

  read_process_settings(r, p.lcm, p.realtime);
  p.lcm.startup_listen_s = r.number_or("lcm.startup_listen_s", p.lcm.startup_listen_s);
  validate_startup_listen(p.lcm.startup_listen_s, path);
  return p;
}

}  // namespace

void validate_startup_listen(double seconds, const std::string& source) {
  require_setting(std::isfinite(seconds) && seconds >= 0.0 && seconds <= 60.0, source, "lcm.startup_listen_s",
                  "in [0, 60] s", seconds);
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
                        TomlReader::describe((*rows)[i]));
    }
    knots.push_back({values[0], values[1], values[2], values[3], values[4]});
  }
  const KnotCheck structure = check_knot_structure(knots.data(), static_cast<int>(knots.size()));
  if (!structure.ok()) throw ConfigError(path + ": " + structure.describe());
  return knots;
}

}  // namespace amsmc
