#include "amsmc/core/septic_hermite_trajectory.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include <Eigen/LU>

namespace amsmc {
namespace {

// Rows: d^m/ds^m of s^k at s = 1 for m = 0..3, k = 4..7: k!/(k-m)!.
Eigen::Matrix4d right_end_inverse() {
  Eigen::Matrix4d m;
  for (int row = 0; row < 4; ++row) {
    for (int col = 0; col < 4; ++col) {
      const int k = col + 4;
      double factor = 1.0;
      for (int j = 0; j < row; ++j) factor *= k - j;
      m(row, col) = factor;
    }
  }
  return m.inverse();
}

bool knot_is_finite(const TrajectoryKnot& k) {
  return std::isfinite(k.t_s) && std::isfinite(k.y_m) && std::isfinite(k.v_m_s) && std::isfinite(k.a_m_s2) &&
         std::isfinite(k.j_m_s3);
}

}  // namespace

void KnotCheck::describe(char* buf, std::size_t size) const {
  switch (error) {
    case KnotError::kNone: std::snprintf(buf, size, "ok"); break;
    case KnotError::kTooFew: std::snprintf(buf, size, "trajectory has no knot"); break;
    case KnotError::kTooMany:
      std::snprintf(buf, size, "trajectory has %.0f knots, more than the bound of %.0f", value, limit);
      break;
    case KnotError::kNonFinite: std::snprintf(buf, size, "knot %d has a non-finite value", index); break;
    case KnotError::kTimesNotIncreasing:
      std::snprintf(buf, size, "knot %d: t = %.9g s does not increase (previous t = %.9g s)", index, value, limit);
      break;
    case KnotError::kPositionOutOfStroke:
      std::snprintf(buf, size, "interval %d: position %.9g m is beyond the soft stroke limit %.9g m", index, value,
                    limit);
      break;
    case KnotError::kVelocityTooHigh:
      std::snprintf(buf, size, "interval %d: |velocity| %.9g m/s exceeds the limit %.9g m/s", index, value, limit);
      break;
    case KnotError::kAccelerationTooHigh:
      std::snprintf(buf, size, "interval %d: |acceleration| %.9g m/s^2 exceeds the limit %.9g m/s^2", index, value,
                    limit);
      break;
    case KnotError::kFirstKnotFarFromStart:
      std::snprintf(buf, size, "first knot is %.9g m from the current position, more than the tolerance %.9g m",
                    value, limit);
      break;
    case KnotError::kInterpolantNonFinite:
      std::snprintf(buf, size, "interval %d: the interpolant is not finite (its knots overflow it)", index);
      break;
  }
}

std::string KnotCheck::describe() const {
  char buf[192];
  describe(buf, sizeof buf);
  return buf;
}

KnotCheck check_knot_structure(const TrajectoryKnot* knots, int count) {
  KnotCheck check;
  if (count < 1 || knots == nullptr) {
    check.error = KnotError::kTooFew;
    check.value = count;
    return check;
  }
  if (count > SepticHermiteTrajectory::kMaxKnots) {
    check.error = KnotError::kTooMany;
    check.value = count;
    check.limit = SepticHermiteTrajectory::kMaxKnots;
    return check;
  }
  for (int i = 0; i < count; ++i) {
    if (!knot_is_finite(knots[i])) {
      check.error = KnotError::kNonFinite;
      check.index = i;
      return check;
    }
    if (i > 0 && !(knots[i].t_s > knots[i - 1].t_s)) {
      check.error = KnotError::kTimesNotIncreasing;
      check.index = i;
      check.value = knots[i].t_s;
      check.limit = knots[i - 1].t_s;
      return check;
    }
  }
  return check;
}

KnotCheck SepticHermiteTrajectory::assign(const TrajectoryKnot* knots, int count) {
  const KnotCheck check = check_knot_structure(knots, count);
  if (!check.ok()) return check;
  static const Eigen::Matrix4d kInverse = right_end_inverse();
  std::copy(knots, knots + count, knots_.begin());
  count_ = count;
  cursor_ = 0;
  for (int i = 0; i + 1 < count; ++i) {
    const TrajectoryKnot& k0 = knots_[i];
    const TrajectoryKnot& k1 = knots_[i + 1];
    const double h = k1.t_s - k0.t_s;
    Coefficients& a = coefficients_[i];
    a(0) = k0.y_m;
    a(1) = h * k0.v_m_s;
    a(2) = h * h * k0.a_m_s2 / 2.0;
    a(3) = h * h * h * k0.j_m_s3 / 6.0;
    // Right-end conditions minus what a_0..a_3 already contribute there.
    Eigen::Vector4d rhs;
    rhs(0) = k1.y_m - (a(0) + a(1) + a(2) + a(3));
    rhs(1) = h * k1.v_m_s - (a(1) + 2.0 * a(2) + 3.0 * a(3));
    rhs(2) = h * h * k1.a_m_s2 - (2.0 * a(2) + 6.0 * a(3));
    rhs(3) = h * h * h * k1.j_m_s3 - 6.0 * a(3);
    a.tail<4>() = kInverse * rhs;
  }
  return check;
}

int SepticHermiteTrajectory::find_segment(double t) const {
  const int segments = count_ - 1;
  int i = std::clamp(cursor_, 0, segments - 1);
  if (t >= knots_[i].t_s && t <= knots_[i + 1].t_s) return i;
  if (i + 1 < segments && t >= knots_[i + 1].t_s && t <= knots_[i + 2].t_s) return cursor_ = i + 1;
  // Binary search: the first knot with time > t, minus one.
  const auto* begin = knots_.data();
  const auto* it = std::upper_bound(begin, begin + count_, t,
                                    [](double value, const TrajectoryKnot& k) { return value < k.t_s; });
  cursor_ = std::clamp(static_cast<int>(it - begin) - 1, 0, segments - 1);
  return cursor_;
}

SepticHermiteTrajectory::Sample SepticHermiteTrajectory::evaluate_segment(int segment, double t) const {
  const double t0 = knots_[segment].t_s;
  const double h = knots_[segment + 1].t_s - t0;
  const double s = (t - t0) / h;
  const Coefficients& a = coefficients_[segment];
  // Horner for p and its first four derivatives in s.
  double d[5] = {0.0, 0.0, 0.0, 0.0, 0.0};
  for (int k = 7; k >= 0; --k) {
    d[4] = d[4] * s + d[3];
    d[3] = d[3] * s + d[2];
    d[2] = d[2] * s + d[1];
    d[1] = d[1] * s + d[0];
    d[0] = d[0] * s + a(k);
  }
  // d[m] is p^(m)(s)/m!; the t-derivative is m! d[m] / h^m.
  Sample out;
  const double inv_h = 1.0 / h;
  out << d[0], d[1] * inv_h, 2.0 * d[2] * inv_h * inv_h, 6.0 * d[3] * inv_h * inv_h * inv_h,
      24.0 * d[4] * inv_h * inv_h * inv_h * inv_h;
  return out;
}

SepticHermiteTrajectory::Sample SepticHermiteTrajectory::evaluate(double t) const {
  Sample out = Sample::Zero();
  if (count_ == 0) {
    out(0) = std::numeric_limits<double>::quiet_NaN();
    return out;
  }
  if (count_ == 1 || t < knots_[0].t_s) {
    out(0) = knots_[0].y_m;
    return out;
  }
  if (t > knots_[count_ - 1].t_s) {
    out(0) = knots_[count_ - 1].y_m;
    return out;
  }
  return evaluate_segment(find_segment(t), t);
}

KnotCheck SepticHermiteTrajectory::check_limits(const TrajectoryLimits& limits, double start_position_m) const {
  KnotCheck check;
  if (count_ == 0) {
    check.error = KnotError::kTooFew;
    return check;
  }
  if (std::isfinite(start_position_m)) {
    const double distance = std::abs(knots_[0].y_m - start_position_m);
    if (distance > limits.start_tolerance_m) {
      check.error = KnotError::kFirstKnotFarFromStart;
      check.index = 0;
      check.value = distance;
      check.limit = limits.start_tolerance_m;
      return check;
    }
  }
  // The interpolant can overshoot between knots, so check it densely, knots included.
  constexpr int kSamplesPerInterval = 64;
  const int intervals = std::max(1, count_ - 1);
  for (int i = 0; i < intervals; ++i) {
    for (int j = 0; j <= kSamplesPerInterval; ++j) {
      Sample r;
      if (count_ == 1) {
        r << knots_[0].y_m, knots_[0].v_m_s, knots_[0].a_m_s2, knots_[0].j_m_s3, 0.0;
      } else {
        const double t = knots_[i].t_s + (knots_[i + 1].t_s - knots_[i].t_s) * j / kSamplesPerInterval;
        r = evaluate_segment(i, t);
      }
      check.index = i;
      // A NaN passes every comparison below: it is refused on its own.
      if (!r.head<3>().allFinite()) {
        check.error = KnotError::kInterpolantNonFinite;
        return check;
      }
      if (r(0) < limits.position_min_m || r(0) > limits.position_max_m) {
        check.error = KnotError::kPositionOutOfStroke;
        check.value = r(0);
        check.limit = r(0) < limits.position_min_m ? limits.position_min_m : limits.position_max_m;
        return check;
      }
      if (std::abs(r(1)) > limits.velocity_max_m_s) {
        check.error = KnotError::kVelocityTooHigh;
        check.value = std::abs(r(1));
        check.limit = limits.velocity_max_m_s;
        return check;
      }
      if (std::abs(r(2)) > limits.acceleration_max_m_s2) {
        check.error = KnotError::kAccelerationTooHigh;
        check.value = std::abs(r(2));
        check.limit = limits.acceleration_max_m_s2;
        return check;
      }
    }
  }
  check.index = -1;
  return check;
}

}  // namespace amsmc
