#pragma once
// A fixed-degree polynomial in a scaled variable: p(x) = sum_k a_k (x / scale)^k.
// The scale keeps degree-5 fits in pressure well conditioned (x in Pa, scale 1e5).

#include <string>

#include <Eigen/Core>

#include "amsmc/core/require.hpp"

namespace amsmc {

template <int Degree>
class ScaledPolynomial {
 public:
  using Coefficients = Eigen::Matrix<double, Degree + 1, 1>;

  ScaledPolynomial() : coefficients_(Coefficients::Zero()), scale_(1.0) {}

  /// coefficients in ascending powers of x / scale. Throws std::invalid_argument
  /// naming `name` if a coefficient is not finite or the scale is not positive.
  ScaledPolynomial(const Coefficients& coefficients, double scale, const std::string& name = "polynomial")
      : coefficients_(coefficients), scale_(scale) {
    require_each(name, coefficients_, require_finite);
    require_positive(name + " scale", scale_);
  }

  /// Horner evaluation.
  [[nodiscard]] double operator()(double x) const {
    const double z = x / scale_;
    double value = coefficients_(Degree);
    for (int k = Degree - 1; k >= 0; --k) value = value * z + coefficients_(k);
    return value;
  }

  [[nodiscard]] const Coefficients& coefficients() const { return coefficients_; }
  [[nodiscard]] double scale() const { return scale_; }

 private:
  Coefficients coefficients_;
  double scale_;
};

}  // namespace amsmc
