#pragma once
// Keeping adaptive estimates in their sets (Remark 5, eqs. 28-30, and the box
// bounds this project adds).
//
// project_ball_rate: eq. 28/30. Inside the ball ||x|| < M, or on its boundary
// with the rate pointing inwards, the rate is unchanged; on or outside the
// boundary with x^T rate > 0 the radial component is removed:
//     P[rate] = rate - x x^T rate / ||x||^2.
// For a scalar (eq. 29) this stops the estimate at the bound.
//
// The continuous projection alone does not keep a discrete (Euler) update in
// the set, so each update is followed by retract_into_box_and_ball, which
// returns a point of box ∩ ball: x itself when it is inside, else a point on
// the segment from the box's lower corner (which must lie in the ball) to the
// box-clamped x. Allocation-free.

#include <algorithm>
#include <cmath>

#include <Eigen/Core>

namespace amsmc {

template <int M>
Eigen::Matrix<double, M, 1> project_ball_rate(const Eigen::Matrix<double, M, 1>& estimate,
                                              const Eigen::Matrix<double, M, 1>& rate, double radius) {
  const double norm2 = estimate.squaredNorm();
  const double outward = estimate.dot(rate);
  if (norm2 >= radius * radius && outward > 0.0 && norm2 > 0.0) return rate - estimate * (outward / norm2);
  return rate;
}

template <int M>
Eigen::Matrix<double, M, 1> retract_into_box_and_ball(const Eigen::Matrix<double, M, 1>& x,
                                                      const Eigen::Matrix<double, M, 1>& lower,
                                                      const Eigen::Matrix<double, M, 1>& upper, double radius) {
  Eigen::Matrix<double, M, 1> boxed = x.cwiseMax(lower).cwiseMin(upper);
  if (!boxed.allFinite()) boxed = lower;  // a NaN update must not poison the estimate
  if (boxed.squaredNorm() <= radius * radius) return boxed;
  // ||lower + s d||^2 = radius^2 for s in [0, 1]; lower is inside the ball.
  const Eigen::Matrix<double, M, 1> d = boxed - lower;
  const double a = d.squaredNorm();
  const double b = 2.0 * lower.dot(d);
  const double c = lower.squaredNorm() - radius * radius;
  const double s = std::clamp((-b + std::sqrt(std::max(0.0, b * b - 4.0 * a * c))) / (2.0 * a), 0.0, 1.0);
  // Rounding can leave the result a hair outside; shrink by one part in 1e12.
  return lower + d * (s * (1.0 - 1.0e-12));
}

}  // namespace amsmc
