#pragma once
// A convex set of third-order surfaces (n = 3) whose damping and natural
// frequency are bounded, for the estimates c_hat = (c_1, c_2) of AMSMC.
//
// For S = c_1 e + c_2 e' + e'' the surface polynomial is p^2 + c_2 p + c_1, so
//     omega = sqrt(c_1),   zeta = c_2 / (2 sqrt(c_1)).
// The damped set {c_2 >= 2 zeta_min sqrt(c_1)} is not convex (it lies above a
// concave curve), and a projection onto a non-convex set does not keep the
// Lyapunov argument of eqs. 21-27. A tangent of a concave curve lies above the
// whole curve, so the half-plane
//     c_2 >= zeta_min (w_t + c_1 / w_t)          (the tangent at c_1 = w_t^2)
// implies zeta >= zeta_min everywhere; and it is the best one can do with a
// convex set: a convex lower boundary g >= 2 zeta_min sqrt(c_1) touches the
// curve at one point at most, where it must lie above that point's tangent.
// This set is that half-plane, with w_t = sqrt(omega_lo omega_hi), intersected
// with the box
//     c_1 in [omega_lo^2, omega_hi^2] = [max(omega_min^2, lower_1), min(omega_max^2, upper_1)],
//     c_2 in [lower_2, upper_2]:
// a convex polygon inside the damped set. At omega = sqrt(c_1) it demands
//     zeta >= zeta_min (rho + 1 / rho) / 2,   rho = omega / w_t,
// exact at w_t and strictest at the ends of the range, (sqrt(R) + 1 / sqrt(R)) / 2
// with R = omega_hi / omega_lo: 1.06 for R = 2, 1.25 for R = 4. A narrow
// frequency range keeps it tight.
//
// retract() is the nearest point of the polygon in the metric
// ||x||_W^2 = sum_i x_i^2 / gamma_i, the metric of the Lyapunov function (21):
// for any c* in the set ||retract(x) - c*||_W <= ||x - c*||_W, so the
// retraction never increases the parameter part of V. A point outside is moved
// onto the boundary, then a further 1e-9 of the way to the polygon's centroid,
// and checked against every half-plane; if rounding still leaves it outside,
// the centroid is returned. Allocation-free; construction validates (throws
// std::invalid_argument naming the parameter and value).

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <string>

#include <Eigen/Core>

#include "amsmc/core/require.hpp"

namespace amsmc {

class DampedSurfaceSet {
 public:
  static constexpr int kMaxHalfPlanes = 5;  // the box and the tangent
  static constexpr int kMaxVertices = kMaxHalfPlanes;  // a polygon of k half-planes has at most k vertices

  DampedSurfaceSet() = default;

  /// lower/upper: the box on (c_1, c_2) it is intersected with; gamma: the
  /// adaptation gains (> 0) that define the metric of retract().
  DampedSurfaceSet(double zeta_min, double omega_min, double omega_max, const Eigen::Vector2d& lower,
                   const Eigen::Vector2d& upper, const Eigen::Vector2d& gamma, const std::string& name = "amsmc")
      : zeta_min_(zeta_min) {
    require_positive(name + ".zeta_min", zeta_min);
    require_non_negative(name + ".omega_min_rad_s", omega_min);
    require(!std::isnan(omega_max) && omega_max > omega_min, name + ".omega_max_rad_s",
            "> " + name + ".omega_min_rad_s = " + format_value(omega_min), omega_max);
    for (int i = 0; i < 2; ++i) {
      require(std::isfinite(gamma(i)) && gamma(i) > 0.0, name + ".gamma_c[" + std::to_string(i) + "]",
              "> 0 with " + name + ".surface_set = \"damped\" (it sets the metric of the retraction)", gamma(i));
      metric_(i) = 1.0 / std::sqrt(gamma(i));
    }
    const double c1_lo = std::max(omega_min * omega_min, lower(0));
    const double c1_hi = std::min(omega_max * omega_max, upper(0));
    require(std::isfinite(c1_hi) && c1_hi > c1_lo && c1_lo > 0.0, name + ".omega_max_rad_s",
            "such that [max(omega_min^2, c_min[0]), min(omega_max^2, c_max[0], c_bound[0])] = [" +
                format_value(c1_lo) + ", " + format_value(c1_hi) + "] is a non-empty interval of c_1 > 0",
            omega_max);
    omega_lo_ = std::sqrt(c1_lo);
    omega_hi_ = std::sqrt(c1_hi);
    add_half_plane(-1.0, 0.0, -c1_lo);
    add_half_plane(1.0, 0.0, c1_hi);
    add_half_plane(0.0, -1.0, -lower(1));
    add_half_plane(0.0, 1.0, upper(1));
    // The box as the starting polygon, then clipped by each tangent.
    vertex_count_ = 4;
    vertices_[0] = {c1_lo, lower(1)};
    vertices_[1] = {c1_hi, lower(1)};
    vertices_[2] = {c1_hi, upper(1)};
    vertices_[3] = {c1_lo, upper(1)};
    tangent_omega_ = std::sqrt(omega_lo_ * omega_hi_);
    // zeta (w + c_1 / w) <= c_2  <=>  (zeta / w) c_1 - c_2 <= -zeta w
    add_half_plane(zeta_min / tangent_omega_, -1.0, -zeta_min * tangent_omega_);
    clip(count_ - 1);
    double area = 0.0;
    centroid_.setZero();
    for (int k = 0; k < vertex_count_; ++k) {
      const Eigen::Vector2d& a = vertices_[k];
      const Eigen::Vector2d& b = vertices_[(k + 1) % vertex_count_];
      area += 0.5 * (a(0) * b(1) - b(0) * a(1));
      centroid_ += a;
    }
    if (vertex_count_ < 3 || !(area > 0.0)) {
      throw std::invalid_argument(name + ".zeta_min = " + format_value(zeta_min) +
                                  " leaves no surface in c_min/c_max/c_bound and [omega_min, omega_max]: it needs "
                                  "c_max[1] > zeta_min (w_t + omega_lo^2 / w_t) = " +
                                  format_value(zeta_min * (tangent_omega_ + omega_lo_ * omega_lo_ / tangent_omega_)) +
                                  ", got " + format_value(upper(1)));
    }
    centroid_ /= vertex_count_;
  }

  /// Every half-plane holds at c, within `tolerance` (units of c_2).
  [[nodiscard]] bool contains(const Eigen::Vector2d& c, double tolerance = 0.0) const {
    if (!c.allFinite()) return false;
    for (int k = 0; k < count_; ++k) {
      if (normals_[k].dot(c) > offsets_[k] + tolerance * normals_[k].norm()) return false;
    }
    return true;
  }

  /// The nearest point of the set in the metric diag(1 / gamma); x itself when inside.
  [[nodiscard]] Eigen::Vector2d retract(const Eigen::Vector2d& x) const {
    if (contains(x)) return x;
    if (!x.allFinite()) return centroid_;
    const Eigen::Vector2d z = x.cwiseProduct(metric_);
    Eigen::Vector2d best = centroid_;
    double best_distance = std::numeric_limits<double>::infinity();
    for (int k = 0; k < vertex_count_; ++k) {
      const Eigen::Vector2d a = vertices_[k].cwiseProduct(metric_);
      const Eigen::Vector2d d = vertices_[(k + 1) % vertex_count_].cwiseProduct(metric_) - a;
      const double length2 = d.squaredNorm();
      const double t = length2 > 0.0 ? std::clamp((z - a).dot(d) / length2, 0.0, 1.0) : 0.0;
      const Eigen::Vector2d candidate = a + t * d;
      const double distance = (z - candidate).squaredNorm();
      if (distance < best_distance) {
        best_distance = distance;
        best = candidate.cwiseQuotient(metric_);
      }
    }
    const Eigen::Vector2d inside = best + 1.0e-9 * (centroid_ - best);
    return contains(inside) ? inside : centroid_;
  }

  /// zeta and omega of p^2 + c_2 p + c_1.
  [[nodiscard]] static double damping(const Eigen::Vector2d& c) { return c(1) / (2.0 * std::sqrt(c(0))); }
  [[nodiscard]] static double natural_frequency(const Eigen::Vector2d& c) { return std::sqrt(c(0)); }

  [[nodiscard]] double zeta_min() const { return zeta_min_; }
  /// The frequency range actually enforced (omega bounds ∩ the c_1 box), rad/s.
  [[nodiscard]] double omega_lo() const { return omega_lo_; }
  [[nodiscard]] double omega_hi() const { return omega_hi_; }
  /// w_t, where the tangent touches the curve (rad/s).
  [[nodiscard]] double tangent_omega() const { return tangent_omega_; }
  /// The damping the set demands at natural frequency omega (>= zeta_min).
  [[nodiscard]] double least_damping(double omega) const {
    const double rho = omega / tangent_omega_;
    return zeta_min_ * (rho + 1.0 / rho) / 2.0;
  }
  [[nodiscard]] int vertex_count() const { return vertex_count_; }
  [[nodiscard]] const Eigen::Vector2d& vertex(int k) const { return vertices_[k]; }
  [[nodiscard]] const Eigen::Vector2d& centroid() const { return centroid_; }

 private:
  void add_half_plane(double a1, double a2, double b) {
    normals_[count_] = {a1, a2};
    offsets_[count_] = b;
    ++count_;
  }

  // Sutherland-Hodgman against half-plane k (construction only).
  void clip(int k) {
    std::array<Eigen::Vector2d, kMaxVertices + 1> out;
    int n = 0;
    const auto value = [&](const Eigen::Vector2d& p) { return normals_[k].dot(p) - offsets_[k]; };
    for (int i = 0; i < vertex_count_; ++i) {
      const Eigen::Vector2d& p = vertices_[i];
      const Eigen::Vector2d& q = vertices_[(i + 1) % vertex_count_];
      const double vp = value(p), vq = value(q);
      if (vp <= 0.0) out[n++] = p;
      if ((vp < 0.0 && vq > 0.0) || (vp > 0.0 && vq < 0.0)) out[n++] = p + (vp / (vp - vq)) * (q - p);
      if (n > kMaxVertices) break;  // cannot happen for a convex polygon; guards the array
    }
    vertex_count_ = std::min(n, kMaxVertices);
    for (int i = 0; i < vertex_count_; ++i) vertices_[i] = out[i];
  }

  double zeta_min_ = 0.0;
  double omega_lo_ = 0.0;
  double omega_hi_ = 0.0;
  double tangent_omega_ = 0.0;
  Eigen::Vector2d metric_ = Eigen::Vector2d::Ones();
  std::array<Eigen::Vector2d, kMaxHalfPlanes> normals_{};
  std::array<double, kMaxHalfPlanes> offsets_{};
  int count_ = 0;
  std::array<Eigen::Vector2d, kMaxVertices> vertices_{};
  int vertex_count_ = 0;
  Eigen::Vector2d centroid_ = Eigen::Vector2d::Zero();
};

}  // namespace amsmc
