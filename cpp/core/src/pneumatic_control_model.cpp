#include "amsmc/core/pneumatic_control_model.hpp"

#include <algorithm>

namespace amsmc {

PneumaticControlModel::PneumaticControlModel(const PneumaticParameters& p) : parameters_(p) {
  require_positive("mass_kg", p.mass_kg);
  require_positive("stroke_m", p.stroke_m);
  require_positive("piston_area_p_m2", p.piston_area_p_m2);
  require_positive("piston_area_n_m2", p.piston_area_n_m2);
  require_positive("dead_volume_p_m3", p.dead_volume_p_m3);
  require_positive("dead_volume_n_m3", p.dead_volume_n_m3);
  require_non_negative("viscous_friction_n_s_per_m", p.viscous_friction_n_s_per_m);
  require(std::isfinite(p.polytropic_k) && p.polytropic_k >= 1.0 && p.polytropic_k <= 1.4,
          "polytropic_k", "in [1, 1.4] (isothermal to adiabatic air)", p.polytropic_k);
  require_positive("gas_constant_j_per_kg_k", p.gas_constant_j_per_kg_k);
  require_positive("temperature_k", p.temperature_k);
  require_positive("exhaust_pressure_pa", p.exhaust_pressure_pa);
  require(std::isfinite(p.supply_pressure_pa) && p.supply_pressure_pa > p.exhaust_pressure_pa,
          "supply_pressure_pa", "> exhaust_pressure_pa = " + format_value(p.exhaust_pressure_pa),
          p.supply_pressure_pa);
  const ValvePolynomials& v = p.valve;
  require_positive("valve.working_range_pa[0]", v.working_range_min_pa);
  require(std::isfinite(v.working_range_max_pa) && v.working_range_max_pa > v.working_range_min_pa,
          "valve.working_range_pa[1]", "> valve.working_range_pa[0] = " + format_value(v.working_range_min_pa),
          v.working_range_max_pa);
  phi_ = ScaledPolynomial<5>(v.phi_kg_per_s, v.pressure_unit_pa, "valve.phi_kg_per_s");
  psi_positive_ = ScaledPolynomial<5>(v.psi_positive_kg_per_s_per_v, v.pressure_unit_pa,
                                      "valve.psi_pos_kg_per_s_per_v");
  psi_negative_ = ScaledPolynomial<5>(v.psi_negative_kg_per_s_per_v, v.pressure_unit_pa,
                                      "valve.psi_neg_kg_per_s_per_v");
  // g > 0 is what lets a law pick the branch by the sign of its numerator
  // so psi must be positive over the whole working range.
  constexpr int kSamples = 200;
  for (int i = 0; i <= kSamples; ++i) {
    const double pressure =
        v.working_range_min_pa + (v.working_range_max_pa - v.working_range_min_pa) * i / kSamples;
    require(psi_positive_(pressure) > 0.0, "valve.psi_pos_kg_per_s_per_v at p = " + format_value(pressure) + " Pa",
            "> 0 over the working range", psi_positive_(pressure));
    require(psi_negative_(pressure) > 0.0, "valve.psi_neg_kg_per_s_per_v at p = " + format_value(pressure) + " Pa",
            "> 0 over the working range", psi_negative_(pressure));
  }
  krt_ = p.polytropic_k * p.gas_constant_j_per_kg_k * p.temperature_k;
  external_force_n_ = (p.piston_area_p_m2 - p.piston_area_n_m2) * p.exhaust_pressure_pa;
}

double PneumaticControlModel::clamp_pressure(double p) const {
  return std::clamp(p, parameters_.valve.working_range_min_pa, parameters_.valve.working_range_max_pa);
}

double PneumaticControlModel::clamp_position(double y) const {
  const double half = 0.5 * parameters_.stroke_m;
  return std::clamp(y, -half, half);
}

double PneumaticControlModel::volume_p(double y) const {
  return parameters_.dead_volume_p_m3 + parameters_.piston_area_p_m2 * (0.5 * parameters_.stroke_m + clamp_position(y));
}

double PneumaticControlModel::volume_n(double y) const {
  return parameters_.dead_volume_n_m3 + parameters_.piston_area_n_m2 * (0.5 * parameters_.stroke_m - clamp_position(y));
}

double PneumaticControlModel::acceleration(const State& x) const {
  const PneumaticParameters& p = parameters_;
  return (p.piston_area_p_m2 * x(2) - p.piston_area_n_m2 * x(3) - p.viscous_friction_n_s_per_m * x(1) -
          external_force_n_) / p.mass_kg;
}

double PneumaticControlModel::mass_flow(double u_chamber_v, double pressure_pa) const {
  const double pressure = clamp_pressure(pressure_pa);
  const double psi = u_chamber_v < 0.0 ? psi_negative_(pressure) : psi_positive_(pressure);
  return phi_(pressure) + psi * u_chamber_v;
}

AffineTerms<3> PneumaticControlModel::evaluate(const State& x) const {
  const PneumaticParameters& p = parameters_;
  const double v = x(1);
  const double pp = clamp_pressure(x(2));
  const double pn = clamp_pressure(x(3));
  const double vp = volume_p(x(0));
  const double vn = volume_n(x(0));
  const double a = acceleration(x);
  const double sp_vp = p.piston_area_p_m2 / vp;
  const double sn_vn = p.piston_area_n_m2 / vn;
  const double krt_m = krt_ / p.mass_kg;

  AffineTerms<3> terms;
  terms.output << x(0), v, a;
  // eq. 41; the compression term uses the measured pressures, as eq. 39 does.
  terms.f = krt_m * (sp_vp * phi_(pp) - sn_vn * phi_(pn)) -
            p.polytropic_k / p.mass_kg * (p.piston_area_p_m2 * sp_vp * x(2) + p.piston_area_n_m2 * sn_vn * x(3)) * v -
            p.viscous_friction_n_s_per_m / p.mass_kg * a;
  // U > 0: chamber P sees +U (psi(., +)), chamber N sees -U (psi(., -)); and vice versa.
  terms.g_positive = krt_m * (sp_vp * psi_positive_(pp) + sn_vn * psi_negative_(pn));
  terms.g_negative = krt_m * (sp_vp * psi_negative_(pp) + sn_vn * psi_positive_(pn));
  return terms;
}

PneumaticControlModel::State PneumaticControlModel::state_derivative(const State& x, double u) const {
  const PneumaticParameters& p = parameters_;
  const double v = x(1);
  const double rt = p.gas_constant_j_per_kg_k * p.temperature_k;
  State dx;
  dx(0) = v;
  dx(1) = acceleration(x);
  // eq. 38 (equivalently eq. 34 with the polynomial valve of eq. 37).
  dx(2) = krt_ / volume_p(x(0)) * (mass_flow(u, x(2)) - p.piston_area_p_m2 / rt * x(2) * v);
  dx(3) = krt_ / volume_n(x(0)) * (mass_flow(-u, x(3)) + p.piston_area_n_m2 / rt * x(3) * v);
  return dx;
}

}  // namespace amsmc
