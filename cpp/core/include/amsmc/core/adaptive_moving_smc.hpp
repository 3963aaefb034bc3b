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
// Where the paper is loose, and what this class adds:
// - the adaptive laws are integrated by forward Euler over the MEASURED step
//   dt, after computing U with the current estimates;
// - eq. 29 keeps |c_hat_i| <= M_c_i and eq. 28/30 keeps ||theta_hat|| <= M_theta;
//   neither keeps the surface Hurwitz, so each c_hat_i also stays in
//   [c_min_i, c_max_i] with c_min > 0, and the whole box is checked Hurwitz at
//   construction (Kharitonov); k_p and k_d stay in [theta_min, theta_max] with
//   theta_min >= 0;
// - adaptation stops while the output saturates (the plant does not see U);
// - Gamma_k may differ per component (k_p and k_d multiply S and S', whose
//   units differ); the paper's scalar gamma_k is the case of equal entries.
//
// Robust-adaptation options (each off by default, which is the law above):
// - leakage (sigma-modification) towards the initial estimates:
//       c_hat'     = gamma_c S e^(i) / n_c - sigma_c (c_hat - c_hat(0))
//       theta_hat' = Gamma_k S Psi / n_theta - sigma_theta (theta_hat - theta_hat(0))
//   The leakage part is integrated exactly (a factor exp(-sigma dt) on the
//   distance to the initial value, after the Euler step of the gradient part),
//   so a long stall cannot overshoot;
// - normalisation: n_theta = 1 + ||Psi||^2 / m_theta^2, n_c = 1 + ||e_(1..n-1)||^2 / m_c^2
//   (m = 0: n = 1). It bounds the rate: |k_d'| <= gamma_kd m_theta^2 / 2 whatever S S';
// - saturated_adaptation: while |U| > u_max, kFreeze stops everything (the
//   default), kLeak lets only the leakage act, kConditional also keeps each
//   gradient component whose first-order effect on U points away from the
//   saturated bound (dU/dp_j rate_j of the sign opposite to U's);
// - disturbance_observer_rad_s > 0 (n = 3 only): e'' is taken from
//   a_m + d_hat instead of the model's a_m alone, d_hat the acceleration the
//   model does not explain, from a DisturbanceObserver on the position. With
//   a_m from the pressures, S then holds the force friction leaves (the static
//   error the surface would otherwise balance against c_1 e).
//
// Throws std::invalid_argument at construction naming the parameter and value.

#include <cmath>
#include <limits>
#include <string>

#include "amsmc/core/control_law.hpp"
#include "amsmc/core/disturbance_observer.hpp"
#include "amsmc/core/filtered_differentiator.hpp"
#include "amsmc/core/projection.hpp"

namespace amsmc {

enum class SaturatedAdaptation { kFreeze, kLeak, kConditional };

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
  double s_dot_filter_tau_s = 0.002;         ///< S' differentiator time constant
  int s_dot_filter_order = 1;
  double leakage_c = 0.0;                     ///< sigma_c (1/s), >= 0
  double leakage_theta = 0.0;                 ///< sigma_theta (1/s), >= 0
  double theta_normalisation = 0.0;           ///< m_theta, units of Psi, >= 0 (0 = off)
  double c_normalisation = 0.0;               ///< m_c, units of e', e'', ..., >= 0 (0 = off)
  SaturatedAdaptation saturated_adaptation = SaturatedAdaptation::kFreeze;
  double disturbance_observer_rad_s = 0.0;    ///< w of the observer of a_m's error (n = 3), 0 = off
  double disturbance_observer_limit = 20.0;   ///< bound on |d_hat|, units of e^(n-1) (m/s^2), > 0
  CommonLawParameters common;
};

template <int N>
class AdaptiveMovingSmc final : public ControlLaw<N> {
 public:
  using typename ControlLaw<N>::Slopes;
  using Parameters = AdaptiveMovingSmcParameters<N>;

  explicit AdaptiveMovingSmc(const Parameters& p)
      : p_(validated(p)), s_dot_(p.s_dot_filter_tau_s, p.s_dot_filter_order, "s_dot_filter") {
    if constexpr (N == 3) {
      if (p_.disturbance_observer_rad_s > 0.0) {
        observer_ = DisturbanceObserver(p_.disturbance_observer_rad_s, p_.disturbance_observer_limit,
                                        "disturbance_observer");
      }
    }
    reset();
  }

  void reset() override {
    c_hat_ = p_.c_initial;
    theta_hat_ = p_.theta_initial;
    s_dot_.reset();
    observer_.reset();
  }

  /// A live gain change. c_hat, theta_hat, the S' filter and the observer's estimates
  /// keep their values: the new gains act on them from the next step. c_initial and
  /// theta_initial are the leakage's targets from then on and the estimates' start at
  /// the next ENABLE. An observer switched on starts afresh at the next step, as at ENABLE. The keys that define the sets
  /// c_hat and theta_hat are kept in, and the S' filter's, do not change live (the
  /// schema refuses them), so the estimates stay inside their sets.
  bool retune(const ControlLaw<N>& prepared) noexcept override {
    const auto* law = as_law<AdaptiveMovingSmc>(prepared);
    if (law == nullptr) return false;
    const bool observer_was_on = p_.disturbance_observer_rad_s > 0.0;
    p_ = law->p_;
    observer_.retune(law->observer_);
    if (!observer_was_on && p_.disturbance_observer_rad_s > 0.0) observer_.reset();
    return true;
  }

  bool copy_state(const ControlLaw<N>& other) noexcept override {
    const auto* law = as_law<AdaptiveMovingSmc>(other);
    if (law == nullptr) return false;
    c_hat_ = law->c_hat_;
    theta_hat_ = law->theta_hat_;
    s_dot_.copy_state(law->s_dot_);
    observer_.copy_state(law->observer_);
    return true;
  }

  [[nodiscard]] ControlOutput compute(const AffineTerms<N>& measured, const Reference<N>& reference,
                                      double dt) override {
    AffineTerms<N> terms = measured;
    if constexpr (N == 3) {
      if (p_.disturbance_observer_rad_s > 0.0) {
        terms.output(2) += observer_.update(measured.output(0), measured.output(1), measured.output(2), dt);
      }
    }
    const auto e = ControlLaw<N>::tracking_errors(terms, reference);
    ControlOutput out;
    out.s = SlidingSurface<N>::value(c_hat_, e);
    out.s_dot = s_dot_.update(out.s, dt);
    const Eigen::Vector2d psi(out.s, out.s_dot);
    const double equivalent = -terms.f + reference(N) - SlidingSurface<N>::slope_term(c_hat_, e);
    out = invert_affine(equivalent, theta_hat_.dot(psi), terms.g_positive, terms.g_negative, p_.common, out);
    if (out.status != ControlStatus::kOk || !(dt > 0.0)) return out;
    if (!out.saturated) {
      adapt(out.s, e, psi, dt, Gates::all());
    } else if (p_.saturated_adaptation == SaturatedAdaptation::kConditional) {
      adapt(out.s, e, psi, dt, away_from_saturation(out, e, psi, dt));
    } else if (p_.saturated_adaptation != SaturatedAdaptation::kFreeze && leaks()) {
      adapt(out.s, e, psi, dt, Gates::none());
    }
    return out;
  }

  /// Which gradient components of eqs. 17-18 act in a step (1 = on, 0 = off);
  /// the leakage always acts when adapt() is called.
  struct Gates {
    Slopes c;
    Eigen::Vector2d theta;
    static Gates all() { return {Slopes::Ones(), Eigen::Vector2d::Ones()}; }
    static Gates none() { return {Slopes::Zero(), Eigen::Vector2d::Zero()}; }
  };

  [[nodiscard]] const char* name() const override { return "amsmc"; }
  /// The slopes S and U use: c_hat.
  [[nodiscard]] Slopes surface_slopes() const override { return c_hat_; }
  [[nodiscard]] const Slopes& c_hat() const { return c_hat_; }
  /// The gains U uses: [k_hat_p, k_hat_d].
  [[nodiscard]] Eigen::Vector2d adaptive_gains() const override { return theta_hat_; }
  [[nodiscard]] const Eigen::Vector2d& theta_hat() const { return theta_hat_; }
  [[nodiscard]] const Parameters& parameters() const { return p_; }
  /// d_hat, the acceleration the law adds to the model's, the one the model does not explain
  /// (units of y^(n-1); NaN when the observer is off).
  [[nodiscard]] double disturbance_estimate() const {
    return p_.disturbance_observer_rad_s > 0.0 ? observer_.estimate() : std::numeric_limits<double>::quiet_NaN();
  }

  /// One step of eqs. 17-18 with projection; public so that tests can drive
  /// the adaptation with adversarial inputs directly.
  void adapt(double s, const typename ControlLaw<N>::Errors& e, const Eigen::Vector2d& psi, double dt) {
    adapt(s, e, psi, dt, Gates::all());
  }

  void adapt(double s, const typename ControlLaw<N>::Errors& e, const Eigen::Vector2d& psi, double dt,
             const Gates& gates) {
    if (!std::isfinite(s) || !e.allFinite() || !psi.allFinite() || !(dt > 0.0) || !std::isfinite(dt)) return;
    const Slopes slope_errors = e.template tail<N - 1>();
    const double c_norm = p_.c_normalisation > 0.0
                              ? 1.0 + slope_errors.squaredNorm() / (p_.c_normalisation * p_.c_normalisation)
                              : 1.0;
    const double theta_norm = p_.theta_normalisation > 0.0
                                  ? 1.0 + psi.squaredNorm() / (p_.theta_normalisation * p_.theta_normalisation)
                                  : 1.0;
    // A huge ||e|| or ||Psi|| can overflow the squared norm: the rate is then 0, not NaN.
    const Slopes c_gradient = p_.gamma_c.cwiseProduct(s * slope_errors) / c_norm;
    const Slopes c_rate_raw = std::isfinite(c_norm) ? Slopes((gates.c.array() > 0.0).select(c_gradient.array(), 0.0))
                                                    : Slopes(Slopes::Zero());
    const double c_keep = std::exp(-p_.leakage_c * dt);
    // eq. 17 with eq. 29 per component, then the interval [c_min, c_max] ∩ [-M, M].
    for (int i = 0; i < N - 1; ++i) {
      const Eigen::Matrix<double, 1, 1> ci(c_hat_(i));
      const Eigen::Matrix<double, 1, 1> rate(c_rate_raw(i));
      const double projected = project_ball_rate<1>(ci, rate, p_.c_bound(i))(0);
      const double next = leak(c_hat_(i) + dt * projected, p_.c_initial(i), p_.leakage_c, c_keep);
      const double lo = std::max(p_.c_min(i), -p_.c_bound(i));
      const double hi = std::min(p_.c_max(i), p_.c_bound(i));
      c_hat_(i) = std::isfinite(next) ? std::clamp(next, lo, hi) : c_hat_(i);
    }
    // eq. 18 with eq. 28/30, then box ∩ ball.
    const Eigen::Vector2d theta_gradient = p_.gamma_theta.cwiseProduct(s * psi) / theta_norm;
    const Eigen::Vector2d theta_rate_raw =
        std::isfinite(theta_norm) ? Eigen::Vector2d((gates.theta.array() > 0.0).select(theta_gradient.array(), 0.0))
                                  : Eigen::Vector2d(Eigen::Vector2d::Zero());
    const Eigen::Vector2d theta_rate = project_ball_rate<2>(theta_hat_, theta_rate_raw, p_.theta_bound);
    const double theta_keep = std::exp(-p_.leakage_theta * dt);
    Eigen::Vector2d theta_next = theta_hat_ + dt * theta_rate;
    for (int i = 0; i < 2; ++i) theta_next(i) = leak(theta_next(i), p_.theta_initial(i), p_.leakage_theta, theta_keep);
    theta_hat_ = retract_into_box_and_ball<2>(theta_next, p_.theta_min, p_.theta_max, p_.theta_bound);
  }

  private:
  // The exact solution of x' = -sigma (x - x0) over dt, applied after the
  // Euler step of the gradient part; sigma = 0 leaves x bit for bit.
  static double leak(double x, double x0, double sigma, double keep) {
    return sigma > 0.0 ? x0 + (x - x0) * keep : x;
  }

  [[nodiscard]] bool leaks() const { return p_.leakage_c > 0.0 || p_.leakage_theta > 0.0; }

  // Conditional integration while saturated: keep gradient component j only if
  // its first-order effect on the bracket of eq. 16, d(bracket)/dp_j rate_j,
  // has the sign opposite to U (it moves U back towards the linear range).
  // d(bracket)/dc_i = -(e^(i) + k_p e^(i-1) + k_d e^(i-1) / (tau + dt)) (S and
  // the first-order S' filter both move with c_hat), d/dk_p = -S, d/dk_d = -S'.
  Gates away_from_saturation(const ControlOutput& out, const typename ControlLaw<N>::Errors& e,
                             const Eigen::Vector2d& psi, double dt) const {
    const double sign_u = out.u_unsaturated > 0.0 ? 1.0 : -1.0;
    const double through_s = theta_hat_(0) + theta_hat_(1) / (s_dot_.tau() + dt);
    Gates g = Gates::none();
    for (int i = 0; i < N - 1; ++i) {
      const double d_bracket = -(e(i + 1) + through_s * e(i));
      const double rate = p_.gamma_c(i) * out.s * e(i + 1);
      g.c(i) = sign_u * d_bracket * rate < 0.0 ? 1.0 : 0.0;
    }
    for (int i = 0; i < 2; ++i) {
      const double rate = p_.gamma_theta(i) * out.s * psi(i);
      g.theta(i) = sign_u * (-psi(i)) * rate < 0.0 ? 1.0 : 0.0;
    }
    return g;
  }

  static const Parameters& validated(const Parameters& p) {
    require_each("c_min", p.c_min, require_positive);
    require_each("gamma_c", p.gamma_c, require_non_negative);
    require_each("c_bound", p.c_bound, require_positive);
    for (int i = 0; i < N - 1; ++i) {
      const std::string idx = "[" + std::to_string(i) + "]";
      require(std::isfinite(p.c_max(i)) && p.c_max(i) > p.c_min(i), "c_max" + idx,
              "> c_min" + idx + " = " + format_value(p.c_min(i)), p.c_max(i));
      const double lo = p.c_min(i);
      const double hi = std::min(p.c_max(i), p.c_bound(i));
      require(std::isfinite(p.c_initial(i)) && p.c_initial(i) >= lo && p.c_initial(i) <= hi,
              "c_initial" + idx, "in [" + format_value(lo) + ", " + format_value(hi) + "]", p.c_initial(i));
    }
    if (!surface_box_is_hurwitz(p.c_min, p.c_max)) {
      throw std::invalid_argument("c_min/c_max must bound a Hurwitz box of surfaces (Kharitonov), got c_min = " +
                                  format_value(p.c_min) + ", c_max = " + format_value(p.c_max));
    }
    require_each("gamma_theta", p.gamma_theta, require_non_negative);
    require_each("theta_min", p.theta_min, require_non_negative);
    require_positive("theta_bound", p.theta_bound);
    for (int i = 0; i < 2; ++i) {
      const std::string idx = "[" + std::to_string(i) + "]";
      require(std::isfinite(p.theta_max(i)) && p.theta_max(i) >= p.theta_min(i), "theta_max" + idx,
              ">= theta_min" + idx + " = " + format_value(p.theta_min(i)), p.theta_max(i));
      require(std::isfinite(p.theta_initial(i)) && p.theta_initial(i) >= p.theta_min(i) &&
                  p.theta_initial(i) <= p.theta_max(i),
              "theta_initial" + idx,
              "in [" + format_value(p.theta_min(i)) + ", " + format_value(p.theta_max(i)) + "]", p.theta_initial(i));
    }
    require(p.theta_min.norm() < p.theta_bound, "theta_bound",
            "> ||theta_min|| = " + format_value(p.theta_min.norm()), p.theta_bound);
    require(p.theta_initial.norm() <= p.theta_bound, "theta_bound",
            ">= ||theta_initial|| = " + format_value(p.theta_initial.norm()), p.theta_bound);
    require_non_negative("disturbance_observer_rad_s", p.disturbance_observer_rad_s);
    require_positive("disturbance_observer_limit", p.disturbance_observer_limit);  // also while off
    if (p.disturbance_observer_rad_s > 0.0 && N != 3) {
      throw std::invalid_argument(
          "disturbance_observer_rad_s must be 0 for n = " + std::to_string(N) +
          " (the observer corrects the acceleration e'' of an n = 3 model), got " +
          format_value(p.disturbance_observer_rad_s));
    }
    require_non_negative("leakage_c", p.leakage_c);
    require_non_negative("leakage_theta", p.leakage_theta);
    require_non_negative("theta_normalisation", p.theta_normalisation);
    require_non_negative("c_normalisation", p.c_normalisation);
    validate_common(p.common);
    return p;
  }

  Parameters p_;
  FilteredDifferentiator s_dot_;
  Slopes c_hat_;
  Eigen::Vector2d theta_hat_;
  DisturbanceObserver observer_;  // with disturbance_observer_rad_s > 0 (n = 3) only
};

}  // namespace amsmc
