#pragma once
// DeadTimeEstimator: the loop's dead time, from what the valve was told and
// what the pressures did.
//
// Why. In S = c_1 e + c_2 e' + e'' (eq. 42) e'' comes from the measured
// pressures, so U = g^-1 [... - c_2 e'' - k_p S ...] closes an inner force
// loop of gain w_F = c_2 + k_p (1/s): e''' = -w_F e'' + ... On its own that
// loop is w_F / s. Delays in it (sensor delay, spool lag, the pressure
// low-pass, the zero-order hold) add a phase of -w T at w, so its phase margin
// is pi/2 - w_F T and it is lost at w_F T = pi/2: the dead time T says how near
// a rig is to ringing at the rails (docs/design/estimators.md, "The dead-time
// estimator").
//
// What it measures. The control model says the jerk is f + g u (eq. 38); the
// part the command makes is w_k = g_k u_k, known when u_k is sent. The jerk
// the rig made is z_k = (a_k - a_{k-1}) / dt - f_k, with a = e'' + y_d'' the
// acceleration from the pressures the loop uses (after its low-pass). A finite
// impulse response
//     z_k = sum_{j=1..J} h_j w_{k-j}
// is fitted by recursive least squares with exponential forgetting, on the
// differences z_k - z_{k-1} and w_k - w_{k-1} (the same filter on both sides
// keeps h, and takes out what the model gets wrong slowly: a valve's phi off by
// 15 %, friction, a load, which would otherwise correlate with the past
// commands at every lag and smear h towards the window's end); on a rig
// whose valve is the model's, late by D samples, h = delta(j - D). Spool lag,
// the pressure low-pass and a valve gain off by some percent smear and scale
// h; its centroid
//     T = dt m_1 / m_0,   m_0 = sum_j h_j,  m_1 = sum_j j h_j
// is the mean delay of the loop, the slope of its phase at low frequency
// (first-order lag tau: centroid tau; pure delay D: D). That is the T of the
// margin above, whatever made it. m_0 and m_1 are linear in h, so the noise of
// single coefficients (large when the command is smooth and its lags are
// nearly collinear) cancels in them; clipping h at 0 first would not (noise
// alone would then give a centroid mid-window).
//
// Trust. The estimate is used only after `min_updates` samples in which the
// command moved (the RMS of its steps w_k - w_{k-1} over the J lags at least `min_excitation`),
// only while m_0 (the valve's gain against the model's, 1 on a matched rig)
// is at least `min_gain`, and only while the centroid's standard deviation
// (first order: residual variance times c' P c, c_j = (j - T/dt) / m_0) is at
// most `max_std_s`: at rest the regression sees noise, and a command that
// does not move the pressures says nothing about when they move. Noise that
// feeds back through the loop (u answers the pressures' noise) correlates z
// with w at short lags: the estimate is then biased short, which leaves the
// gains as designed, never lower than the rig needs.
//
// The applied dead time follows the estimate through a first-order lag, fast
// up (`rise_time_constant_s`: a longer dead time is the unstable case) and slow
// down (`fall_time_constant_s`), and starts at `initial_s`.
//
// What it is for. The loop reports the applied dead time (status_t.dead_time_s)
// and gates the oscillation backoff with it (OscillationBackoff::on_dead_time),
// for every law whose model the loop may change.
//
// No clock, no allocation: the caller passes dt.

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>

#include "amsmc/core/recursive_least_squares.hpp"
#include "amsmc/core/require.hpp"

namespace amsmc {

struct DeadTimeEstimatorParameters {
  static constexpr int kLags = 24;       ///< J: the impulse response's length, samples
  bool enabled = false;
  double memory_s = 10.0;                ///< RLS forgetting time constant
  double min_excitation = 20.0;          ///< m/s^3: RMS of w's steps over the J lags below this: no update
  double min_gain = 0.3;                 ///< sum h below this: the estimate is not trusted
  int min_updates = 1000;                ///< excited samples before the estimate is trusted
  double max_std_s = 5.0e-4;             ///< s: and only while the centroid's std is at most this
  double initial_s = 0.0;                ///< the applied dead time until then (0: none)
  double rise_time_constant_s = 0.05;    ///< the applied dead time follows a longer estimate this fast
  double fall_time_constant_s = 2.0;     ///< and a shorter one this slowly

  void validate() const {
    require_positive("memory_s", memory_s);
    require_non_negative("min_excitation", min_excitation);
    require_positive("min_gain", min_gain);
    require(min_updates >= 0, "min_updates", ">= 0", min_updates);
    require_positive("max_std_s", max_std_s);
    require_non_negative("initial_s", initial_s);
    require_positive("rise_time_constant_s", rise_time_constant_s);
    require_positive("fall_time_constant_s", fall_time_constant_s);
  }
};

class DeadTimeEstimator {
 public:
  static constexpr int kLags = DeadTimeEstimatorParameters::kLags;
  using Vector = Eigen::Matrix<double, kLags, 1>;
  using Matrix = Eigen::Matrix<double, kLags, kLags>;

  explicit DeadTimeEstimator(const DeadTimeEstimatorParameters& p) : p_(p) {
    p.validate();
    reset();
  }

  /// Back to the prior: no impulse response, the applied dead time initial_s.
  void reset() {
    h_.setZero();
    cov_ = Matrix::Identity() * kPriorVariance;
    updates_ = 0;
    residual_var_ = 0.0;
    std_s_ = std::numeric_limits<double>::infinity();
    applied_s_ = p_.initial_s;
    estimate_s_ = std::numeric_limits<double>::quiet_NaN();
    restart();
  }

  /// The command history starts again (the loop was not running): the fit is kept.
  void restart() {
    history_.setZero();
    filled_ = 0;
  }

  /// One sample: z, the jerk the rig made over the last step (m/s^3, the
  /// model's f taken out), w, the jerk the command sent now will make in the
  /// model (g u, m/s^3), and dt (s). Returns the applied dead time (s).
  double update(double z, double w, double dt) {
    if (!(dt > 0.0) || !std::isfinite(z) || !std::isfinite(w)) {
      restart();  // a hole in the history: the regressor would be wrong for J samples
      return applied_s_;
    }
    // history_(j - 1) = w_{k-j} - w_{k-j-1}: the steps of the commands before this one.
    // Both sides differenced (the same LTI filter on both keeps h): what the model
    // gets wrong slowly (phi off by 15 %, friction, a load) is gone from the fit.
    const bool have_previous = filled_ > 0;
    const double dz = z - previous_z_, dw = w - previous_w_;
    previous_z_ = z;
    previous_w_ = w;
    // Excited: the command steps in the window have an RMS of min_excitation or more
    // (a test on the regressor only, so it cannot bias the fit).
    // The centroid changes only with the fit: it is recomputed after one, not every sample.
    if (filled_ > kLags && history_.norm() >= p_.min_excitation * std::sqrt(double(kLags))) {
      rls_update<kLags>(h_, cov_, history_, dz, std::exp(-dt / p_.memory_s), Vector::Constant(kPriorVariance),
                        residual_var_);
      ++updates_;
      centroid(dt);
    }
    if (have_previous) {
      for (int j = kLags - 1; j > 0; --j) history_(j) = history_(j - 1);
      history_(0) = dw;
    }
    filled_ = std::min(filled_ + 1, kLags + 1);

    if (trusted()) {
      const double tau = estimate_s_ > applied_s_ ? p_.rise_time_constant_s : p_.fall_time_constant_s;
      applied_s_ += (1.0 - std::exp(-dt / tau)) * (estimate_s_ - applied_s_);
    }
    return applied_s_;
  }

  /// The dead time the loop uses (s): initial_s until the estimate is trusted.
  [[nodiscard]] double dead_time_s() const { return applied_s_; }
  /// The centroid of h after the newest fit (s); NaN before the first.
  [[nodiscard]] double estimate_s() const { return estimate_s_; }
  /// m_0 = sum_j h_j: the valve's gain against the model's.
  [[nodiscard]] double gain() const { return h_.sum(); }
  /// The centroid's standard deviation (s), +inf before it can be had.
  [[nodiscard]] double estimate_std_s() const { return std_s_; }
  [[nodiscard]] const Vector& impulse_response() const { return h_; }
  [[nodiscard]] long updates() const { return updates_; }
  [[nodiscard]] bool trusted() const {
    return updates_ >= p_.min_updates && gain() >= p_.min_gain && std_s_ <= p_.max_std_s;
  }

 private:
  /// estimate_s_ and std_s_ from h and its covariance.
  void centroid(double dt) {
    const Vector lags = Vector::LinSpaced(kLags, 1.0, kLags);
    const double m0 = h_.sum();
    if (!(m0 > 0.0)) {
      estimate_s_ = 0.0;
      std_s_ = std::numeric_limits<double>::infinity();
      return;
    }
    const double samples = lags.dot(h_) / m0;
    const Vector c = (lags.array() - samples).matrix() / m0;  // d(m_1 / m_0)/dh
    estimate_s_ = std::clamp(samples, 0.0, double(kLags)) * dt;
    std_s_ = updates_ > 0 ? dt * std::sqrt(std::max(residual_var_, 0.0) * c.dot(cov_ * c))
                          : std::numeric_limits<double>::infinity();
  }

  // The prior spread of each h_j (unitless: 1 is the model's whole valve gain at one lag),
  // over w's scale (m/s^3)^-2 so that the first samples move h at the rate of w.
  static constexpr double kPriorVariance = 1.0e-4;

  DeadTimeEstimatorParameters p_;
  Vector h_;
  Matrix cov_;
  Vector history_;
  int filled_ = 0;
  long updates_ = 0;
  double previous_z_ = 0.0, previous_w_ = 0.0;
  double residual_var_ = 0.0;
  double std_s_ = std::numeric_limits<double>::infinity();
  double applied_s_ = 0.0;
  double estimate_s_ = std::numeric_limits<double>::quiet_NaN();
};

}  // namespace amsmc
