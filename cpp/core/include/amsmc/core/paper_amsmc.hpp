#pragma once
// The paper's AMSMC as the paper writes it (`amsmc-paper`): eqs. 13-18 (eqs. 45-46
// for the pneumatic rig) with the projection of eqs. 28-30, and nothing else.
//
//   S          = sum_{i=1}^{n-1} c_hat_i e^(i-1) + e^(n-1)        (eq. 3, moving)
//   Psi        = [S, S']^T                                        (eq. 15)
//   U_PD       = theta_hat^T Psi = k_p S + k_d S'                 (eqs. 14-15)
//   U          = g^-1 [-f + y_d^(n) - sum c_hat_i e^(i) - U_PD]   (eqs. 13, 16)
//   c_hat_i'   = gamma_c_i S e^(i),  projected on |c_hat_i| <= M_c_i  (eqs. 17, 29)
//   theta_hat' = gamma_k S Psi,      projected on ||theta_hat|| <= M_theta (eqs. 18, 28, 30)
//
// The discrete-time necessities, and only those (docs/design/paper-law.md, "Where the
// paper is loose"), each with its reason:
// 1. The measured step: the adaptive laws are integrated by forward Euler over the dt
//    passed to compute(), the time since the previous sample, after U is computed
//    with the current estimates; a sample period that wanders changes the integral
//    the paper's continuous laws describe, a fixed nominal step would not.
// 2. The filtered S': S' in Psi is a first- or second-order filtered derivative of S
//    (s_dot_filter_tau_s, s_dot_filter_order). The paper differentiates S exactly;
//    a sampled S differentiated raw turns every sample's noise into k_d S'.
// 3. The Hurwitz box: eq. 29 keeps |c_hat_i| <= M_c_i, which does not keep the moving
//    surface Hurwitz (c_hat_i may reach 0 or below). Each c_hat_i stays in
//    [c_min_i, M_c_i] with c_min > 0, and the whole box is checked Hurwitz at
//    construction (Kharitonov), so every surface the adaptation reaches is stable.
//    k_p and k_d stay >= 0: with the model exact the loop is (1 + k_d) S' = -k_p S + d,
//    a decay of S only for k_p >= 0 and 1 + k_d > 0 (and 0 is the corner the
//    retraction of theta starts from).
// 4. The retraction after each Euler step: the continuous projection alone does not
//    keep a discrete update in its set (one step can cross the bound), so after each
//    step c_hat_i is clamped into its box and theta_hat retracted into
//    {theta >= 0} ∩ {||theta|| <= M_theta} (retract_into_box_and_ball).
//
// Deliberately absent (they are the robust law's, AdaptiveMovingSmc): freezing while
// saturated, per-component Gamma_k (the paper's gamma_k is a scalar), leakage,
// normalisation, a disturbance observer; and the loop does not change this law's model
// (takes_model_estimates() is false: no inertia estimate, no oscillation backoff).
//
// The constructor throws std::invalid_argument naming the parameter (amsmc_paper.*)
// and its value; compute() allocates and throws nothing.

#include <algorithm>
#include <cmath>
#include <string>

#include "amsmc/core/control_law.hpp"
#include "amsmc/core/filtered_differentiator.hpp"
#include "amsmc/core/projection.hpp"

namespace amsmc {

template <int N>
struct PaperAmsmcParameters {
  using Slopes = typename SlidingSurface<N>::Slopes;
  Slopes c_initial = Slopes::Ones();  ///< c_hat(0), inside [c_min, c_bound]
  Slopes gamma_c = Slopes::Ones();    ///< gamma_c_i of eq. 17, > 0
  Slopes c_min = Slopes::Ones();      ///< lower corner of the Hurwitz box, > 0
  Slopes c_bound = Slopes::Ones();    ///< M_c_i of eq. 29, the box's upper corner, > c_min
  Eigen::Vector2d theta_initial{50.0, 0.0};  ///< theta_hat(0) = [k_p (1/s), k_d (no unit)], >= 0
  double gamma_k = 1.0;                      ///< gamma_k of eq. 18 (one gain for k_p and k_d), > 0
  double theta_bound = 1000.0;               ///< M_theta of eq. 28, >= ||theta_initial||
  double s_dot_filter_tau_s = 0.002;         ///< S' differentiator time constant, > 0
  int s_dot_filter_order = 1;                ///< 1 or 2
  /// false: eqs. 17-18 integrated as they stand, with neither the projection of eqs. 28-30
  /// nor the retraction, so c_hat and theta_hat may leave their sets. Not a controller-file
  /// key: it exists for the tests that show the set checks can fail.
  bool projection = true;
  CommonLawParameters common;
};

template <int N>
class PaperAmsmc final : public ControlLaw<N> {
 public:
  using typename ControlLaw<N>::Slopes;
  using typename ControlLaw<N>::Errors;
  using Parameters = PaperAmsmcParameters<N>;

  explicit PaperAmsmc(const Parameters& p)
      : p_(validated(p)), s_dot_(p.s_dot_filter_tau_s, p.s_dot_filter_order, "s_dot_filter") {
    reset();
  }

  void reset() override {
    c_hat_ = p_.c_initial;
    theta_hat_ = p_.theta_initial;
    s_dot_.reset();
  }

  /// A live gain change: the estimates and the S' filter keep their values. The keys
  /// that define the sets (c_min, c_bound, theta_bound) and the filter's do not change
  /// live (the schema refuses them), so the estimates stay inside their sets.
  bool retune(const ControlLaw<N>& prepared) noexcept override {
    const auto* law = as_law<PaperAmsmc>(prepared);
    if (law != nullptr) p_ = law->p_;
    return law != nullptr;
  }

  bool copy_state(const ControlLaw<N>& other) noexcept override {
    const auto* law = as_law<PaperAmsmc>(other);
    if (law == nullptr) return false;
    c_hat_ = law->c_hat_;
    theta_hat_ = law->theta_hat_;
    s_dot_.copy_state(law->s_dot_);
    return true;
  }

  [[nodiscard]] ControlOutput compute(const AffineTerms<N>& terms, const Reference<N>& reference,
                                      double dt) override {
    const Errors e = ControlLaw<N>::tracking_errors(terms, reference);
    ControlOutput out;
    out.s = SlidingSurface<N>::value(c_hat_, e);
    out.s_dot = s_dot_.update(out.s, dt);
    const Eigen::Vector2d psi(out.s, out.s_dot);
    const double equivalent = -terms.f + reference(N) - SlidingSurface<N>::slope_term(c_hat_, e);
    out = invert_affine(equivalent, theta_hat_.dot(psi), terms.g_positive, terms.g_negative, p_.common, out);
    if (out.status == ControlStatus::kOk) adapt(out.s, e, psi, dt);
    return out;
  }

  /// One Euler step of eqs. 17-18 with the projection of eqs. 28-30 and the retraction;
  /// public so that tests can drive the adaptation directly. A non-finite input or a
  /// step dt <= 0 leaves the estimates as they are.
  void adapt(double s, const Errors& e, const Eigen::Vector2d& psi, double dt) {
    if (!std::isfinite(s) || !e.allFinite() || !psi.allFinite() || !(dt > 0.0) || !std::isfinite(dt)) return;
    if (!p_.projection) {
      for (int i = 0; i < N - 1; ++i) c_hat_(i) += dt * p_.gamma_c(i) * s * e(i + 1);
      theta_hat_ += dt * p_.gamma_k * s * psi;
      return;
    }
    for (int i = 0; i < N - 1; ++i) {
      // eq. 17, projected by eq. 29 (for a scalar: stopped at the bound), then the box.
      const Eigen::Matrix<double, 1, 1> ci(c_hat_(i));
      const Eigen::Matrix<double, 1, 1> rate(p_.gamma_c(i) * s * e(i + 1));
      const double next = c_hat_(i) + dt * project_ball_rate<1>(ci, rate, p_.c_bound(i))(0);
      c_hat_(i) = std::isfinite(next) ? std::clamp(next, p_.c_min(i), p_.c_bound(i)) : c_hat_(i);
    }
    // eq. 18, projected by eqs. 28 and 30, then {theta >= 0} ∩ ball.
    const Eigen::Vector2d rate = project_ball_rate<2>(theta_hat_, Eigen::Vector2d(p_.gamma_k * s * psi), p_.theta_bound);
    theta_hat_ = retract_into_box_and_ball<2>(theta_hat_ + dt * rate, Eigen::Vector2d::Zero(),
                                              Eigen::Vector2d::Constant(p_.theta_bound), p_.theta_bound);
  }

  [[nodiscard]] const char* name() const override { return "amsmc-paper"; }
  [[nodiscard]] Slopes surface_slopes() const override { return c_hat_; }
  [[nodiscard]] Eigen::Vector2d adaptive_gains() const override { return theta_hat_; }
  [[nodiscard]] bool takes_model_estimates() const noexcept override { return false; }
  [[nodiscard]] const Parameters& parameters() const { return p_; }

 private:
  static const Parameters& validated(const Parameters& p) {
    require_each("c_min", p.c_min, require_positive);
    require_each("gamma_c", p.gamma_c, require_positive);
    for (int i = 0; i < N - 1; ++i) {
      const std::string idx = "[" + std::to_string(i) + "]";
      require(std::isfinite(p.c_bound(i)) && p.c_bound(i) > p.c_min(i), "c_bound" + idx,
              "> c_min" + idx + " = " + format_value(p.c_min(i)), p.c_bound(i));
      require(std::isfinite(p.c_initial(i)) && p.c_initial(i) >= p.c_min(i) && p.c_initial(i) <= p.c_bound(i),
              "c_initial" + idx, "in [" + format_value(p.c_min(i)) + ", " + format_value(p.c_bound(i)) + "]",
              p.c_initial(i));
    }
    if (!surface_box_is_hurwitz(p.c_min, p.c_bound)) {
      throw std::invalid_argument(
          "c_min/c_bound must bound a Hurwitz box of surfaces (Kharitonov), got c_min = " +
          format_value(p.c_min) + ", c_bound = " + format_value(p.c_bound));
    }
    require_each("theta_initial", p.theta_initial, require_non_negative);
    require_positive("gamma_k", p.gamma_k);
    require(std::isfinite(p.theta_bound) && p.theta_bound > 0.0 && p.theta_initial.norm() <= p.theta_bound,
            "theta_bound", "> 0 and >= ||theta_initial|| = " + format_value(p.theta_initial.norm()),
            p.theta_bound);
    validate_common(p.common);
    return p;
  }

  Parameters p_;
  FilteredDifferentiator s_dot_;
  Slopes c_hat_;
  Eigen::Vector2d theta_hat_;
};

}  // namespace amsmc
