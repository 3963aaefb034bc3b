// The controller file's schema: every key of amsmc-controller's TOML once
// (see schema.hpp for what a key declares and why it is a C++ table). The
// struct members' initialisers are the defaults; docs/reference/configuration.md
// is generated from this table (amsmc-controller --print-schema markdown).
//
// Live keys (Change::kLive, `.live()`) may be changed while the controller
// runs (config_set_t, `python -m pybench ctl set`): the gains of the laws. The
// model, the estimators, the loop, the limits, LCM and real time take a
// restart. Of AMSMC's keys, those that define the sets c_hat and theta_hat are
// kept in (c_min, c_max, c_bound, theta_min, theta_max, theta_bound) take a
// restart too: changed
// under a running estimate they could leave it outside its own set, where the
// projection's argument no longer holds. The S' filter's time constant and
// order are the filter's state's meaning, and take a restart as well.

#include <algorithm>

#include "amsmc/config/process_config.hpp"
#include "amsmc/settings/process_keys.hpp"

namespace amsmc {
namespace {

using P = ProcessConfig;
using K = Key<P>;

K number(const char* name, const char* unit, Range range, const char* description, double* (*at)(P&, int)) {
  return number_key<P>(name, unit, range, description, at);
}
K numbers(const char* name, int count, const char* unit, Range range, const char* description,
          double* (*at)(P&, int)) {
  return numbers_key<P>(name, count, unit, range, description, at);
}
K integer(const char* name, const char* unit, Range range, const char* description, int* (*at)(P&)) {
  return integer_key<P>(name, unit, range, description, at);
}
K boolean(const char* name, const char* description, bool* (*at)(P&)) { return boolean_key<P>(name, description, at); }

// The conditions checked in code, named once each.
constexpr const char* kHurwitzSurface = "h(p) = p^2 + c_2 p + c_1 Hurwitz (the law's constructor)";
constexpr const char* kAmsmcSet =
    "amsmc.c_min < amsmc.c_max; c_initial in [c_min, min(c_max, c_bound)]; the box [c_min, c_max] Hurwitz "
    "(Kharitonov)";
constexpr const char* kAmsmcTheta =
    "amsmc.theta_min <= theta_initial <= theta_max; ||theta_min|| < theta_bound; ||theta_initial|| <= theta_bound";
constexpr const char* kPaperSet =
    "amsmc_paper.c_min < c_bound; c_initial in [c_min, c_bound]; the box [c_min, c_bound] Hurwitz (Kharitonov)";
constexpr const char* kPaperTheta = "||amsmc_paper.theta_initial|| <= amsmc_paper.theta_bound";
constexpr const char* kValve = "psi_pos and psi_neg > 0 over model.valve.working_range_pa (the model's constructor)";

const std::vector<K>& keys() {
  static const std::vector<K> table = [] {
    std::vector<K> k;
    // [controller]
    k.push_back(choice_key<P>(
        "controller.law", {"smc", "smc-boundary", "super-twisting", "amsmc", "amsmc-paper", "backstepping", "passivity"},
        "the control law the loop runs (every law's gains are checked at load, whichever runs)",
        [](const P& c) {
          const auto& names = law_names();
          return static_cast<int>(std::find(names.begin(), names.end(), c.controller.law) - names.begin());
        },
        [](P& c, int i) { c.controller.law = law_names()[static_cast<std::size_t>(i)]; }));
    k.push_back(number("controller.u_max_v", "V", positive(), "saturation of the valve command: |u| <= u_max_v",
                       [](P& c, int) { return &c.controller.u_max_v; }));
    k.push_back(number("controller.safe_command_v", "V", finite(), "the command in IDLE and FAULT, and on exit",
                       [](P& c, int) { return &c.controller.safe_command_v; })
                    .checked_with("|controller.safe_command_v| <= controller.u_max_v"));
    k.push_back(number("controller.g_min", "m/s^3/V", positive(),
                       "|g| below this is degenerate (Assumption 2): the step faults (fault_code 4)",
                       [](P& c, int) { return &c.controller.g_min; }));

    // [model]: what `pybench identify` writes.
    k.push_back(number("model.mass_kg", "kg", positive(), "moving mass M of eq. 31",
                       [](P& c, int) { return &c.controller.model.mass_kg; }).needed());
    k.push_back(number("model.stroke_m", "m", positive(), "stroke L: y in [-L/2, L/2]",
                       [](P& c, int) { return &c.controller.model.stroke_m; }).needed());
    k.push_back(number("model.piston_area_p_m2", "m^2", positive(), "piston area S_P on chamber P's side",
                       [](P& c, int) { return &c.controller.model.piston_area_p_m2; }).needed());
    k.push_back(number("model.piston_area_n_m2", "m^2", positive(), "piston area S_N on chamber N's side (rod side)",
                       [](P& c, int) { return &c.controller.model.piston_area_n_m2; }).needed());
    k.push_back(number("model.dead_volume_p_m3", "m^3", positive(), "dead volume of chamber P (eq. 35)",
                       [](P& c, int) { return &c.controller.model.dead_volume_p_m3; }).needed());
    k.push_back(number("model.dead_volume_n_m3", "m^3", positive(), "dead volume of chamber N (eq. 36)",
                       [](P& c, int) { return &c.controller.model.dead_volume_n_m3; }).needed());
    k.push_back(number("model.viscous_friction_n_s_per_m", "N s/m", non_negative(), "viscous friction b of eq. 31",
                       [](P& c, int) { return &c.controller.model.viscous_friction_n_s_per_m; }).needed());
    k.push_back(number("model.polytropic_k", "", closed(1.0, 1.4), "polytropic exponent k (1: isothermal, 1.4: adiabatic)",
                       [](P& c, int) { return &c.controller.model.polytropic_k; }).needed());
    k.push_back(number("model.gas_constant_j_per_kg_k", "J/(kg K)", positive(), "gas constant r of air",
                       [](P& c, int) { return &c.controller.model.gas_constant_j_per_kg_k; }).needed());
    k.push_back(number("model.temperature_k", "K", positive(), "supply temperature T_s",
                       [](P& c, int) { return &c.controller.model.temperature_k; }).needed());
    k.push_back(number("model.supply_pressure_pa", "Pa", positive(), "supply pressure P_S (absolute)",
                       [](P& c, int) { return &c.controller.model.supply_pressure_pa; })
                    .needed()
                    .checked_with("model.supply_pressure_pa > model.exhaust_pressure_pa"));
    k.push_back(number("model.exhaust_pressure_pa", "Pa", positive(), "exhaust pressure P_E (absolute)",
                       [](P& c, int) { return &c.controller.model.exhaust_pressure_pa; }).needed());
    // [model.valve]: eq. 37, q_m(u, p) = phi(p) + psi(p, sgn u) u.
    k.push_back(number("model.valve.pressure_unit_pa", "Pa", positive(),
                       "the polynomials' variable is x = p / pressure_unit_pa",
                       [](P& c, int) { return &c.controller.model.valve.pressure_unit_pa; }).needed());
    k.push_back(numbers("model.valve.working_range_pa", 2, "Pa", positive(),
                        "[low, high]: p is clamped into it before the polynomials are evaluated",
                        [](P& c, int i) {
                          return i == 0 ? &c.controller.model.valve.working_range_min_pa
                                        : &c.controller.model.valve.working_range_max_pa;
                        })
                    .needed()
                    .checked_with("model.valve.working_range_pa[0] < [1]"));
    k.push_back(numbers("model.valve.phi_kg_per_s", 6, "kg/s", finite(), "phi(x), coefficients of x^0..x^5",
                        [](P& c, int i) { return &c.controller.model.valve.phi_kg_per_s(i); }).needed());
    k.push_back(numbers("model.valve.psi_pos_kg_per_s_per_v", 6, "kg/(s V)", finite(),
                        "psi(x) for u > 0, coefficients of x^0..x^5",
                        [](P& c, int i) { return &c.controller.model.valve.psi_positive_kg_per_s_per_v(i); })
                    .needed()
                    .checked_with(kValve));
    k.push_back(numbers("model.valve.psi_neg_kg_per_s_per_v", 6, "kg/(s V)", finite(),
                        "psi(x) for u < 0, coefficients of x^0..x^5",
                        [](P& c, int i) { return &c.controller.model.valve.psi_negative_kg_per_s_per_v(i); })
                    .needed()
                    .checked_with(kValve));
    k.push_back(number("model.valve.max_relative_fit_error", "", non_negative(),
                       "the fit's largest error relative to the full-scale flow, as the identification "
                       "reported it (a record: the controller does not use it)",
                       [](P& c, int) { return &c.controller.model_fit_error; }).absent_ok());

    // [estimator]: the velocity and pressure filters, and the three online estimators.
    k.push_back(number("estimator.velocity_filter_tau_s", "s", positive(),
                       "time constant of the filtered differentiator of position",
                       [](P& c, int) { return &c.controller.velocity.tau_s; }));
    k.push_back(integer("estimator.velocity_filter_order", "", closed(1, 2),
                        "1: s / (tau s + 1); 2: s / (tau s + 1)^2",
                        [](P& c) { return &c.controller.velocity.order; }));
    k.push_back(number("estimator.pressure_filter_tau_s", "s", non_negative(),
                       "first-order low-pass of both pressures (0 = none)",
                       [](P& c, int) { return &c.controller.velocity.pressure_filter_tau_s; }));
    k.push_back(boolean("estimator.inertia",
                        "the inertia estimator: the model's mass from Newton's law online (status_t.inertia_ratio)",
                        [](P& c) { return &c.controller.inertia.enabled; }));
    k.push_back(number("estimator.inertia_filter_hz", "Hz", positive(), "corner of each of the regression's two low-pass stages",
                       [](P& c, int) { return &c.controller.inertia.filter_hz; }));
    k.push_back(number("estimator.inertia_memory_s", "s", positive(), "forgetting time constant of the regression",
                       [](P& c, int) { return &c.controller.inertia.memory_s; }));
    k.push_back(number("estimator.inertia_min_acceleration_m_s2", "m/s^2", positive(),
                       "no update while the filtered |acceleration| is below this",
                       [](P& c, int) { return &c.controller.inertia.min_acceleration_m_s2; }));
    k.push_back(number("estimator.inertia_min_speed_m_s", "m/s", non_negative(),
                       "no update while the filtered |speed| is below this (stiction)",
                       [](P& c, int) { return &c.controller.inertia.min_speed_m_s; }));
    k.push_back(number("estimator.inertia_ratio_min", "", open_closed(0.0, 1.0),
                       "lower bound of the model's mass over model.mass_kg",
                       [](P& c, int) { return &c.controller.inertia.ratio_min; }));
    k.push_back(number("estimator.inertia_ratio_max", "", at_least(1.0),
                       "upper bound of that ratio (1: never heavier than the model)",
                       [](P& c, int) { return &c.controller.inertia.ratio_max; }));
    k.push_back(number("estimator.inertia_ratio_initial", "", positive(),
                       "the ratio until the estimate is good enough",
                       [](P& c, int) { return &c.controller.inertia.ratio_initial; })
                    .checked_with("estimator.inertia_ratio_min <= inertia_ratio_initial <= inertia_ratio_max"));
    k.push_back(integer("estimator.inertia_min_updates", "", at_least(0), "excited samples before the ratio moves",
                        [](P& c) { return &c.controller.inertia.min_updates; }));
    k.push_back(number("estimator.inertia_max_relative_std", "", positive(),
                       "the ratio moves only while std(M_hat) is at most this times model.mass_kg",
                       [](P& c, int) { return &c.controller.inertia.max_relative_std; }));
    k.push_back(number("estimator.inertia_ratio_time_constant_s", "s", positive(),
                       "the applied ratio follows a lower estimate with this time constant",
                       [](P& c, int) { return &c.controller.inertia.ratio_time_constant_s; }));
    k.push_back(number("estimator.inertia_ratio_rise_time_constant_s", "s", positive(),
                       "and a higher one with this one",
                       [](P& c, int) { return &c.controller.inertia.ratio_rise_time_constant_s; }));
    k.push_back(boolean("estimator.dead_time",
                        "the dead-time estimator: the loop's dead time online (status_t.dead_time_s), which gates "
                        "the oscillation backoff",
                        [](P& c) { return &c.controller.dead_time.enabled; }));
    k.push_back(number("estimator.dead_time_memory_s", "s", positive(), "forgetting time constant of the fit",
                       [](P& c, int) { return &c.controller.dead_time.memory_s; }));
    k.push_back(number("estimator.dead_time_min_excitation", "m/s^3", non_negative(),
                       "no update while the RMS of the command's model jerk steps over the 24 lags is below this",
                       [](P& c, int) { return &c.controller.dead_time.min_excitation; }));
    k.push_back(number("estimator.dead_time_min_gain", "", positive(),
                       "the estimate is not trusted while the impulse response sums to less than this",
                       [](P& c, int) { return &c.controller.dead_time.min_gain; }));
    k.push_back(integer("estimator.dead_time_min_updates", "", at_least(0),
                        "excited samples before the estimate is used",
                        [](P& c) { return &c.controller.dead_time.min_updates; }));
    k.push_back(number("estimator.dead_time_max_std_s", "s", positive(),
                       "nor while the centroid's standard deviation is above this",
                       [](P& c, int) { return &c.controller.dead_time.max_std_s; }));
    k.push_back(number("estimator.dead_time_initial_s", "s", non_negative(), "the applied dead time until then (0: none)",
                       [](P& c, int) { return &c.controller.dead_time.initial_s; }));
    k.push_back(number("estimator.dead_time_rise_time_constant_s", "s", positive(),
                       "the applied dead time follows a longer estimate with this time constant",
                       [](P& c, int) { return &c.controller.dead_time.rise_time_constant_s; }));
    k.push_back(number("estimator.dead_time_fall_time_constant_s", "s", positive(), "and a shorter one with this one",
                       [](P& c, int) { return &c.controller.dead_time.fall_time_constant_s; }));
    k.push_back(boolean("estimator.oscillation_backoff",
                        "the oscillation backoff: each detected rail-to-rail limit cycle bounds the model's mass lower",
                        [](P& c) { return &c.controller.backoff.enabled; }));
    k.push_back(number("estimator.oscillation_reversals", "", above(1.0),
                       "the leaky count of rail-to-rail reversals that makes a detection",
                       [](P& c, int) { return &c.controller.backoff.reversals; }));
    k.push_back(number("estimator.oscillation_memory_s", "s", positive(), "the count's time constant",
                       [](P& c, int) { return &c.controller.backoff.memory_s; }));
    k.push_back(number("estimator.oscillation_backoff_step", "", open(0.0, 1.0),
                       "each detection bounds the model's mass to this times the bound before",
                       [](P& c, int) { return &c.controller.backoff.step; }));
    k.push_back(number("estimator.oscillation_backoff_floor", "", open_closed(0.0, 1.0),
                       "the bound never goes below this",
                       [](P& c, int) { return &c.controller.backoff.floor; }));

    // [surface] and the fixed-surface laws: S = c_1 e + c_2 e' + e'' (eq. 42).
    k.push_back(numbers("surface.c", 2, "1/s^2, 1/s", positive(),
                        "the surface [c_1, c_2] of a fixed-surface law that has no c of its own",
                        [](P& c, int i) { return &c.controller.surface_c(i); })
                    .needed()
                    .live()
                    .checked_with(kHurwitzSurface));
    k.push_back(numbers("smc.c", 2, "1/s^2, 1/s", positive(), "classic SMC's surface [c_1, c_2]",
                        [](P& c, int i) { return &c.controller.smc.c(i); })
                    .defaults_to("surface.c")
                    .live()
                    .checked_with(kHurwitzSurface));
    k.push_back(number("smc.eta", "m/s^3", positive(), "switching gain eta of eq. 9",
                       [](P& c, int) { return &c.controller.smc.eta; }).needed().live());
    k.push_back(numbers("smc_boundary.c", 2, "1/s^2, 1/s", positive(), "boundary-layer SMC's surface [c_1, c_2]",
                        [](P& c, int i) { return &c.controller.smc_boundary.smc.c(i); })
                    .defaults_to("surface.c")
                    .live()
                    .checked_with(kHurwitzSurface));
    k.push_back(number("smc_boundary.eta", "m/s^3", positive(), "switching gain eta",
                       [](P& c, int) { return &c.controller.smc_boundary.smc.eta; }).needed().live());
    k.push_back(number("smc_boundary.boundary_width", "m/s^2", positive(), "phi of sat(S / phi), the boundary layer |S| < phi",
                       [](P& c, int) { return &c.controller.smc_boundary.boundary_width; }).needed().live());
    k.push_back(numbers("super_twisting.c", 2, "1/s^2, 1/s", positive(), "super-twisting's surface [c_1, c_2]",
                        [](P& c, int i) { return &c.controller.super_twisting.c(i); })
                    .defaults_to("surface.c")
                    .live()
                    .checked_with(kHurwitzSurface));
    k.push_back(number("super_twisting.lambda", "(m/s^3)/(m/s^2)^(1/2)", positive(), "gain on |S|^(1/2)",
                       [](P& c, int) { return &c.controller.super_twisting.lambda; }).needed().live());
    k.push_back(number("super_twisting.alpha", "m/s^4", positive(), "gain of the integral term",
                       [](P& c, int) { return &c.controller.super_twisting.alpha; }).needed().live());

    // [amsmc]: the adaptive moving surface (eqs. 16-18, 28-30) and its robust options.
    k.push_back(numbers("amsmc.c_initial", 2, "1/s^2, 1/s", positive(),
                        "c_hat(0): the surface at ENABLE, and the leakage's target",
                        [](P& c, int i) { return &c.controller.amsmc.c_initial(i); })
                    .needed()
                    .live()
                    .checked_with(kAmsmcSet));
    k.push_back(numbers("amsmc.gamma_c", 2, "", non_negative(), "adaptation gains gamma_c of eq. 17",
                        [](P& c, int i) { return &c.controller.amsmc.gamma_c(i); })
                    .needed()
                    .live()
                    .checked_with(kAmsmcSet));
    k.push_back(numbers("amsmc.c_min", 2, "1/s^2, 1/s", positive(), "lower corner of the box c_hat is kept in",
                        [](P& c, int i) { return &c.controller.amsmc.c_min(i); })
                    .needed()
                    .checked_with(kAmsmcSet));
    k.push_back(numbers("amsmc.c_max", 2, "1/s^2, 1/s", positive(), "upper corner of that box",
                        [](P& c, int i) { return &c.controller.amsmc.c_max(i); })
                    .needed()
                    .checked_with(kAmsmcSet));
    k.push_back(numbers("amsmc.c_bound", 2, "1/s^2, 1/s", positive(), "M_c of eq. 29, per component",
                        [](P& c, int i) { return &c.controller.amsmc.c_bound(i); })
                    .needed()
                    .checked_with(kAmsmcSet));
    k.push_back(numbers("amsmc.theta_initial", 2, "1/s, -", non_negative(),
                        "[k_p, k_d] at ENABLE, and the leakage's target",
                        [](P& c, int i) { return &c.controller.amsmc.theta_initial(i); })
                    .needed()
                    .live()
                    .checked_with(kAmsmcTheta));
    k.push_back(numbers("amsmc.gamma_theta", 2, "", non_negative(), "Gamma_k of eq. 18, per component",
                        [](P& c, int i) { return &c.controller.amsmc.gamma_theta(i); }).needed().live());
    k.push_back(numbers("amsmc.theta_min", 2, "1/s, -", non_negative(), "lower bounds of [k_p, k_d]",
                        [](P& c, int i) { return &c.controller.amsmc.theta_min(i); })
                    .needed()
                    .checked_with(kAmsmcTheta));
    k.push_back(numbers("amsmc.theta_max", 2, "1/s, -", non_negative(), "upper bounds of [k_p, k_d]",
                        [](P& c, int i) { return &c.controller.amsmc.theta_max(i); })
                    .needed()
                    .checked_with(kAmsmcTheta));
    k.push_back(number("amsmc.theta_bound", "", positive(), "M_theta of eq. 28: ||[k_p, k_d]|| at most this",
                       [](P& c, int) { return &c.controller.amsmc.theta_bound; })
                    .needed()
                    .checked_with(kAmsmcTheta));
    k.push_back(number("amsmc.s_dot_filter_tau_s", "s", positive(), "time constant of S' for Psi",
                       [](P& c, int) { return &c.controller.amsmc.s_dot_filter_tau_s; }).needed());
    k.push_back(integer("amsmc.s_dot_filter_order", "", closed(1, 2), "order of that filtered derivative",
                        [](P& c) { return &c.controller.amsmc.s_dot_filter_order; }));
    k.push_back(number("amsmc.leakage_c", "1/s", non_negative(), "sigma-modification of c_hat towards c_initial (0 = off)",
                       [](P& c, int) { return &c.controller.amsmc.leakage_c; }).live());
    k.push_back(number("amsmc.leakage_theta", "1/s", non_negative(),
                       "sigma-modification of [k_p, k_d] towards theta_initial (0 = off)",
                       [](P& c, int) { return &c.controller.amsmc.leakage_theta; }).live());
    k.push_back(number("amsmc.theta_normalisation", "units of Psi", non_negative(),
                       "m in theta's rate over 1 + |Psi|^2 / m^2 (0 = off)",
                       [](P& c, int) { return &c.controller.amsmc.theta_normalisation; }).live());
    k.push_back(number("amsmc.c_normalisation", "units of (e', e'')", non_negative(),
                       "m_c in c_hat's rate over 1 + |(e', e'')|^2 / m_c^2 (0 = off)",
                       [](P& c, int) { return &c.controller.amsmc.c_normalisation; }).live());
    k.push_back(choice_key<P>(
                    "amsmc.saturated_adaptation", {"freeze", "leak", "conditional"},
                    "while |U| > u_max: \"freeze\" the estimates, \"leak\" only, or \"conditional\" integration",
                    [](const P& c) { return static_cast<int>(c.controller.amsmc.saturated_adaptation); },
                    [](P& c, int i) {
                      c.controller.amsmc.saturated_adaptation = static_cast<SaturatedAdaptation>(i);
                    })
                    .live());
    k.push_back(number("amsmc.disturbance_observer_rad_s", "rad/s", closed(0.0, 500.0),
                       "w of the disturbance observer's triple pole at -w (0 = off)",
                       [](P& c, int) { return &c.controller.amsmc.disturbance_observer_rad_s; }).live());
    k.push_back(number("amsmc.disturbance_observer_limit", "m/s^2", positive(), "bound on |d_hat|",
                       [](P& c, int) { return &c.controller.amsmc.disturbance_observer_limit; }).live());

    // [amsmc_paper]: the paper's AMSMC alone (eqs. 13-18, 28-30; docs/design/paper-law.md).
    k.push_back(numbers("amsmc_paper.c_initial", 2, "1/s^2, 1/s", positive(), "c_hat(0): the surface at ENABLE",
                        [](P& c, int i) { return &c.controller.amsmc_paper.c_initial(i); })
                    .needed()
                    .live()
                    .checked_with(kPaperSet));
    k.push_back(numbers("amsmc_paper.gamma_c", 2, "", positive(), "adaptation gains gamma_c of eq. 17",
                        [](P& c, int i) { return &c.controller.amsmc_paper.gamma_c(i); }).needed().live());
    k.push_back(numbers("amsmc_paper.c_min", 2, "1/s^2, 1/s", positive(),
                        "lower corner of the Hurwitz box c_hat is kept in",
                        [](P& c, int i) { return &c.controller.amsmc_paper.c_min(i); })
                    .needed()
                    .checked_with(kPaperSet));
    k.push_back(numbers("amsmc_paper.c_bound", 2, "1/s^2, 1/s", positive(),
                        "M_c of eq. 29, per component: the box's upper corner",
                        [](P& c, int i) { return &c.controller.amsmc_paper.c_bound(i); })
                    .needed()
                    .checked_with(kPaperSet));
    k.push_back(numbers("amsmc_paper.theta_initial", 2, "1/s, -", non_negative(), "[k_p, k_d] at ENABLE",
                        [](P& c, int i) { return &c.controller.amsmc_paper.theta_initial(i); })
                    .needed()
                    .live()
                    .checked_with(kPaperTheta));
    k.push_back(number("amsmc_paper.gamma_k", "", positive(), "gamma_k of eq. 18, one gain for k_p and k_d",
                       [](P& c, int) { return &c.controller.amsmc_paper.gamma_k; }).needed().live());
    k.push_back(number("amsmc_paper.theta_bound", "", positive(), "M_theta of eq. 28: ||[k_p, k_d]|| at most this",
                       [](P& c, int) { return &c.controller.amsmc_paper.theta_bound; })
                    .needed()
                    .checked_with(kPaperTheta));
    k.push_back(number("amsmc_paper.s_dot_filter_tau_s", "s", positive(), "time constant of S' for Psi",
                       [](P& c, int) { return &c.controller.amsmc_paper.s_dot_filter_tau_s; }).needed());
    k.push_back(integer("amsmc_paper.s_dot_filter_order", "", closed(1, 2), "order of that filtered derivative",
                        [](P& c) { return &c.controller.amsmc_paper.s_dot_filter_order; }));

    // The laws without a sliding surface of their own.
    k.push_back(numbers("backstepping.k", 3, "1/s", positive(), "[k_1, k_2, k_3] of the backstepping recursion",
                        [](P& c, int i) { return &c.controller.backstepping.k(i); }).needed().live());
    k.push_back(number("backstepping.rho", "m/s^3", non_negative(), "gain of the smooth robust term rho tanh(z_3 / epsilon) (0 = none)",
                       [](P& c, int) { return &c.controller.backstepping.rho; }).live());
    k.push_back(number("backstepping.epsilon", "m/s^2", positive(), "that term's width",
                       [](P& c, int) { return &c.controller.backstepping.epsilon; }).live());
    k.push_back(number("passivity.lambda", "1/s", positive(), "reference velocity v_r = y_d' - lambda e",
                       [](P& c, int) { return &c.controller.passivity.lambda; }).needed().live());
    k.push_back(number("passivity.k_s", "1/s", positive(), "damping injection on s",
                       [](P& c, int) { return &c.controller.passivity.k_s; }).needed().live());
    k.push_back(number("passivity.k_z", "1/s", positive(), "damping of the acceleration error z",
                       [](P& c, int) { return &c.controller.passivity.k_z; }).needed().live());
    k.push_back(number("passivity.gamma", "1/s^2", positive(), "weight of z in the storage function",
                       [](P& c, int) { return &c.controller.passivity.gamma; }).needed().live());

    // [loop], [limits]: the controller process (the command line overrides some).
    k.push_back(choice_key<P>(
        "loop.clock", {"sensor", "internal"},
        "\"sensor\": one step per sensor_t; \"internal\": the loop's own deadlines, on the newest sample",
        [](const P& c) { return static_cast<int>(c.loop.clock); },
        [](P& c, int i) { c.loop.clock = static_cast<ClockMode>(i); }));
    k.push_back(number("loop.period_s", "s", closed(1e-5, 1.0), "the internal clock's period and the nominal sample period",
                       [](P& c, int) { return &c.loop.period_s; }));
    k.push_back(number("loop.watchdog_timeout_s", "s", positive(),
                       "RUNNING with no valid sample for this long: FAULT (fault_code 1)",
                       [](P& c, int) { return &c.loop.watchdog_timeout_s; })
                    .checked_with("loop.watchdog_timeout_s > loop.period_s"));
    k.push_back(number("loop.max_dt_periods", "periods", at_least(1.0),
                       "a utime advance beyond this many periods is a gap (one period integrated, filters "
                       "re-seeded); beyond loop.watchdog_timeout_s while RUNNING: FAULT (fault_code 8)",
                       [](P& c, int) { return &c.loop.max_dt_periods; }));
    k.push_back(integer("loop.overrun_fault_streak", "", at_least(1),
                        "this many missed deadlines in a row: FAULT (fault_code 5)",
                        [](P& c) { return &c.loop.overrun_fault_streak; }));
    k.push_back(numbers("limits.soft_stroke_m", 2, "m", finite(),
                        "[low, high]: RUNNING faults beyond it; trajectories must stay inside it",
                        [](P& c, int i) { return i == 0 ? &c.loop.soft_stroke_min_m : &c.loop.soft_stroke_max_m; })
                    .checked_with("limits.soft_stroke_m[0] < [1]"));
    k.push_back(number("limits.velocity_max_m_s", "m/s", positive(), "a trajectory's |velocity| at most this",
                       [](P& c, int) { return &c.loop.velocity_max_m_s; }));
    k.push_back(number("limits.acceleration_max_m_s2", "m/s^2", positive(), "a trajectory's |acceleration| at most this",
                       [](P& c, int) { return &c.loop.acceleration_max_m_s2; }));
    k.push_back(number("limits.start_tolerance_m", "m", positive(),
                       "a trajectory's first knot at most this far from the measured position",
                       [](P& c, int) { return &c.loop.start_tolerance_m; }));
    k.push_back(numbers("limits.position_range_m", 2, "m", finite(), "[low, high]: a sample outside is rejected",
                        [](P& c, int i) { return i == 0 ? &c.loop.position_range_min_m : &c.loop.position_range_max_m; })
                    .checked_with("limits.position_range_m[0] < [1]"));
    k.push_back(numbers("limits.pressure_range_pa", 2, "Pa", finite(), "[low, high]: a sample outside is rejected",
                        [](P& c, int i) { return i == 0 ? &c.loop.pressure_range_min_pa : &c.loop.pressure_range_max_pa; })
                    .checked_with("limits.pressure_range_pa[0] < [1]"));
    k.push_back(number("limits.velocity_range_m_s", "m/s", positive(),
                       "a sample whose velocity channel reads above this is rejected",
                       [](P& c, int) { return &c.loop.velocity_range_m_s; }));

    // [lcm], [realtime]
    append_process_keys<P>(k, true);
    return k;
  }();
  return table;
}

}  // namespace

const Schema<ProcessConfig>& controller_schema() {
  static const Schema<ProcessConfig> schema("controller file", "amsmc-controller", keys());
  return schema;
}

}  // namespace amsmc
