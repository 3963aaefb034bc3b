#pragma once
// Passivity-based tracking control (the paper's [23] is a passivity-based
// electropneumatic controller), for n = 2 (a mechanical plant driven by its
// force) and n = 3 (the electropneumatic actuator: the force comes from the
// chamber pressures, which the valve drives).
//
// Design: the Slotine-Li passivity approach for the mechanical part (a
// reference velocity and a passive output s with damping injection), and for
// n = 3 the pressure (here: acceleration) subsystem in cascade, rendered
// strictly passive and connected to the mechanical one through a skew-symmetric
// (power-preserving) interconnection, as in the passivity designs for fluid-power
// actuators (e.g. Li and Wang, IEEE/ASME Trans. Mechatronics 19(3), 2014). They
// use the compressibility energy of the fluid as the storage of the pressure
// error; a law here sees only y, v, a, f and g (ControlLaw), not the chamber
// pressures, so the pressure-error storage is the quadratic one on the
// acceleration error z, weighted by 1/gamma.
//
// With e^(i) = y^(i) - y_d^(i) (eq. 2), gains lambda, k_s, k_z (1/s), gamma (1/s^2):
//     v_r = y_d' - lambda e                 reference velocity
//     s   = y' - v_r = e' + lambda e         passive output of the mechanical part (m/s)
// n = 2:  make s' = -k_s s (damping injection):
//     g U = -f + y_d'' - lambda e' - k_s s
//     storage H = s^2 / 2 (kinetic energy of the error per unit mass):  H' = -k_s s^2 + s d.
// n = 3:  a_d = y_d'' - lambda e' - k_s s is the acceleration (force / M) the mechanical
//     part wants, and z = a - a_d = e'' + (lambda + k_s) e' + k_s lambda e its error, so
//     s' = -k_s s + z: the mechanical part is strictly passive from z to s. U makes
//     z' = -k_z z - gamma s:
//     g U = -f + y_d''' - (lambda + k_s) e'' - k_s lambda e' - k_z z - gamma s
//     storage H = s^2 / 2 + z^2 / (2 gamma):  H' = -k_s s^2 - (k_z / gamma) z^2 + z d / gamma,
//     the cross terms s z - z s cancelling (the interconnection is lossless).
//
// What the passivity argument shows, with d the matched disturbance of eq. 1:
//  - d = 0: H' <= 0 and = 0 only at s = z = 0, so s, z -> 0 exponentially, and
//    e -> 0 since e' = -lambda e + s is a stable filter of s (e is not in H;
//    position follows from the passive output, as in Slotine-Li).
//  - d != 0: the error system is output-strictly passive from d to the last
//    output (s for n = 2, z / gamma for n = 3), hence has a finite L2 gain
//    (1 / k_s, resp. 1 / k_z, from d to s, resp. z); with the model exact the
//    loop is linear and e = d / P(p),
//        P(p) = (p + lambda)(p + k_s)                             (n = 2)
//        P(p) = (p + lambda)(p^2 + (k_s + k_z) p + k_s k_z + gamma)  (n = 3).
// Assumed: the control model (f, g) is exact up to d, g > 0 on both branches
// (Assumption 2), y, y' (and y'') measured or estimated, y_d C^n.
//
// U goes through invert_affine (sgn of the bracket picks the psi branch, then
// saturation at u_max and status codes). ControlOutput::s is the last output
// (s for n = 2, z for n = 3, units of y^(n-1)); it is the sliding surface with
// slopes [lambda] (n = 2) or [k_s lambda, lambda + k_s] (n = 3), which
// surface_slopes() reports. The constructor throws std::invalid_argument naming
// the parameter and its value; compute() allocates and throws nothing.

#include <string>

#include "amsmc/core/control_law.hpp"

namespace amsmc {

struct PassivityParameters {
  double lambda = 40.0;  ///< 1/s, > 0: v_r = y_d' - lambda e
  double k_s = 40.0;     ///< 1/s, > 0: damping injection on s
  double k_z = 40.0;     ///< 1/s, > 0: damping of the acceleration error z (n = 3 only)
  double gamma = 100.0;  ///< 1/s^2, > 0: weight of z in the storage (n = 3 only)
  CommonLawParameters common;
};

template <int N>
class PassivityBasedControl final : public ControlLaw<N> {
  static_assert(N == 2 || N == 3, "the passivity design is written for n = 2 and n = 3");

 public:
  using typename ControlLaw<N>::Slopes;
  using typename ControlLaw<N>::Errors;

  explicit PassivityBasedControl(const PassivityParameters& p) : p_(p) {
    require_positive("lambda", p.lambda);
    require_positive("k_s", p.k_s);
    if (N == 3) {
      require_positive("k_z", p.k_z);
      require_positive("gamma", p.gamma);
    }
    validate_common(p.common);
  }

  void reset() override {}
  bool retune(const ControlLaw<N>& prepared) noexcept override {
    const auto* law = as_law<PassivityBasedControl>(prepared);
    if (law != nullptr) p_ = law->p_;
    return law != nullptr;
  }
  bool copy_state(const ControlLaw<N>& other) noexcept override {
    return as_law<PassivityBasedControl>(other) != nullptr;  // no state
  }

  [[nodiscard]] ControlOutput compute(const AffineTerms<N>& terms, const Reference<N>& reference,
                                      double /*dt*/) override {
    const Errors e = ControlLaw<N>::tracking_errors(terms, reference);
    const double s = e(1) + p_.lambda * e(0);
    ControlOutput out;
    double equivalent = 0.0;
    double damping = 0.0;
    if constexpr (N == 2) {
      out.s = s;
      equivalent = -terms.f + reference(2) - p_.lambda * e(1);
      damping = p_.k_s * s;
    } else {
      out.s = e(2) + (p_.lambda + p_.k_s) * e(1) + p_.k_s * p_.lambda * e(0);
      equivalent = -terms.f + reference(3) - (p_.lambda + p_.k_s) * e(2) - p_.k_s * p_.lambda * e(1);
      damping = p_.k_z * out.s + p_.gamma * s;
    }
    return invert_affine(equivalent, damping, terms.g_positive, terms.g_negative, p_.common, out);
  }

  [[nodiscard]] const char* name() const override { return "passivity"; }
  [[nodiscard]] Slopes surface_slopes() const override {
    Slopes c;
    if constexpr (N == 2) {
      c << p_.lambda;
    } else {
      c << p_.k_s * p_.lambda, p_.lambda + p_.k_s;
    }
    return c;
  }

 private:
  PassivityParameters p_;
};

}  // namespace amsmc
