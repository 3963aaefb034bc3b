// The disturbance observer against closed forms: a plant y'' = a_m + d whose
// position is known exactly (a_m a known sinusoid, d a step or a sinusoid), so
// the observer's d_hat is checked against d itself, and against the transfer
// d_hat / d = w^3 / (s + w)^3 of its error dynamics. Then AMSMC with it: at
// rest against a force the model does not know, S sees e'' = 0.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <complex>
#include <limits>
#include <stdexcept>
#include <string>

#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/disturbance_observer.hpp"
#include "fixed_amsmc.hpp"

namespace amsmc {
namespace {

constexpr double kDt = 1e-3;
constexpr double kPi = 3.14159265358979323846;

/// y(t) of y'' = A sin(W t) + d(t), y(0) = y0, y'(0) = 0, in closed form, for a
/// constant d (d_omega = 0) or d = D sin(d_omega t).
struct ExactPlant {
  double y0 = 0.05, a_amp = 3.0, a_omega = 2.0 * kPi * 0.5;
  double d = -2.0, d_omega = 0.0;
  [[nodiscard]] double a_model(double t) const { return a_amp * std::sin(a_omega * t); }
  [[nodiscard]] double disturbance(double t) const { return d_omega > 0.0 ? d * std::sin(d_omega * t) : d; }
  [[nodiscard]] double position(double t) const {
    // int_0^t int_0^s sin(W r) dr ds = t / W - sin(W t) / W^2
    const double from_a = a_amp * (t / a_omega - std::sin(a_omega * t) / (a_omega * a_omega));
    const double from_d = d_omega > 0.0 ? d * (t / d_omega - std::sin(d_omega * t) / (d_omega * d_omega))
                                        : 0.5 * d * t * t;
    return y0 + from_a + from_d;
  }
};

TEST(DisturbanceObserver, FindsAConstantDisturbanceWithNoSteadyStateError) {
  // The error dynamics (s + w)^3 decay as t^2 exp(-w t); after 20 / w they are
  // below 1e-5 of the step, and the forward-Euler discretisation of a constant
  // acceleration leaves no bias (a constant offset of v_hat absorbs it).
  for (const double w : {20.0, 60.0, 150.0}) {
    const ExactPlant plant;
    DisturbanceObserver observer(w, 50.0, "test");
    double d_hat = 0.0;
    const int steps = static_cast<int>(20.0 / w / kDt) + 2000;
    for (int k = 0; k <= steps; ++k) {
      const double t = k * kDt;
      d_hat = observer.update(plant.position(t), 0.0, plant.a_model(t), kDt);
    }
    // The known input a_m varies (3 m/s^2 at 0.5 Hz): its Euler mismatch is O(dt^2 a_m'),
    // which the observer turns into a d_hat error of order dt a_m' ~ 1e-2 at most.
    EXPECT_NEAR(d_hat, plant.d, 2e-2) << "w = " << w;
  }
}

/// The observer's own discrete transfer from the position samples y_k to d_hat_k
/// (forward Euler: state [x_hat, v_hat, d_hat], A = I + dt F, input dt l), at z.
std::complex<double> position_to_estimate(double w, std::complex<double> z) {
  Eigen::Matrix3d f;
  f << -3.0 * w, 1.0, 0.0, -3.0 * w * w, 0.0, 1.0, -w * w * w, 0.0, 0.0;
  const Eigen::Matrix3cd a = (Eigen::Matrix3d::Identity() + kDt * f).cast<std::complex<double>>();
  const Eigen::Vector3cd l = (kDt * Eigen::Vector3d(3.0 * w, 3.0 * w * w, w * w * w)).cast<std::complex<double>>();
  const Eigen::Vector3cd x = (z * Eigen::Matrix3cd::Identity() - a).partialPivLu().solve(l);
  return x(2);
}

TEST(DisturbanceObserver, FollowsASinusoidThroughItsThirdOrderTransfer) {
  // d = D sin(W t), a_m = 0: y = D (t / W - sin(W t) / W^2). The ramp leaves no d_hat
  // (the observer is of type 3), so d_hat = H(e^{j W dt}) (-D / W^2) sin(W t), H the
  // observer's discrete transfer from y (times z: update() returns the state
  // after the step that used y_k). The design's continuous w^3 / (s + w)^3 is
  // 2^(-3/2) at -135 deg for W = w; forward Euler at w dt = 0.04 moves it by ~3 %.
  const double w = 40.0;
  ExactPlant plant;
  plant.a_amp = 0.0;
  plant.a_omega = 1.0;
  plant.d = 1.5;
  plant.d_omega = w;
  DisturbanceObserver observer(w, 50.0, "test");
  double sin_sum = 0.0, cos_sum = 0.0;
  const int settle = static_cast<int>(2.0 / kDt), n = 10000;  // 10 s: 63.66 cycles
  for (int k = 0; k < settle + n; ++k) {
    const double t = k * kDt;
    const double d_hat = observer.update(plant.position(t), plant.d * (1.0 - std::cos(w * t)) / w, 0.0, kDt);
    if (k >= settle) {
      sin_sum += d_hat * std::sin(w * t);
      cos_sum += d_hat * std::cos(w * t);
    }
  }
  const std::complex<double> measured(2.0 * sin_sum / n, 2.0 * cos_sum / n);  // d_hat = Re(.) sin + Im(.) cos
  // update() returns the state after the step that took y_k: z H(z).
  const std::complex<double> z = std::polar(1.0, w * kDt);
  const std::complex<double> expected = -plant.d / (w * w) * z * position_to_estimate(w, z);
  // The projection over a non-integer number of cycles leaks ~1/(2 pi 63.66) of the
  // amplitude into the other component: 0.5 % of |expected| covers it.
  EXPECT_NEAR(std::abs(measured - expected), 0.0, 5e-3 * std::abs(expected))
      << "measured " << measured << ", expected " << expected;
  EXPECT_NEAR(std::abs(expected) / plant.d, std::pow(2.0, -1.5), 0.05 * std::pow(2.0, -1.5));
  EXPECT_NEAR(std::arg(expected) * 180.0 / kPi, -135.0, 5.0);
}

TEST(DisturbanceObserver, StaysWithinItsLimitAndIgnoresBadInput) {
  ExactPlant plant;
  plant.d = 10.0;
  DisturbanceObserver observer(60.0, 4.0, "test");
  double d_hat = 0.0;
  for (int k = 0; k <= 3000; ++k) {
    const double t = k * kDt;
    d_hat = observer.update(plant.position(t), 0.0, plant.a_model(t), kDt);
    ASSERT_LE(std::abs(d_hat), 4.0);
  }
  EXPECT_EQ(d_hat, 4.0);
  EXPECT_EQ(observer.update(std::nan(""), 0.0, 0.0, kDt), 4.0);
  EXPECT_EQ(observer.update(0.0, 0.0, std::numeric_limits<double>::infinity(), kDt), 4.0);
  EXPECT_EQ(observer.update(0.0, 0.0, 0.0, 0.0), 4.0);
  observer.reset();
  EXPECT_EQ(observer.estimate(), 0.0);
  EXPECT_EQ(observer.update(0.3, 0.5, 1.0, kDt), 0.0) << "moving, the first sample after a reset starts at 0";
}

TEST(DisturbanceObserver, StartsAtRestFromTheForceTheModelSees) {
  // At rest the rig's acceleration is 0, so d = -a_m from the first sample on, within
  // the limit; and it stays there (r = 0 with x_hat = y, v_hat = 0: a fixed point).
  DisturbanceObserver observer(80.0, 4.0, "test");
  EXPECT_EQ(observer.update(0.1, 0.0, 2.35, kDt), -2.35);
  for (int k = 0; k < 100; ++k) ASSERT_NEAR(observer.update(0.1, 0.0, 2.35, kDt), -2.35, 1e-12);
  observer.reset();
  EXPECT_EQ(observer.update(0.1, 0.002, 2.35, kDt), -2.35) << "a velocity estimate's noise is still rest";
  observer.reset();
  EXPECT_EQ(observer.update(0.1, 0.0, 9.0, kDt), -4.0) << "clamped to the limit";
  observer.reset();
  EXPECT_EQ(observer.update(0.1, 0.02, 2.35, kDt), 0.0) << "0.02 m/s is not at rest";
}

TEST(DisturbanceObserver, RefusesABadBandwidthOrLimitByName) {
  for (const double w : {0.0, -5.0, 501.0, std::nan("")}) {
    try {
      DisturbanceObserver observer(w, 4.0, "amsmc.disturbance_observer");
      FAIL() << "w = " << w << " must be refused";
    } catch (const std::invalid_argument& error) {
      EXPECT_NE(std::string(error.what()).find("amsmc.disturbance_observer_rad_s"), std::string::npos)
          << error.what();
    }
  }
  try {
    DisturbanceObserver observer(60.0, 0.0, "amsmc.disturbance_observer");
    FAIL() << "a zero limit must be refused";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find("amsmc.disturbance_observer_limit must be > 0"), std::string::npos)
        << error.what();
  }
}

AdaptiveMovingSmcParameters<3> fixed_amsmc(double observer_rad_s) {
  AdaptiveMovingSmcParameters<3> p = testing::fixed_amsmc_parameters();
  p.disturbance_observer_rad_s = observer_rad_s;
  p.disturbance_observer_limit = 20.0;
  return p;
}

TEST(AdaptiveMovingSmcObserver, AtRestAgainstAnUnknownForceSSeesNoAcceleration) {
  // The carriage held 1 mm from its reference while the pressures say a = 2.35 m/s^2
  // (40 N of friction on 17 kg): without the observer S = c_1 e + a_m; with it,
  // a_m + d_hat = 0 from the first step (the observer starts at rest from d = -a_m)
  // and S = c_1 e, so U acts on the error the friction holds.
  AdaptiveMovingSmc<3> plain(fixed_amsmc(0.0)), observed(fixed_amsmc(60.0));
  AffineTerms<3> terms;
  terms.output << 0.101, 0.0, 2.35;
  terms.f = 0.0;
  terms.g_positive = terms.g_negative = 5.0e3;
  Reference<3> reference;
  reference << 0.1, 0.0, 0.0, 0.0;
  ControlOutput a, b;
  EXPECT_NEAR(observed.compute(terms, reference, kDt).s, 1600.0 * 1e-3, 1e-12) << "from the first step";
  for (int k = 0; k < 2000; ++k) {
    a = plain.compute(terms, reference, kDt);
    b = observed.compute(terms, reference, kDt);
  }
  EXPECT_NEAR(a.s, 1600.0 * 1e-3 + 2.35, 1e-9);
  EXPECT_NEAR(b.s, 1600.0 * 1e-3, 1e-6);
  EXPECT_NEAR(observed.disturbance_estimate(), -2.35, 1e-6);
  EXPECT_TRUE(std::isnan(plain.disturbance_estimate())) << "off: no estimate";
  observed.reset();
  EXPECT_EQ(observed.disturbance_estimate(), 0.0);
}

TEST(AdaptiveMovingSmcObserver, ItsEstimateIsAnObserverOfItsBandwidthOnTheModelsAcceleration) {
  // The law's d_hat is, step for step, that of a DisturbanceObserver of
  // disturbance_observer_rad_s fed the position and the model's acceleration.
  AdaptiveMovingSmc<3> law(fixed_amsmc(150.0));
  DisturbanceObserver alone(150.0, 20.0, "o");
  const ExactPlant plant;
  AffineTerms<3> terms;
  terms.f = 0.0;
  terms.g_positive = terms.g_negative = 5.0e3;
  for (int k = 0; k <= 500; ++k) {
    const double t = k * kDt;
    terms.output << plant.position(t), 0.0, plant.a_model(t);
    (void)law.compute(terms, Reference<3>::Zero(), kDt);
    EXPECT_EQ(law.disturbance_estimate(), alone.update(terms.output(0), 0.0, terms.output(2), kDt)) << k;
  }
}

TEST(AdaptiveMovingSmcObserver, IsRefusedForAModelOfAnotherOrder) {
  AdaptiveMovingSmcParameters<2> p;
  p.c_initial << 10.0;
  p.gamma_c << 0.0;
  p.c_min << 1.0;
  p.c_max << 100.0;
  p.c_bound << 200.0;
  p.disturbance_observer_rad_s = 60.0;
  try {
    AdaptiveMovingSmc<2> law(p);
    FAIL() << "the observer corrects e'' of an n = 3 model only";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find("disturbance_observer_rad_s must be 0 for n = 2"),
              std::string::npos)
        << error.what();
  }
  AdaptiveMovingSmcParameters<3> q = fixed_amsmc(-1.0);
  EXPECT_THROW(AdaptiveMovingSmc<3> law(q), std::invalid_argument);
}

}  // namespace
}  // namespace amsmc
