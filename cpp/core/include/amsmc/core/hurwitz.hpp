#pragma once
// Stability of the surface polynomial h(p) = p^(n-1) + c_{n-1} p^(n-2) + ... + c_1
// (eq. 3): every root in the open left half-plane.
//
// is_hurwitz uses the Routh array; box_is_hurwitz uses Kharitonov's theorem: a
// box of polynomials (each c_i in [lo_i, hi_i]) is Hurwitz iff its four
// Kharitonov corner polynomials are, which is what keeps a moving surface
// stable wherever the adaptation takes its slopes inside their bounds.
// Construction-time code only: these allocate.

#include <cmath>
#include <vector>

#include <Eigen/Core>

namespace amsmc {

/// `ascending` holds a_0..a_m of a_0 + a_1 p + ... + a_m p^m, with a_m != 0.
inline bool polynomial_is_hurwitz(const std::vector<double>& ascending) {
  const int degree = static_cast<int>(ascending.size()) - 1;
  if (degree < 0 || ascending.back() == 0.0) return false;
  if (degree == 0) return true;
  const double lead_sign = ascending.back() > 0.0 ? 1.0 : -1.0;
  for (double a : ascending) {
    if (!std::isfinite(a) || a * lead_sign <= 0.0) return false;  // necessary condition
  }
  // Routh array rows, highest power first.
  std::vector<double> descending(ascending.rbegin(), ascending.rend());
  std::vector<double> row0, row1;
  for (int i = 0; i <= degree; i += 2) row0.push_back(descending[i]);
  for (int i = 1; i <= degree; i += 2) row1.push_back(descending[i]);
  for (int k = 0; k < degree; ++k) {
    if (row1.empty() || row1[0] * lead_sign <= 0.0) return false;
    std::vector<double> next;
    for (std::size_t j = 0; j + 1 < row0.size(); ++j) {
      const double below = j + 1 < row1.size() ? row1[j + 1] : 0.0;
      next.push_back(row0[j + 1] - row0[0] * below / row1[0]);
    }
    row0 = row1;
    row1 = next;
    if (k == degree - 1) break;
    if (row1.empty()) return false;
  }
  return true;
}

/// h(p) of eq. 3 from c = (c_1, ..., c_{n-1}).
template <typename Derived>
std::vector<double> surface_polynomial(const Eigen::MatrixBase<Derived>& c) {
  std::vector<double> ascending;
  for (Eigen::Index i = 0; i < c.size(); ++i) ascending.push_back(c(i));
  ascending.push_back(1.0);
  return ascending;
}

template <typename Derived>
bool surface_is_hurwitz(const Eigen::MatrixBase<Derived>& c) {
  return polynomial_is_hurwitz(surface_polynomial(c));
}

/// Kharitonov: is every h(p) with c_i in [lower_i, upper_i] Hurwitz?
template <typename D1, typename D2>
bool surface_box_is_hurwitz(const Eigen::MatrixBase<D1>& lower, const Eigen::MatrixBase<D2>& upper) {
  // Patterns over a_0, a_1, ... with period 4: which bound each coefficient takes.
  static constexpr bool kTakesUpper[4][4] = {
      {false, false, true, true}, {true, true, false, false}, {true, false, false, true}, {false, true, true, false}};
  for (const auto& pattern : kTakesUpper) {
    std::vector<double> ascending;
    for (Eigen::Index i = 0; i < lower.size(); ++i) ascending.push_back(pattern[i % 4] ? upper(i) : lower(i));
    ascending.push_back(1.0);
    if (!polynomial_is_hurwitz(ascending)) return false;
  }
  return true;
}

}  // namespace amsmc
