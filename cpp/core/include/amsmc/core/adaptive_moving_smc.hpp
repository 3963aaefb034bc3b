#pragma once
// AMSMC: the adaptive moving sliding mode controller of the paper, eqs. 13-18
// (eqs. 45-46 for the pneumatic rig), with the projection of eqs. 28-30.
//
//   S      = sum_{i=1}^{n-1} c_hat_i e^(i-1) + e^(n-1)   (moving surface)
//   Psi    = [S, S']^T, S' from a filtered differentiator of S
//   U_PD   = theta_hat^T Psi = k_p S + k_d S'              (eqs. 14-15)
//   U      = g^-1 [-f + y_d^(n) - sum c_hat_i e^(i) - U_PD] (eq. 16)
//   c_hat_i' = gamma_c_i S e^(i)                           (eq. 17)
//   theta_hat' = Gamma_k S Psi                             (eq. 18)
//
// Where the paper is loose, and what this class adds (ARCHITECTURE.md):
// - the adaptive laws are integrated by forward Euler over the MEASURED step
//   dt, after computing U with the current estimates;
// - eq. 29 keeps |c_hat_i| <= M_c_i and eq. 28/30 keeps ||theta_hat|| <= M_theta;
//   neither keeps the surface Hurwitz, so each c_hat_i also stays in
//   [c_min_i, c_max_i] with c_min > 0, and the whole box is checked Hurwitz at
//   construction (Kharitonov); k_p and k_d stay in [theta_min, theta_max] with
//   theta_min >= 0;
// - adaptation stops while the output saturates (the plant does not see U),
//   and inside the dead zone |S| < epsilon, so sensor noise cannot drift the
//   estimates;
// - Gamma_k may differ per component (k_p and k_d multiply S and S', whose
//   units differ); the paper's scalar gamma_k is the case of equal entries.
//
// Throws std::invalid_argument at construction naming the parameter and value.

#include <string>

#include "amsmc/core/control_law.hpp"
#include "amsmc/core/filtered_differentiator.hpp"
#include "amsmc/core/projection.hpp"

namespace amsmc {

template <int N>
struct AdaptiveMovingSmcParameters {
  using Slopes = typename SlidingSurface<N>::Slopes;
  Slopes c_initial;      ///< c_hat(0), inside [c_min, c_max]
  Slopes gamma_c;        ///< gamma_c_i >= 0
  Slopes c_min;          ///< > 0
  Slopes c_max;          ///< > c_min; the box must be Hurwitz
  Slopes c_bound;        ///< M_c_i of eq. 29, > 0
  Eigen::Vector2d theta_initial{50.0, 0.0};  ///< [k_p (1/s), k_d (no unit)] at start
  Eigen::Vector2d gamma_theta{1.0, 1.0};     ///< Gamma_k, entries >= 0
  Eigen::Vector2d theta_min{0.0, 0.0};       ///< lower bounds of [k_p, k_d], >= 0
  Eigen::Vector2d theta_max{1000.0, 1.0};    ///< upper bounds, > theta_min
  double theta_bound = 1000.0;               ///< M_theta of eq. 28, > 0
  double dead_zone = 0.0;                    ///< epsilon on |S|, >= 0, units of S
  double s_dot_filter_tau_s = 0.002;         ///< S' differentiator time constant
  int s_dot_filter_order = 1;
  CommonLawParameters common;
};

template <int N>
class AdaptiveMovingSmc final : public ControlLaw<N> {
 public:
  using typename ControlLaw<N>::Slopes;
  using Parameters = AdaptiveMovingSmcParameters<N>;

  explicit AdaptiveMovingSmc(const Parameters& p)
      : p_(validated(p)), s_dot_(p.s_dot_filter_tau_s, p.s_dot_filter_order, "amsmc.s_dot_filter") {
    reset();
  }

  void reset() override {
    c_hat_ = p_.c_initial;
    theta_hat_ = p_.theta_initial;
    s_dot_.reset();
  }

  [[nodiscard]] ControlOutput compute(const AffineTerms<N>& terms, const Reference<N>& reference,
                                      double dt) override {
    const auto e = ControlLaw<N>::tracking_errors(terms, reference);
    ControlOutput out;
    out.s = SlidingSurface<N>::value(c_hat_, e);
    out.s_dot = s_dot_.update(out.s, dt);
    const Eigen::Vector2d psi(out.s, out.s_dot);
    const double equivalent = -terms.f + reference(N) - SlidingSurface<N>::slope_term(c_hat_, e);
    out = invert_affine(equivalent, theta_hat_.dot(psi), terms.g_positive, terms.g_negative, p_.common, out);
    if (out.status == ControlStatus::kOk && !out.saturated && std::abs(out.s) > p_.dead_zone && dt > 0.0) {
      adapt(out.s, e, psi, dt);
    }
    return out;
  }

  [[nodiscard]] const char* name() const override { return "amsmc"; }
  [[nodiscard]] Slopes surface_slopes() const override { return c_hat_; }
  [[nodiscard]] Eigen::Vector2d adaptive_gains() const override { return theta_hat_; }
  [[nodiscard]] const Parameters& parameters() const { return p_; }

  /// One step of eqs. 17-18 with projection; public so that tests can drive
  /// the adaptation with adversarial inputs directly.
  void adapt(double s, const typename ControlLaw<N>::Errors& e, const Eigen::Vector2d& psi, double dt) {
    if (!std::isfinite(s) || !e.allFinite() || !psi.allFinite() || !(dt > 0.0) || !std::isfinite(dt)) return;
    // eq. 17 with eq. 29 per component, then the interval [c_min, c_max] ∩ [-M, M].
    const Slopes c_rate_raw = p_.gamma_c.cwiseProduct(s * e.template tail<N - 1>());
    for (int i = 0; i < N - 1; ++i) {
      const Eigen::Matrix<double, 1, 1> ci(c_hat_(i));
      const Eigen::Matrix<double, 1, 1> rate(c_rate_raw(i));
      const double projected = project_ball_rate<1>(ci, rate, p_.c_bound(i))(0);
      const double next = c_hat_(i) + dt * projected;
      const double lo = std::max(p_.c_min(i), -p_.c_bound(i));
      const double hi = std::min(p_.c_max(i), p_.c_bound(i));
      c_hat_(i) = std::isfinite(next) ? std::clamp(next, lo, hi) : c_hat_(i);
    }
    // eq. 18 with eq. 28/30, then box ∩ ball.
    const Eigen::Vector2d theta_rate = project_ball_rate<2>(theta_hat_, p_.gamma_theta.cwiseProduct(s * psi), p_.theta_bound);
    theta_hat_ = retract_into_box_and_ball<2>(theta_hat_ + dt * theta_rate, p_.theta_min, p_.theta_max, p_.theta_bound);
  }

 private:
  static const Parameters& validated(const Parameters& p) {
    require_each("amsmc.c_min", p.c_min, require_positive);
    require_each("amsmc.gamma_c", p.gamma_c, require_non_negative);
    require_each("amsmc.c_bound", p.c_bound, require_positive);
    for (int i = 0; i < N - 1; ++i) {
      const std::string idx = "[" + std::to_string(i) + "]";
      require(std::isfinite(p.c_max(i)) && p.c_max(i) > p.c_min(i), "amsmc.c_max" + idx,
              "> amsmc.c_min" + idx + " = " + format_value(p.c_min(i)), p.c_max(i));
      const double lo = p.c_min(i);
      const double hi = std::min(p.c_max(i), p.c_bound(i));
      require(std::isfinite(p.c_initial(i)) && p.c_initial(i) >= lo && p.c_initial(i) <= hi,
              "amsmc.c_initial" + idx, "in [" + format_value(lo) + ", " + format_value(hi) + "]", p.c_initial(i));
    }
    if (!surface_box_is_hurwitz(p.c_min, p.c_max)) {
      throw std::invalid_argument("amsmc.c_min/c_max must bound a Hurwitz box of surfaces (Kharitonov), got c_min = " +
                                  format_value(p.c_min) + ", c_max = " + format_value(p.c_max));
    }
    require_each("amsmc.gamma_theta", p.gamma_theta, require_non_negative);
    require_each("amsmc.theta_min", p.theta_min, require_non_negative);
    require_positive("amsmc.theta_bound", p.theta_bound);
    for (int i = 0; i < 2; ++i) {
      const std::string idx = "[" + std::to_string(i) + "]";
      require(std::isfinite(p.theta_max(i)) && p.theta_max(i) >= p.theta_min(i), "amsmc.theta_max" + idx,
              ">= amsmc.theta_min" + idx + " = " + format_value(p.theta_min(i)), p.theta_max(i));
      require(std::isfinite(p.theta_initial(i)) && p.theta_initial(i) >= p.theta_min(i) &&
                  p.theta_initial(i) <= p.theta_max(i),
              "amsmc.theta_initial" + idx,
              "in [" + format_value(p.theta_min(i)) + ", " + format_value(p.theta_max(i)) + "]", p.theta_initial(i));
    }
    require(p.theta_min.norm() < p.theta_bound, "amsmc.theta_bound",
            "> ||theta_min|| = " + format_value(p.theta_min.norm()), p.theta_bound);
    require(p.theta_initial.norm() <= p.theta_bound, "amsmc.theta_bound",
            ">= ||theta_initial|| = " + format_value(p.theta_initial.norm()), p.theta_bound);
    require_non_negative("amsmc.dead_zone", p.dead_zone);
    validate_common(p.common, "amsmc");
    return p;
  }

  Parameters p_;
  FilteredDifferentiator s_dot_;
  Slopes c_hat_;
  Eigen::Vector2d theta_hat_;
};

}  // namespace amsmc
