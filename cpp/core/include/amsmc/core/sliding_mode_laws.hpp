#pragma once
// The baselines: classic SMC (eq. 9 / 44), boundary-layer SMC, and the
// super-twisting algorithm on S (a second-order sliding mode).
//
//   classic:         U_dis = eta sign(S)                                  (eq. 8)
//   boundary layer:  U_dis = eta sat(S / phi)
//   super-twisting:  U_dis = lambda |S|^(1/2) sign(S) + w,  w' = alpha sign(S)
//
// All share U = g^-1 [-f + y_d^(n) - sum c_i e^(i) - U_dis] with a fixed,
// Hurwitz surface. With |d| <= D and eta > D, V = S^2/2 obeys
// V' <= -(eta - D)|S| (eq. 12). Units: S in units of y^(n-1); eta, lambda^2
// and alpha in units of y^(n) (m/s^3 for the pneumatic rig); phi in units of S.
// Constructors throw std::invalid_argument naming the parameter and its value.

#include <algorithm>
#include <cmath>
#include <string>

#include "amsmc/core/control_law.hpp"

namespace amsmc {

inline double sign_of(double x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : 0.0); }

/// One step of a law on the fixed surface c: S, the equivalent part, then U
/// with the robust term robust(S).
template <int N, typename Robust>
ControlOutput fixed_surface_step(const typename SlidingSurface<N>::Slopes& c, const CommonLawParameters& common,
                                 const AffineTerms<N>& terms, const Reference<N>& reference, Robust robust) {
  const auto e = ControlLaw<N>::tracking_errors(terms, reference);
  ControlOutput out;
  out.s = SlidingSurface<N>::value(c, e);
  const double equivalent = -terms.f + reference(N) - SlidingSurface<N>::slope_term(c, e);
  return invert_affine(equivalent, robust(out.s), terms.g_positive, terms.g_negative, common, out);
}

template <int N>
struct ClassicSmcParameters {
  typename SlidingSurface<N>::Slopes c;  ///< c_1..c_{n-1}, Hurwitz
  double eta = 50.0;                     ///< switching gain, > 0
  CommonLawParameters common;
};

template <int N>
class ClassicSmc final : public ControlLaw<N> {
 public:
  using typename ControlLaw<N>::Slopes;

  explicit ClassicSmc(const ClassicSmcParameters<N>& p) : p_(p) {
    validate_fixed_surface<N>(p.c);
    require_positive("eta", p.eta);
    validate_common(p.common);
  }

  void reset() override {}
  bool retune(const ControlLaw<N>& prepared) noexcept override {
    const auto* law = as_law<ClassicSmc>(prepared);
    if (law != nullptr) p_ = law->p_;
    return law != nullptr;
  }
  bool copy_state(const ControlLaw<N>& other) noexcept override { return as_law<ClassicSmc>(other) != nullptr; }

  [[nodiscard]] ControlOutput compute(const AffineTerms<N>& terms, const Reference<N>& reference,
                                      double /*dt*/) override {
    return fixed_surface_step<N>(p_.c, p_.common, terms, reference, [this](double s) { return p_.eta * sign_of(s); });
  }

  [[nodiscard]] const char* name() const override { return "smc"; }
  [[nodiscard]] Slopes surface_slopes() const override { return p_.c; }

 private:
  ClassicSmcParameters<N> p_;
};

template <int N>
struct BoundaryLayerSmcParameters {
  ClassicSmcParameters<N> smc;
  double boundary_width = 0.1;  ///< phi, > 0, in units of S
};

template <int N>
class BoundaryLayerSmc final : public ControlLaw<N> {
 public:
  using typename ControlLaw<N>::Slopes;

  explicit BoundaryLayerSmc(const BoundaryLayerSmcParameters<N>& p) : p_(p) {
    validate_fixed_surface<N>(p.smc.c);
    require_positive("eta", p.smc.eta);
    require_positive("boundary_width", p.boundary_width);
    validate_common(p.smc.common);
  }

  void reset() override {}
  bool retune(const ControlLaw<N>& prepared) noexcept override {
    const auto* law = as_law<BoundaryLayerSmc>(prepared);
    if (law != nullptr) p_ = law->p_;
    return law != nullptr;
  }
  bool copy_state(const ControlLaw<N>& other) noexcept override {
    return as_law<BoundaryLayerSmc>(other) != nullptr;  // no state
  }

  [[nodiscard]] ControlOutput compute(const AffineTerms<N>& terms, const Reference<N>& reference,
                                      double /*dt*/) override {
    return fixed_surface_step<N>(p_.smc.c, p_.smc.common, terms, reference, [this](double s) {
      return p_.smc.eta * std::clamp(s / p_.boundary_width, -1.0, 1.0);
    });
  }

  [[nodiscard]] const char* name() const override { return "smc-boundary"; }
  [[nodiscard]] Slopes surface_slopes() const override { return p_.smc.c; }

 private:
  BoundaryLayerSmcParameters<N> p_;
};

template <int N>
struct SuperTwistingParameters {
  typename SlidingSurface<N>::Slopes c;
  double lambda = 10.0;  ///< gain on |S|^(1/2), > 0
  double alpha = 100.0;  ///< gain of the integral term, > 0
  CommonLawParameters common;
};

template <int N>
class SuperTwistingSmc final : public ControlLaw<N> {
 public:
  using typename ControlLaw<N>::Slopes;

  explicit SuperTwistingSmc(const SuperTwistingParameters<N>& p) : p_(p) {
    validate_fixed_surface<N>(p.c);
    require_positive("lambda", p.lambda);
    require_positive("alpha", p.alpha);
    validate_common(p.common);
  }

  void reset() override { w_ = 0.0; }
  /// The integral term w keeps its value: the new alpha integrates from it.
  bool retune(const ControlLaw<N>& prepared) noexcept override {
    const auto* law = as_law<SuperTwistingSmc>(prepared);
    if (law != nullptr) p_ = law->p_;
    return law != nullptr;
  }
  bool copy_state(const ControlLaw<N>& other) noexcept override {
    const auto* law = as_law<SuperTwistingSmc>(other);
    if (law != nullptr) w_ = law->w_;
    return law != nullptr;
  }

  [[nodiscard]] ControlOutput compute(const AffineTerms<N>& terms, const Reference<N>& reference,
                                      double dt) override {
    const ControlOutput out = fixed_surface_step<N>(p_.c, p_.common, terms, reference, [this](double s) {
      return p_.lambda * std::sqrt(std::abs(s)) * sign_of(s) + w_;
    });
    // Anti-windup: no integration while the output is saturated, and never on
    // a non-finite sample.
    if (out.status == ControlStatus::kOk && !out.saturated && dt > 0.0) w_ += p_.alpha * sign_of(out.s) * dt;
    return out;
  }

  [[nodiscard]] const char* name() const override { return "super-twisting"; }
  [[nodiscard]] Slopes surface_slopes() const override { return p_.c; }
  [[nodiscard]] double integral_term() const { return w_; }

 private:
  SuperTwistingParameters<N> p_;
  double w_ = 0.0;
};

}  // namespace amsmc
