#pragma once
// The reference trajectory: knots (t_i, y_i, v_i, a_i, j_i), each interval
// joined by the degree-7 polynomial that matches position, velocity,
// acceleration and jerk at both ends, so the reference is C3 (the third-order
// surface needs y_d..y_d''' and the laws y_d^(n)). Before the first knot the
// first position is held, after the last knot the last position, both with zero
// derivatives.
//
// On an interval of length h, with s = (t - t_i)/h in [0, 1],
//     y(t) = sum_{k=0}^{7} a_k s^k,  y^(m)(t) = h^-m d^m/ds^m sum a_k s^k,
// a_0..a_3 from the left knot and a_4..a_7 from a 4x4 solve against the right.
// The interpolation is exact for any polynomial of degree <= 7.
//
// Storage is fixed (kMaxKnots), so assigning a trajectory in the loop
// allocates nothing. assign() and check_limits() return a KnotCheck instead of
// throwing, since trajectories arrive at run time; KnotCheck::describe(buf, n)
// writes the message without allocating.

#include <array>
#include <cstddef>
#include <limits>
#include <string>

#include <Eigen/Core>

namespace amsmc {

struct TrajectoryKnot {
  double t_s = 0.0;
  double y_m = 0.0;
  double v_m_s = 0.0;
  double a_m_s2 = 0.0;
  double j_m_s3 = 0.0;
};

/// Limits a trajectory must respect; soft stroke and kinematic limits.
struct TrajectoryLimits {
  double position_min_m = -std::numeric_limits<double>::infinity();
  double position_max_m = std::numeric_limits<double>::infinity();
  double velocity_max_m_s = std::numeric_limits<double>::infinity();
  double acceleration_max_m_s2 = std::numeric_limits<double>::infinity();
  double start_tolerance_m = std::numeric_limits<double>::infinity();  ///< first knot vs current position
};

enum class KnotError : int {
  kNone = 0,
  kTooFew,               ///< no knot
  kTooMany,              ///< more than kMaxKnots
  kNonFinite,            ///< a NaN or infinite value
  kTimesNotIncreasing,   ///< t_i <= t_{i-1}
  kPositionOutOfStroke,  ///< knot or interpolant beyond the soft stroke
  kVelocityTooHigh,
  kAccelerationTooHigh,
  kFirstKnotFarFromStart,
  kInterpolantNonFinite,  ///< finite knots whose interpolant overflows (e.g. a jerk of 1e308)
};

struct KnotCheck {
  KnotError error = KnotError::kNone;
  int index = -1;      ///< offending knot (or interval) index
  double value = 0.0;  ///< offending value
  double limit = 0.0;  ///< the limit it broke
  [[nodiscard]] bool ok() const { return error == KnotError::kNone; }
  /// The message, written into buf (NUL-terminated, truncated to size): no allocation.
  void describe(char* buf, std::size_t size) const;
  [[nodiscard]] std::string describe() const;
};

class SepticHermiteTrajectory {
 public:
  static constexpr int kMaxKnots = 256;
  /// y, y', y'', y''', y'''' at one instant (m, m/s, ..., m/s^4).
  using Sample = Eigen::Matrix<double, 5, 1>;

  /// Replaces the trajectory if the knots are structurally valid (count,
  /// finite, strictly increasing times); otherwise keeps the old one.
  KnotCheck assign(const TrajectoryKnot* knots, int count);

  /// Checks knots and the interpolant, sampled densely on every interval,
  /// against the limits; `start_position_m` (NaN to skip) against the first knot.
  [[nodiscard]] KnotCheck check_limits(const TrajectoryLimits& limits,
                                       double start_position_m = std::numeric_limits<double>::quiet_NaN()) const;

  /// The reference at time t (s, on the knots' time axis).
  [[nodiscard]] Sample evaluate(double t) const;

  [[nodiscard]] int size() const { return count_; }
  [[nodiscard]] bool empty() const { return count_ == 0; }
  [[nodiscard]] double start_time() const { return knots_[0].t_s; }
  [[nodiscard]] double end_time() const { return knots_[count_ - 1].t_s; }
  [[nodiscard]] const TrajectoryKnot& knot(int i) const { return knots_[i]; }

 private:
  using Coefficients = Eigen::Matrix<double, 8, 1>;
  [[nodiscard]] Sample evaluate_segment(int segment, double t) const;
  [[nodiscard]] int find_segment(double t) const;

  std::array<TrajectoryKnot, kMaxKnots> knots_{};
  std::array<Coefficients, kMaxKnots - 1> coefficients_{};
  int count_ = 0;
  mutable int cursor_ = 0;  // last segment used: the loop asks for increasing times
};

/// Validates a knot sequence structurally without touching any trajectory.
KnotCheck check_knot_structure(const TrajectoryKnot* knots, int count);

}  // namespace amsmc
