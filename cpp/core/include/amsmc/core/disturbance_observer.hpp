#pragma once
// An extended-state observer of the acceleration the control model does not
// explain (Coulomb and Stribeck friction, a load, a wrong mass):
//
//   x_hat' = v_hat + 3 w (y - x_hat)
//   v_hat' = a_m + d_hat + 3 w^2 (y - x_hat)
//   d_hat' = w^3 (y - x_hat)
//
// y is the measured position, a_m the model's acceleration (for the pneumatic
// model, from the measured pressures), w the bandwidth: the error dynamics have
// a triple pole at -w, so a constant disturbance is found with no steady-state
// error, and d_hat follows d through w^3 / (s + w)^3. At rest against
// friction the rig's acceleration is 0 while a_m is F / M, so d_hat -> -a_m,
// and a law that uses a_m + d_hat for e'' sees the error the friction holds.
//
// The first sample starts the state at y and v. At rest (|v| <= kRestSpeed) the
// rig's acceleration is 0, so d = -a_m there: d_hat starts at that (within the
// limit) instead of at 0, so a loop enabled against friction does not spend the
// observer's settling time (~6 / w) pushing on it. Moving, it starts at 0.
//
// Forward Euler over the measured dt (stable for w dt < 2; the configuration
// keeps w <= 500 rad/s, w dt <= 0.5 at 1 kHz); |d_hat| <= limit. A non-finite
// input or a bad dt leaves the state as it is. Control core: no clock, no
// allocation. Throws std::invalid_argument naming the parameter and value.

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "amsmc/core/require.hpp"

namespace amsmc {

class DisturbanceObserver {
 public:
  static constexpr double kMaxBandwidthRadS = 500.0;
  static constexpr double kRestSpeed = 0.01;  ///< m/s: at or below, the first sample takes the rig as at rest

  DisturbanceObserver() = default;
  DisturbanceObserver(double bandwidth_rad_s, double limit, const std::string& name)
      : w_(bandwidth_rad_s), limit_(limit) {
    require(std::isfinite(bandwidth_rad_s) && bandwidth_rad_s > 0.0 && bandwidth_rad_s <= kMaxBandwidthRadS,
            name + "_rad_s", "in (0, " + format_value(kMaxBandwidthRadS) + "] rad/s", bandwidth_rad_s);
    require(std::isfinite(limit) && limit > 0.0, name + "_limit", "> 0 and finite", limit);
  }

  /// One step: y the position (m), v a velocity estimate to start from (m/s),
  /// a_model the model's acceleration (m/s^2), dt (s). Returns d_hat.
  double update(double y, double v, double a_model, double dt) {
    if (!std::isfinite(y) || !std::isfinite(a_model) || !(dt > 0.0) || !std::isfinite(dt)) return d_hat_;
    if (!started_) {
      x_hat_ = y;
      v_hat_ = std::isfinite(v) ? v : 0.0;
      d_hat_ = std::isfinite(v) && std::abs(v) <= kRestSpeed ? std::clamp(-a_model, -limit_, limit_) : 0.0;
      started_ = true;
      return d_hat_;
    }
    const double w = w_;
    const double r = y - x_hat_;
    const double x_next = x_hat_ + dt * (v_hat_ + 3.0 * w * r);
    const double v_next = v_hat_ + dt * (a_model + d_hat_ + 3.0 * w * w * r);
    d_hat_ = std::clamp(d_hat_ + dt * w * w * w * r, -limit_, limit_);
    x_hat_ = x_next;
    v_hat_ = v_next;
    return d_hat_;
  }

  void reset() {
    started_ = false;
    x_hat_ = v_hat_ = d_hat_ = 0.0;
  }
  /// The bandwidth and limit of `prepared` (checked when it was built); the estimates are kept.
  void retune(const DisturbanceObserver& prepared) {
    w_ = prepared.w_;
    limit_ = prepared.limit_;
  }
  /// The estimates of `other`; this observer's bandwidth and limit are kept.
  void copy_state(const DisturbanceObserver& other) {
    started_ = other.started_;
    x_hat_ = other.x_hat_;
    v_hat_ = other.v_hat_;
    d_hat_ = other.d_hat_;
  }

  [[nodiscard]] double estimate() const { return d_hat_; }
  [[nodiscard]] double velocity() const { return v_hat_; }
  [[nodiscard]] double bandwidth() const { return w_; }

 private:
  double w_ = 0.0;
  double limit_ = 0.0;
  bool started_ = false;
  double x_hat_ = 0.0;
  double v_hat_ = 0.0;
  double d_hat_ = 0.0;
};

}  // namespace amsmc
