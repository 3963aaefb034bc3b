#pragma once
// OscillationBackoff: a bound on the loop's gain from the loop's own limit
// cycle, for the rigs the estimators have not caught up with.
//
// Why. The loss of loop the campaigns find is one mechanism: a light rig,
// late by a few samples and a spool lag, on which the loops around the
// position (the surface, the observer) cross over M_model / M_rig faster than
// designed, and the valve rings from rail to rail at 10-20 Hz. The inertia
// estimator removes it (the model's mass is what those loops are divided by),
// but only once the rig has moved fast enough for its regression: on a slow
// trajectory that takes seconds of oscillation, or never comes (campaign draw
// 867 with the tuner's trial 166: 15.6 % of the run saturated, all of it in
// the 5 s before the ratio moved; with the ratio at 0.8 from the start, 0.09 %).
//
// What it watches. Only the command: a reversal is a saturated sample at the
// rail opposite to the last saturated sample's. A move that saturates
// accelerating and then braking is one reversal; a limit cycle at the rails is
// two a period. A leaky count (time constant `memory_s`) of reversals
// reaching `reversals` is a detection.
//
// What it does. Each detection multiplies the factor by `step`, never below
// `floor`, and empties the count, so the next one needs as many reversals at
// the lower gain. The loop runs its model at min(inertia ratio, factor) of the
// configured mass: the rig is taken to be at most that heavy, which lowers
// the position loops' gains by the same factor and leaves the force loop
// (pressures to command) as it is. The factor never rises again while the
// process runs (enable keeps it, as the estimators keep their fits): a bound
// that only falls cannot make a cycle of its own, and a rig that rang once
// will ring again at the gain that made it. `reset()` is for a new rig.
//
// The dead-time estimator goes first. With the estimator in the loop
// (on_dead_time), nothing is counted while no dead time is applied, and the
// count is emptied whenever the applied dead time has risen 2 % above its
// lowest value since the last emptying (an estimate still rising): the backoff
// counts only once the loop's dead time is known, and not while it still rises.
//
// Failure modes, by construction: a detection makes the loop slower, never
// faster; at most log(floor) / log(step) detections ever act; a loop that
// never saturates at both rails is never touched.
//
// No clock, no allocation: the caller passes dt.

#include <algorithm>
#include <cmath>
#include <limits>

#include "amsmc/core/require.hpp"

namespace amsmc {

struct OscillationBackoffParameters {
  bool enabled = false;
  double reversals = 6.0;   ///< leaky count of rail-to-rail reversals that makes a detection, > 1
  double memory_s = 0.5;    ///< its time constant (s), > 0
  double step = 0.8;        ///< the factor after a detection is step times the one before, in (0, 1)
  double floor = 0.4;       ///< it never goes below this, in (0, 1]

  void validate() const {
    require(std::isfinite(reversals) && reversals > 1.0, "reversals",
            "> 1 (one reversal is a move that brakes)", reversals);
    require_positive("memory_s", memory_s);
    require(std::isfinite(step) && step > 0.0 && step < 1.0, "step", "in (0, 1)",
            step);
    require(std::isfinite(floor) && floor > 0.0 && floor <= 1.0, "floor", "in (0, 1]",
            floor);
  }
};

class OscillationBackoff {
 public:
  explicit OscillationBackoff(const OscillationBackoffParameters& p) : p_(p) {
    p.validate();
    reset();
  }

  /// A new rig: factor 1, nothing counted, no dead time seen.
  void reset() {
    factor_ = 1.0;
    count_ = 0.0;
    last_rail_ = 0;
    detections_ = 0;
    waiting_for_dead_time_ = false;
    reference_dead_time_s_ = std::numeric_limits<double>::infinity();
  }

  /// The dead time the loop applies this step (s), when it has a dead-time
  /// estimator: 0 (none yet) holds the count empty; a rise of more than 2 %
  /// above its lowest value since the count was last emptied empties it.
  void on_dead_time(double applied_s) {
    if (!(applied_s > 0.0)) {
      waiting_for_dead_time_ = true;
      count_ = 0.0;
      reference_dead_time_s_ = std::numeric_limits<double>::infinity();
      return;
    }
    waiting_for_dead_time_ = false;
    if (std::isinf(reference_dead_time_s_) || applied_s > kTighteningRise * reference_dead_time_s_) {
      count_ = 0.0;  // the first dead time, or one still rising
      reference_dead_time_s_ = applied_s;
    } else {
      reference_dead_time_s_ = std::min(reference_dead_time_s_, applied_s);
    }
  }

  /// One control step: whether the command saturated, the command before
  /// saturation (its sign is the rail), and dt (s). Returns true when this
  /// step made a detection that lowered the factor.
  bool update(bool saturated, double u_unsaturated, double dt) {
    if (!(dt > 0.0) || !std::isfinite(dt) || waiting_for_dead_time_) return false;
    count_ *= std::exp(-dt / p_.memory_s);
    if (!saturated || !(u_unsaturated != 0.0)) return false;  // NaN and 0 name no rail
    const int rail = u_unsaturated > 0.0 ? 1 : -1;
    if (last_rail_ != 0 && rail != last_rail_) count_ += 1.0;
    last_rail_ = rail;
    if (count_ < p_.reversals) return false;
    count_ = 0.0;
    ++detections_;
    const double lower = std::max(p_.floor, factor_ * p_.step);
    const bool lowered = lower < factor_;
    factor_ = lower;
    return lowered;
  }

  /// The bound on the inertia ratio the loop runs at, in [floor, 1].
  [[nodiscard]] double factor() const { return factor_; }
  /// The leaky count of reversals now.
  [[nodiscard]] double count() const { return count_; }
  /// Detections so far (those at the floor included).
  [[nodiscard]] long detections() const { return detections_; }
  [[nodiscard]] const OscillationBackoffParameters& parameters() const { return p_; }
  /// The applied dead time's rise that empties the count (1.02: 2 %).
  static constexpr double kTighteningRise = 1.02;

 private:
  OscillationBackoffParameters p_;
  double factor_ = 1.0;
  double count_ = 0.0;
  int last_rail_ = 0;
  long detections_ = 0;
  bool waiting_for_dead_time_ = false;
  double reference_dead_time_s_ = std::numeric_limits<double>::infinity();
};

}  // namespace amsmc
