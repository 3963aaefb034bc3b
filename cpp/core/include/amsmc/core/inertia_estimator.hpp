#pragma once
// InertiaEstimator: the moving mass from the measured force and acceleration,
// not from the sliding variable, and the inertia ratio the control model uses.
//
// Why. The control model of eq. 31-41 divides everything by the model's mass
// M: the acceleration in S (a = F/M) and the gain g. On a rig lighter than M
// the loop gain is M/M_true too high; with sensor delay and spool lag that is a
// saturated limit cycle: without this estimator, the robustness campaign's
// rigs under 20 kg against the 17 kg model are where AMSMC loses the loop
// (docs/design/estimators.md, "The inertia estimator"). An estimate from S's own
// gradient (lambda' = -gamma S w) is biased by the same delays; this one is
// not, because it never looks at the loop.
//
// Regression (Newton on the carriage, F_p from the measured pressures):
//     F_p = S_P p_P - S_N p_N - (S_P - S_N) P_E = M a + b v + F_c sgn(v) + d
// with M, b, F_c, d unknown (d: a constant load). Every signal goes through
// the same low-pass G (two first-order stages at `filter_hz`), and a, v are
// differences of G y, so the filtered regression holds for G's linear part
// whatever the delay of the sensors: y, p_P and p_N late by the same samples
// shift both sides alike, and the valve (spool lag, gain, saturation) does
// not enter at all. Recursive least squares with exponential forgetting
// (`memory_s`), updated only while |G a| >= `min_acceleration_m_s2` and
// |G v| >= `min_speed_m_s` (at rest the regressors are degenerate and the
// covariance would wind up; near v = 0 stiction and the Stribeck peak are not
// in the regression), its covariance bounded by the prior.
//
// The ratio lambda = M_hat / M_model, clamped into [ratio_min, ratio_max],
// starts at `ratio_initial` and moves only once `min_updates` excited samples
// are in and the estimate's standard deviation (the residuals' variance times
// P_MM) is within `max_relative_std` of M_model: a few samples of a slow move
// give garbage, which must not reach the loop. It then follows the estimate
// through a first-order lag, faster down (`ratio_time_constant_s`: a lighter
// rig is the unstable case) than up (`ratio_rise_time_constant_s`).
//
// Failure modes, by construction of the clamp: an estimate biased high leaves
// the model as configured (ratio_max = 1: never heavier, because the
// campaigns' heavy rigs saturate with their true mass); one biased low makes
// the loop slower, never faster, than designed.
//
// No clock, no allocation: the caller passes dt.

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "amsmc/core/recursive_least_squares.hpp"
#include "amsmc/core/require.hpp"

namespace amsmc {

struct InertiaEstimatorParameters {
  bool enabled = false;
  double filter_hz = 15.0;               ///< corner of each of G's two stages
  double memory_s = 20.0;                ///< RLS forgetting time constant
  double min_acceleration_m_s2 = 0.5;    ///< |G a| below this: no update
  double min_speed_m_s = 0.05;           ///< |G v| below this: no update (stiction, Stribeck peak)
  double ratio_min = 0.4;                ///< lower bound of M_hat / M_model
  double ratio_max = 1.0;                ///< upper bound (1: never heavier than the model)
  double ratio_initial = 1.0;            ///< the ratio before the estimate has enough samples
  double ratio_time_constant_s = 0.05;   ///< the applied ratio follows a lower estimate this slowly
  double ratio_rise_time_constant_s = 1.0;  ///< and a higher one this slowly
  int min_updates = 50;                  ///< excited samples before the ratio moves
  double max_relative_std = 0.05;        ///< and only while std(M_hat) <= this times M_model

  void validate() const {
    require_positive("filter_hz", filter_hz);
    require_positive("memory_s", memory_s);
    require_positive("min_acceleration_m_s2", min_acceleration_m_s2);
    require(std::isfinite(ratio_min) && ratio_min > 0.0 && ratio_min <= 1.0, "ratio_min",
            "in (0, 1]", ratio_min);
    require(std::isfinite(ratio_max) && ratio_max >= 1.0, "ratio_max", ">= 1", ratio_max);
    require(std::isfinite(ratio_initial) && ratio_initial >= ratio_min && ratio_initial <= ratio_max,
            "ratio_initial",
            "in [ratio_min, ratio_max] = [" + format_value(ratio_min) + ", " + format_value(ratio_max) + "]",
            ratio_initial);
    require_positive("ratio_time_constant_s", ratio_time_constant_s);
    require_positive("ratio_rise_time_constant_s", ratio_rise_time_constant_s);
    require_non_negative("min_speed_m_s", min_speed_m_s);
    require(min_updates >= 0, "min_updates", ">= 0", min_updates);
    require_positive("max_relative_std", max_relative_std);
  }
};

class InertiaEstimator {
 public:
  using Vector4 = Eigen::Matrix<double, 4, 1>;
  using Matrix4 = Eigen::Matrix<double, 4, 4>;

  InertiaEstimator(const InertiaEstimatorParameters& p, double model_mass_kg, double model_viscous_n_s_per_m)
      : p_(p), model_mass_kg_(model_mass_kg), model_viscous_(model_viscous_n_s_per_m) {
    p.validate();
    require_positive("model_mass_kg", model_mass_kg);
    // Prior spreads: mass within its own size, the forces within a few hundred N.
    p0_.setZero();
    p0_.diagonal() << model_mass_kg * model_mass_kg, 1.0e6, 1.0e5, 1.0e5;
    reset();
  }

  /// Back to the prior (the model's mass and friction, ratio_initial).
  void reset() {
    theta_ << model_mass_kg_, model_viscous_, 0.0, 0.0;
    cov_ = p0_;
    for (auto* s : {&gy_, &gf_, &gs_}) s->setZero();
    y_prev_ = y_prev2_ = 0.0;
    samples_ = 0;
    elapsed_s_ = 0.0;
    updates_ = 0;
    residual_var_ = kInitialResidualVar;
    ratio_ = p_.ratio_initial;
  }

  /// After a hole in the samples: the regression's filters start again at rest on
  /// the next sample (and wait as at the start); the fit and the ratio are kept.
  void restart() {
    samples_ = 0;
    elapsed_s_ = 0.0;
  }

  /// One sample: the piston force (N, from the measured pressures), the
  /// position (m), a velocity estimate (m/s, for the sign of friction) and
  /// the time since the last sample (s). Returns the ratio to apply.
  double update(double force_n, double position_m, double velocity_m_s, double dt) {
    if (!(dt > 0.0) || !std::isfinite(force_n) || !std::isfinite(position_m) || !std::isfinite(velocity_m_s)) {
      return ratio_;
    }
    const double sign = velocity_m_s > 0.0 ? 1.0 : (velocity_m_s < 0.0 ? -1.0 : 0.0);
    if (samples_ == 0) {  // start G at rest on the first sample: no start-up transient
      gy_.setConstant(position_m);
      gf_.setConstant(force_n);
      gs_.setConstant(sign);
      y_prev_ = y_prev2_ = position_m;
    }
    const double alpha = 1.0 - std::exp(-2.0 * M_PI * p_.filter_hz * dt);
    stage(gy_, position_m, alpha);
    stage(gf_, force_n, alpha);
    stage(gs_, sign, alpha);
    const double gy = gy_(1);
    const double v = (gy - y_prev_) / dt;
    const double a = (gy - 2.0 * y_prev_ + y_prev2_) / (dt * dt);
    y_prev2_ = y_prev_;
    y_prev_ = gy;
    ++samples_;
    elapsed_s_ += dt;
    // G starts at rest on the first sample: if the carriage was moving, its start-up
    // transient is a fake acceleration of hundreds of m/s^2, which the squares would
    // remember for the whole memory. Ten time constants of a stage let it die out.
    if (samples_ < 3 || elapsed_s_ < 10.0 / (2.0 * M_PI * p_.filter_hz)) return ratio_;

    if (std::abs(a) >= p_.min_acceleration_m_s2 && std::abs(v) >= p_.min_speed_m_s) {
      const Vector4 phi(a, v, gs_(1), 1.0);
      rls_update<4>(theta_, cov_, phi, gf_(1), std::exp(-dt / p_.memory_s), p0_.diagonal(), residual_var_);
      ++updates_;
    }
    if (updates_ >= p_.min_updates && mass_std_kg() <= p_.max_relative_std * model_mass_kg_) {
      const double target = std::clamp(theta_(0) / model_mass_kg_, p_.ratio_min, p_.ratio_max);
      const double tau = target < ratio_ ? p_.ratio_time_constant_s : p_.ratio_rise_time_constant_s;
      ratio_ += (1.0 - std::exp(-dt / tau)) * (target - ratio_);
    }
    return ratio_;
  }

  [[nodiscard]] double ratio() const { return ratio_; }
  [[nodiscard]] double mass_estimate_kg() const { return theta_(0); }
  /// [M, b, F_c, d]: mass (kg), viscous (N s/m), Coulomb (N), constant load (N).
  [[nodiscard]] const Vector4& parameters() const { return theta_; }
  [[nodiscard]] long updates() const { return updates_; }
  /// The estimate's standard deviation, kg: sqrt(residual variance * P_MM).
  [[nodiscard]] double mass_std_kg() const { return std::sqrt(std::max(residual_var_, 0.0) * cov_(0, 0)); }

 private:
  static void stage(Eigen::Vector2d& g, double in, double alpha) {
    g(0) += alpha * (in - g(0));
    g(1) += alpha * (g(0) - g(1));
  }

  static constexpr double kInitialResidualVar = 100.0;  // N^2: (10 N)^2 until the residuals say otherwise

  InertiaEstimatorParameters p_;
  double model_mass_kg_;
  double model_viscous_;
  Matrix4 p0_;
  Vector4 theta_;
  Matrix4 cov_;
  Eigen::Vector2d gy_, gf_, gs_;
  double y_prev_ = 0.0, y_prev2_ = 0.0;
  long samples_ = 0;
  double elapsed_s_ = 0.0;
  long updates_ = 0;
  double residual_var_ = kInitialResidualVar;
  double ratio_ = 1.0;
};

}  // namespace amsmc
