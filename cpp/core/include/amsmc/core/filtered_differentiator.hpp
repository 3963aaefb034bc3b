#pragma once
// A filtered differentiator, discretised by backward Euler on the measured step
// (unconditionally stable, whatever dt the samples arrive with):
//     order 1:  D(s) = s / (tau s + 1)
//     order 2:  D(s) = s / (tau s + 1)^2  (a further first-order low-pass)
// Used for the velocity from position and for S' in AMSMC. Jerk is never
// differentiated twice from position. The first sample after
// reset() initialises the filter and yields 0; dt <= 0 (a repeated sample)
// leaves the estimate unchanged; reseed(x) restarts the difference from x (a
// hole in the samples) and keeps the estimate.

#include "amsmc/core/require.hpp"

namespace amsmc {

class FilteredDifferentiator {
 public:
  FilteredDifferentiator() : FilteredDifferentiator(1.0e-3, 1) {}

  /// tau in seconds (> 0); order 1 or 2. Throws std::invalid_argument naming `name`.
  FilteredDifferentiator(double tau_s, int order, const std::string& name = "differentiator")
      : tau_(tau_s), order_(order) {
    require_positive(name + "_tau_s", tau_s);
    require(order == 1 || order == 2, name + "_order", "1 or 2", order);
  }

  void reset() { initialised_ = false; derivative_ = 0.0; smoothed_ = 0.0; }
  /// The state of `other` (its last input and outputs); this filter's tau and order are kept.
  void copy_state(const FilteredDifferentiator& other) {
    initialised_ = other.initialised_;
    previous_ = other.previous_;
    derivative_ = other.derivative_;
    smoothed_ = other.smoothed_;
  }

  /// After a hole in the samples: the next difference is taken from x; the
  /// estimate is kept (an uninitialised filter is initialised at x). Returns it.
  double reseed(double x) {
    if (!initialised_) return update(x, 0.0);
    previous_ = x;
    return output();
  }

  /// Feeds one sample x taken dt seconds after the previous one; returns dx/dt.
  double update(double x, double dt) {
    if (!initialised_) {
      previous_ = x;
      derivative_ = smoothed_ = 0.0;
      initialised_ = true;
      return 0.0;
    }
    if (!(dt > 0.0)) return output();
    const double alpha = tau_ / (tau_ + dt);
    derivative_ = alpha * derivative_ + (x - previous_) / (tau_ + dt);
    previous_ = x;
    smoothed_ = alpha * smoothed_ + (1.0 - alpha) * derivative_;
    return output();
  }

  [[nodiscard]] double output() const { return order_ == 1 ? derivative_ : smoothed_; }
  [[nodiscard]] double tau() const { return tau_; }
  [[nodiscard]] int order() const { return order_; }

 private:
  double tau_;
  int order_;
  bool initialised_ = false;
  double previous_ = 0.0;
  double derivative_ = 0.0;
  double smoothed_ = 0.0;
};

/// First-order low-pass, backward Euler on the measured step: y' = (x - y) / tau.
/// tau = 0 passes the input through. The first sample after reset() initialises it.
class FirstOrderLowPass {
 public:
  explicit FirstOrderLowPass(double tau_s = 0.0, const std::string& name = "low_pass") : tau_(tau_s) {
    require_non_negative(name + "_tau_s", tau_s);
  }
  void reset() { initialised_ = false; }
  double update(double x, double dt) {
    if (!initialised_ || tau_ == 0.0) {
      y_ = x;
      initialised_ = true;
      return y_;
    }
    if (dt > 0.0) y_ += dt / (tau_ + dt) * (x - y_);
    return y_;
  }
  [[nodiscard]] double output() const { return y_; }

 private:
  double tau_;
  bool initialised_ = false;
  double y_ = 0.0;
};

}  // namespace amsmc
