#pragma once
// The generic plant of the paper, eq. 1:  y^(n) = f(x) + g(x) U + d(t).
//
// A model maps its state x to the output derivatives y, y', ..., y^(n-1) and
// to f and g. g may depend on the sign of U (the electropneumatic model picks
// its psi branch by sgn u), so a model reports g for both signs; laws compute
// the sign of U first (g > 0 on both branches) and then divide by the matching
// g. Models are plain, allocation-free and clock-free.

#include <Eigen/Core>

namespace amsmc {

/// What a control law needs from the model at one instant.
template <int N>
struct AffineTerms {
  static_assert(N >= 1, "relative degree must be at least 1");
  Eigen::Matrix<double, N, 1> output;  ///< y^(i), i = 0..N-1 (units m/s^i for a position output)
  double f = 0.0;                      ///< f(x): units of y^(N)
  double g_positive = 0.0;             ///< g(x) when U > 0: units of y^(N) per unit of U
  double g_negative = 0.0;             ///< g(x) when U < 0

  /// g on the branch that U's sign selects (U == 0 takes the positive branch).
  [[nodiscard]] double g_for(double u) const { return u < 0.0 ? g_negative : g_positive; }
};

/// A control-affine SISO plant of relative degree N with an NX-dimensional state.
template <int N, int NX>
class ControlAffineModel {
 public:
  static constexpr int kOrder = N;
  static constexpr int kStateSize = NX;
  using State = Eigen::Matrix<double, NX, 1>;

  virtual ~ControlAffineModel() = default;

  /// f, g and the output derivatives at state x.
  [[nodiscard]] virtual AffineTerms<N> evaluate(const State& x) const = 0;

  /// dx/dt of the model itself under input u, for offline simulation and tests.
  [[nodiscard]] virtual State state_derivative(const State& x, double u) const = 0;
};

}  // namespace amsmc
