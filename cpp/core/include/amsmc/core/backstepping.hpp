#pragma once
// Backstepping on the order-n control-affine model y^(n) = f(x) + g(x) U + d
// (eq. 1), the recursive design of electropneumatic backstepping controllers
// (the paper's [4]) on position, velocity and acceleration for n = 3.
//
// Error variables, e^(i) = y^(i) - y_d^(i) (eq. 2), gains k_1..k_n > 0 (1/s):
//     z_1 = e
//     z_2 = e'  - alpha_1,  alpha_1 = -k_1 z_1                      (virtual velocity)
//     z_{i+1} = z_i' + z_{i-1} + k_i z_i,  i = 2..n-1 (z_0 = 0)      (virtual e^(i))
// so that z_i' = -z_{i-1} - k_i z_i + z_{i+1} for i < n. For n = 3:
//     z_2 = e' + k_1 e
//     z_3 = e'' + (k_1 + k_2) e' + (1 + k_1 k_2) e
// The last step makes z_n' = -z_{n-1} - k_n z_n - U_rob with the model's f and
// g (the acceleration in e'' comes from the pressures through eq. 31, as for
// the other laws):
//     g U = -f + y_d^(n) - sum_{i=0}^{n-1} a_i e^(i) - U_rob
// where a_i are the coefficients of z_n' + z_{n-1} + k_n z_n without its e^(n);
// for n = 3
//     a_0 = k_1 + k_3 + k_1 k_2 k_3,  a_1 = 2 + k_1 k_2 + k_1 k_3 + k_2 k_3,  a_2 = k_1 + k_2 + k_3.
// The optional robust term is smooth: U_rob = rho tanh(z_n / epsilon).
//
// Lyapunov: V = (z_1^2 + ... + z_n^2) / 2 gives, with |d| <= D,
//     V' = -sum k_i z_i^2 + z_n (d - U_rob).
// With rho = 0: |z| is ultimately bounded by D / min k_i, and for a given d(t)
// the errors obey the linear filter e = d / P(p), P(p) = p^n + a_{n-1} p^(n-1) + ... + a_0.
// With rho >= D: since |z| - z tanh(z/eps) <= 0.2785 eps, V' <= -min k_i |z|^2 + 0.2785 rho eps,
// so |z|^2 is ultimately below 0.2785 rho eps / min k_i.
//
// U goes through invert_affine (sgn of the bracket picks the psi branch, then
// saturation at u_max and status codes), like every other law. ControlOutput::s
// is z_n (units of y^(n-1)): it is the surface S with slopes a_i of z_n, which
// surface_slopes() reports (for n = 3: [1 + k_1 k_2, k_1 + k_2]).
//
// Units: k_i in 1/s; rho in units of y^(n) (m/s^3 for the rig); epsilon in
// units of z_n (m/s^2). The constructor throws std::invalid_argument naming the
// parameter and its value; compute() allocates and throws nothing.

#include <cmath>
#include <string>

#include "amsmc/core/control_law.hpp"

namespace amsmc {

template <int N>
struct BacksteppingParameters {
  Eigen::Matrix<double, N, 1> k = Eigen::Matrix<double, N, 1>::Constant(40.0);  ///< k_1..k_n (1/s), each > 0
  double rho = 0.0;      ///< gain of the smooth robust term (units of y^(n)), >= 0; 0 = none
  double epsilon = 1.0;  ///< its width (units of z_n), > 0
  CommonLawParameters common;
};

template <int N>
class Backstepping final : public ControlLaw<N> {
 public:
  using typename ControlLaw<N>::Slopes;
  using typename ControlLaw<N>::Errors;
  using Coefficients = Eigen::Matrix<double, N + 1, 1>;  ///< over e^(0..n)

  explicit Backstepping(const BacksteppingParameters<N>& p) : p_(p) {
    require_each("k", p.k, require_positive);
    require_non_negative("rho", p.rho);
    require_positive("epsilon", p.epsilon);
    validate_common(p.common);
    // rows_[i] holds z_{i+1} as coefficients of e^(0..n); rows_[N] is the
    // closure z_n' + z_{n-1} + k_n z_n, whose e^(n) coefficient is 1.
    rows_[0] = Coefficients::Unit(0);
    for (int i = 0; i < N; ++i) {
      rows_[i + 1] = shifted(rows_[i]) + p.k(i) * rows_[i];
      if (i > 0) rows_[i + 1] += rows_[i - 1];
    }
  }

  void reset() override {}
  bool retune(const ControlLaw<N>& prepared) noexcept override {
    const auto* law = as_law<Backstepping>(prepared);
    if (law == nullptr) return false;
    p_ = law->p_;
    for (int i = 0; i <= N; ++i) rows_[i] = law->rows_[i];
    return true;
  }
  bool copy_state(const ControlLaw<N>& other) noexcept override { return as_law<Backstepping>(other) != nullptr; }

  [[nodiscard]] ControlOutput compute(const AffineTerms<N>& terms, const Reference<N>& reference,
                                      double /*dt*/) override {
    const Errors e = ControlLaw<N>::tracking_errors(terms, reference);
    ControlOutput out;
    out.s = rows_[N - 1].template head<N>().dot(e);
    const double robust = p_.rho > 0.0 ? p_.rho * std::tanh(out.s / p_.epsilon) : 0.0;
    const double equivalent = -terms.f + reference(N) - rows_[N].template head<N>().dot(e);
    return invert_affine(equivalent, robust, terms.g_positive, terms.g_negative, p_.common, out);
  }

  [[nodiscard]] const char* name() const override { return "backstepping"; }
  [[nodiscard]] Slopes surface_slopes() const override { return rows_[N - 1].template head<N - 1>(); }
  /// a_0..a_{n-1}: the closed-loop polynomial P(p) = p^n + a_{n-1} p^(n-1) + ... + a_0.
  [[nodiscard]] Errors closed_loop_coefficients() const { return rows_[N].template head<N>(); }

 private:
  /// The coefficients of the time derivative: e^(i) becomes e^(i+1).
  static Coefficients shifted(const Coefficients& c) {
    Coefficients out = Coefficients::Zero();
    out.template tail<N>() = c.template head<N>();
    return out;
  }

  BacksteppingParameters<N> p_;
  Coefficients rows_[N + 1];
};

}  // namespace amsmc
