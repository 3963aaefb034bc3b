#pragma once
// A second plant to show the laws are generic (n = 2):
//     m y'' = -k y - b y' + k_u U + m d(t)
// so f = (-k y - b y') / m and g = k_u / m on both branches.
// State x = [y (m), v (m/s)]; U in the actuator's unit (N/k_u).

#include "amsmc/core/control_affine_model.hpp"
#include "amsmc/core/require.hpp"

namespace amsmc {

struct MassSpringDamperParameters {
  double mass_kg = 1.0;
  double stiffness_n_per_m = 10.0;
  double damping_n_s_per_m = 1.0;
  double input_gain_n_per_unit = 1.0;  ///< k_u: force per unit of U
};

class MassSpringDamper final : public ControlAffineModel<2, 2> {
 public:
  explicit MassSpringDamper(const MassSpringDamperParameters& p) : p_(p) {
    require_positive("mass_kg", p.mass_kg);
    require_non_negative("stiffness_n_per_m", p.stiffness_n_per_m);
    require_non_negative("damping_n_s_per_m", p.damping_n_s_per_m);
    require(std::isfinite(p.input_gain_n_per_unit) && p.input_gain_n_per_unit != 0.0, "input_gain_n_per_unit",
            "finite and non-zero (the plant must be controllable)", p.input_gain_n_per_unit);
  }

  [[nodiscard]] AffineTerms<2> evaluate(const State& x) const override {
    AffineTerms<2> terms;
    terms.output = x;
    terms.f = (-p_.stiffness_n_per_m * x(0) - p_.damping_n_s_per_m * x(1)) / p_.mass_kg;
    terms.g_positive = terms.g_negative = p_.input_gain_n_per_unit / p_.mass_kg;
    return terms;
  }

  [[nodiscard]] State state_derivative(const State& x, double u) const override {
    return state_derivative(x, u, 0.0);
  }

  /// With a matched disturbance d (m/s^2), the d(t) of eq. 1.
  [[nodiscard]] State state_derivative(const State& x, double u, double disturbance) const {
    const AffineTerms<2> terms = evaluate(x);
    return State(x(1), terms.f + terms.g_positive * u + disturbance);
  }

 private:
  MassSpringDamperParameters p_;
};

}  // namespace amsmc
