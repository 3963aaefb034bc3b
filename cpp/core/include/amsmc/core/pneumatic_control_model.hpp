#pragma once
// The electropneumatic control model of the paper, eqs. 31-41 (n = 3).
//
// State x = [y, v, p_P, p_N]: position (m), velocity (m/s), chamber pressures
// (Pa absolute). Acceleration is not a state: it follows from the pressures
// through eq. 31,
//     a = (S_P p_P - S_N p_N - b_v v - F_ext) / M,   F_ext = (S_P - S_N) P_E  (eq. 33).
// Volumes (eqs. 35-36): V_P = V_DP + S_P (l/2 + y),  V_N = V_DN + S_N (l/2 - y).
// Valve (eq. 37): q_m(u, p) = phi(p) + psi(p, sgn u) u, chamber P gets u and
// chamber N gets -u, so for U > 0 chamber P uses psi(., +) and chamber N psi(., -).
// Then (eq. 41)
//     f = krT/M (S_P/V_P phi(p_P) - S_N/V_N phi(p_N))
//         - k/M (S_P^2/V_P p_P + S_N^2/V_N p_N) v - b_v/M a
//     g = krT/M (S_P/V_P psi_P + S_N/V_N psi_N)            (> 0 on both branches)
//
// The polynomials are only trusted on their fitted working range, so pressures
// are clamped into it before evaluation; positions are clamped into the stroke
// for the volumes, so a wild sample cannot make a volume vanish. Throws
// std::invalid_argument at construction, naming the parameter and its value.

#include <string>

#include "amsmc/core/control_affine_model.hpp"
#include "amsmc/core/polynomial.hpp"

namespace amsmc {

/// Degree-5 valve polynomials of eq. 37, in the scaled pressure p / pressure_unit_pa.
struct ValvePolynomials {
  double pressure_unit_pa = 1.0e5;
  double working_range_min_pa = 1.0e5;  ///< Pa: lower end of the fitted range
  double working_range_max_pa = 7.0e5;  ///< Pa: upper end of the fitted range
  Eigen::Matrix<double, 6, 1> phi_kg_per_s = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::Matrix<double, 6, 1> psi_positive_kg_per_s_per_v = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::Matrix<double, 6, 1> psi_negative_kg_per_s_per_v = Eigen::Matrix<double, 6, 1>::Zero();
};

struct PneumaticParameters {
  double mass_kg = 17.0;
  double stroke_m = 0.5;
  double piston_area_p_m2 = 5.027e-3;
  double piston_area_n_m2 = 4.536e-3;
  double dead_volume_p_m3 = 5.0e-5;
  double dead_volume_n_m3 = 5.0e-5;
  double viscous_friction_n_s_per_m = 100.0;
  double polytropic_k = 1.2;
  double gas_constant_j_per_kg_k = 287.0;
  double temperature_k = 293.0;
  double supply_pressure_pa = 7.0e5;
  double exhaust_pressure_pa = 1.0e5;
  ValvePolynomials valve;
};

class PneumaticControlModel final : public ControlAffineModel<3, 4> {
 public:
  explicit PneumaticControlModel(const PneumaticParameters& parameters);

  [[nodiscard]] AffineTerms<3> evaluate(const State& x) const override;
  [[nodiscard]] State state_derivative(const State& x, double u) const override;

  /// eq. 31: acceleration from the pressures (m/s^2).
  [[nodiscard]] double acceleration(const State& x) const;
  /// eq. 37 for one chamber: mass flow into it (kg/s) under its own input u_chamber (V).
  [[nodiscard]] double mass_flow(double u_chamber_v, double pressure_pa) const;
  /// Chamber volumes (m^3), eqs. 35-36.
  [[nodiscard]] double volume_p(double y) const;
  [[nodiscard]] double volume_n(double y) const;

  [[nodiscard]] const PneumaticParameters& parameters() const { return parameters_; }
  /// eq. 31's piston force from the pressures, S_P p_P - S_N p_N - (S_P - S_N) P_E (N).
  [[nodiscard]] double piston_force(double pressure_p_pa, double pressure_n_pa) const {
    return parameters_.piston_area_p_m2 * pressure_p_pa - parameters_.piston_area_n_m2 * pressure_n_pa -
           external_force_n_;
  }
  /// The moving mass from here on (an inertia estimate); > 0, else std::invalid_argument.
  void set_mass_kg(double mass_kg) {
    require_positive("mass_kg", mass_kg);
    parameters_.mass_kg = mass_kg;
  }

 private:
  [[nodiscard]] double clamp_pressure(double p) const;
  [[nodiscard]] double clamp_position(double y) const;

  PneumaticParameters parameters_;
  ScaledPolynomial<5> phi_;
  ScaledPolynomial<5> psi_positive_;
  ScaledPolynomial<5> psi_negative_;
  double krt_;               // k r T_s (J/kg)
  double external_force_n_;  // (S_P - S_N) P_E
};

}  // namespace amsmc
