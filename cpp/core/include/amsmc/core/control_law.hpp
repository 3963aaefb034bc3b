#pragma once
// The common shape of every law in the SMC family (eqs. 5-9 and 16):
//     U = g^-1(x) [ -f(x) + y_d^(n) - sum_i c_i e^(i) - U_dis ]
// where only the robust term U_dis differs between laws. g > 0 on both
// branches, so sign(U) is the sign of the bracket: compute it first, then
// divide by the g of that branch. The command is then
// saturated to [-u_max, u_max].
//
// Laws allocate nothing and throw nothing in compute(); a degenerate g or a
// non-finite result is reported in ControlOutput::status, and the loop decides
// what to do (fault, safe command).

#include <cmath>
#include <limits>

#include <Eigen/Core>

#include <stdexcept>
#include <string>

#include "amsmc/core/control_affine_model.hpp"
#include "amsmc/core/hurwitz.hpp"
#include "amsmc/core/require.hpp"
#include "amsmc/core/sliding_surface.hpp"

namespace amsmc {

/// y_d^(i), i = 0..N: the reference and its first N derivatives.
template <int N>
using Reference = Eigen::Matrix<double, N + 1, 1>;

enum class ControlStatus : int {
  kOk = 0,
  kDegenerateGain = 1,  ///< |g| below the configured minimum (Assumption 2 violated)
  kNonFinite = 2,       ///< a non-finite input or result
};

struct ControlOutput {
  double u = 0.0;              ///< command after saturation
  double u_unsaturated = 0.0;  ///< command before saturation
  double s = 0.0;              ///< sliding variable S
  double s_dot = std::numeric_limits<double>::quiet_NaN();  ///< filtered S' where the law has one
  double g = 0.0;              ///< g on the chosen branch
  bool saturated = false;
  ControlStatus status = ControlStatus::kOk;
};

/// Settings every law shares.
struct CommonLawParameters {
  double u_max = 10.0;         ///< saturation of U (V for the pneumatic rig), > 0
  double g_min = 1.0e-9;       ///< |g| below this is degenerate, > 0
};

template <int N>
class ControlLaw {
 public:
  using Slopes = typename SlidingSurface<N>::Slopes;
  using Errors = typename SlidingSurface<N>::Errors;

  virtual ~ControlLaw() = default;

  /// Back to the initial internal state (integrators, estimates, filters).
  virtual void reset() = 0;

  /// A live gain change: takes the parameters of `prepared`, a law of the same kind
  /// built (and so checked) from the new parameters elsewhere, and keeps this law's
  /// state (estimates, integrators, filters). False, and nothing changed, when
  /// `prepared` is another kind of law. Allocates and throws nothing.
  virtual bool retune(const ControlLaw& prepared) noexcept = 0;

  /// The other way round: the state of `other`, a law of the same kind, with this law's
  /// parameters kept (a run restarted with new gains from another run's state). False,
  /// and nothing changed, when `other` is another kind of law.
  virtual bool copy_state(const ControlLaw& other) noexcept = 0;

  /// One control step; dt is the measured time since the previous step (s).
  [[nodiscard]] virtual ControlOutput compute(const AffineTerms<N>& terms, const Reference<N>& reference,
                                              double dt) = 0;

  [[nodiscard]] virtual const char* name() const = 0;
  /// The surface slopes in use (c, or c_hat for the moving surface).
  [[nodiscard]] virtual Slopes surface_slopes() const = 0;
  /// The adaptive PD gains [k_p, k_d]; NaN for laws that have none.
  [[nodiscard]] virtual Eigen::Vector2d adaptive_gains() const {
    return Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  }
  /// Whether the loop may change this law's model online: the inertia estimator's mass
  /// and the oscillation backoff's bound on it. The paper's law runs on the identified
  /// model as it stands (false).
  [[nodiscard]] virtual bool takes_model_estimates() const noexcept { return true; }

  /// e^(i) = y^(i) - y_d^(i), i = 0..N-1 (eq. 2).
  [[nodiscard]] static Errors tracking_errors(const AffineTerms<N>& terms, const Reference<N>& reference) {
    return terms.output - reference.template head<N>();
  }
};

/// `law` as a `Law`, or null when it is another kind of law (no allocation, no throw):
/// what only one law has (AMSMC's disturbance estimate) is reached through its own class.
template <class Law, int N>
const Law* as_law(const ControlLaw<N>& law) noexcept {
  return dynamic_cast<const Law*>(&law);
}

/// U from the bracket of eq. 9 / 16, with branch choice and saturation.
/// `equivalent_part` is -f + y_d^(n) - sum c_i e^(i); `robust_term` is U_dis.
inline ControlOutput invert_affine(double equivalent_part, double robust_term, double g_positive,
                                   double g_negative, const CommonLawParameters& common, ControlOutput out) {
  const double bracket = equivalent_part - robust_term;
  const double g = bracket < 0.0 ? g_negative : g_positive;
  out.g = g;
  if (!std::isfinite(bracket) || !std::isfinite(g)) {
    out.status = ControlStatus::kNonFinite;
    out.u = out.u_unsaturated = 0.0;
    return out;
  }
  if (std::abs(g) < common.g_min) {
    out.status = ControlStatus::kDegenerateGain;
    out.u = out.u_unsaturated = 0.0;
    return out;
  }
  out.u_unsaturated = bracket / g;
  out.saturated = std::abs(out.u_unsaturated) > common.u_max;
  out.u = out.saturated ? std::copysign(common.u_max, out.u_unsaturated) : out.u_unsaturated;
  out.status = ControlStatus::kOk;
  return out;
}

inline void validate_common(const CommonLawParameters& common) {
  require_positive("u_max", common.u_max);
  require_positive("g_min", common.g_min);
}

template <int N>
void validate_fixed_surface(const typename SlidingSurface<N>::Slopes& c) {
  require_each("c", c, require_finite);
  if (!surface_is_hurwitz(c)) {
    throw std::invalid_argument("c must make h(p) = p^(n-1) + c_{n-1} p^(n-2) + ... + c_1 Hurwitz, got " +
                                format_value(c));
  }
}

}  // namespace amsmc
