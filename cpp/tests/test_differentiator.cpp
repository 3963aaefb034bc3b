// The filtered differentiator against its analytic responses.
#include <gtest/gtest.h>

#include <cmath>
#include <complex>

#include "amsmc/core/filtered_differentiator.hpp"

namespace amsmc {
namespace {

TEST(FilteredDifferentiator, RecoversTheSlopeOfARampAfterTheTransient) {
  for (int order : {1, 2}) {
    FilteredDifferentiator d(0.002, order);
    double out = 0.0;
    for (int k = 0; k < 200; ++k) out = d.update(0.3 * k * 1e-3 + 0.01, 1e-3);
    // After 100 tau the transient is e^-100 of the slope: exact to rounding.
    EXPECT_NEAR(out, 0.3, 1e-9) << "order " << order;
  }
}

TEST(FilteredDifferentiator, MatchesTheDiscreteTransferFunctionOnASine) {
  // Backward Euler maps s to (1 - z^-1)/T, so the steady-state gain at w is
  // |D(e^{jwT})| with D(z) = ((1 - z^-1)/T) / (tau (1 - z^-1)/T + 1).
  const double tau = 0.003, T = 1e-3, w = 2.0 * M_PI * 20.0;
  FilteredDifferentiator d(tau, 1);
  double peak = 0.0;
  for (int k = 0; k < 4000; ++k) {
    const double out = d.update(std::sin(w * k * T), T);
    if (k > 2000) peak = std::max(peak, std::abs(out));
  }
  const std::complex<double> zinv = std::exp(std::complex<double>(0.0, -w * T));
  const std::complex<double> s = (1.0 - zinv) / T;
  const double gain = std::abs(s / (tau * s + 1.0));
  // The peak is sampled at 1 kHz on a 20 Hz sine: within 1 - cos(pi/50) ~ 0.2 %.
  EXPECT_NEAR(peak, gain, 0.003 * gain);
}

TEST(FilteredDifferentiator, FirstSampleAndRepeatedSamplesAreSafe) {
  FilteredDifferentiator d(0.002, 2);
  EXPECT_EQ(d.update(5.0, 1e-3), 0.0);  // no data yet: no derivative
  const double after = d.update(5.001, 1e-3);
  EXPECT_EQ(d.update(7.0, 0.0), after);  // dt = 0: unchanged, no division
  d.reset();
  EXPECT_EQ(d.update(1.0, 1e-3), 0.0);
}

TEST(FilteredDifferentiator, RefusesABadTimeConstantOrOrder) {
  EXPECT_THROW(FilteredDifferentiator(0.0, 1), std::invalid_argument);
  EXPECT_THROW(FilteredDifferentiator(0.001, 3), std::invalid_argument);
}

}  // namespace
}  // namespace amsmc
