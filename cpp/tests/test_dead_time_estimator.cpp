// The dead-time estimator on plants whose impulse response is known in closed
// form: z_k = G sum_j h_j w_{k-j} with h a pure delay of D samples, or a delay
// followed by a discrete first-order lag, so the centroid of h is the reference.
// Noise, rest, a dead valve and a change of delay are added one at a time. The
// AMSMC cap that uses the estimate is checked at the end.
#include <gtest/gtest.h>

#include <cmath>
#include <deque>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>

#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/dead_time_estimator.hpp"
#include "fixed_amsmc.hpp"

namespace amsmc {
namespace {

constexpr double kDt = 1e-3;
constexpr int kJ = DeadTimeEstimator::kLags;

/// The plant: w delayed by `delay` samples, then a first-order lag exp(-dt/tau)
/// (tau = 0: none), times `gain`, plus white noise of `noise` (m/s^3).
struct Plant {
  int delay = 3;
  double tau_s = 0.0;
  double gain = 1.0;
  double noise = 0.0;

  /// h_j, j = 1..J, of the plant (the reference the fit is checked against).
  [[nodiscard]] double h(int j) const {
    if (j < delay) return 0.0;
    if (tau_s <= 0.0) return j == delay ? gain : 0.0;
    const double a = std::exp(-kDt / tau_s);
    return gain * (1.0 - a) * std::pow(a, j - delay);
  }
  /// The centroid of h over j = 1..J, s: what the estimator must find.
  [[nodiscard]] double centroid_s() const {
    double mass = 0.0, moment = 0.0;
    for (int j = 1; j <= kJ; ++j) {
      mass += h(j);
      moment += j * h(j);
    }
    return kDt * moment / mass;
  }
};

/// A command with content at every frequency the fit needs: two sines and a
/// random walk, of RMS some hundreds of m/s^3 like the rig's g u, its steps
/// w_k - w_{k-1} of RMS ~100 m/s^3 (on the rig: the answer to noise and moves).
struct Command {
  std::mt19937 rng{11};
  std::normal_distribution<double> unit{0.0, 1.0};
  double walk = 0.0;
  double next(int k) {
    walk = 0.95 * walk + 100.0 * unit(rng);
    return 300.0 * std::sin(2.0 * M_PI * 3.0 * k * kDt) + 150.0 * std::sin(2.0 * M_PI * 17.0 * k * kDt) + walk;
  }
};

/// Runs `seconds` of the plant into `est`; w = 0 throughout when `rest`.
void drive(DeadTimeEstimator& est, const Plant& plant, double seconds, bool rest = false, unsigned seed = 5) {
  Command command;
  std::mt19937 rng(seed);
  std::normal_distribution<double> unit(0.0, 1.0);
  std::deque<double> past(kJ, 0.0);  // past[j - 1] = w_{k-j}: the commands before this step's
  for (int k = 0; k < static_cast<int>(seconds / kDt); ++k) {
    double z = plant.noise * unit(rng);
    for (int j = 1; j <= kJ; ++j) z += plant.h(j) * past[j - 1];
    const double w = rest ? 0.0 : command.next(k);
    est.update(z, w, kDt);
    past.push_front(w);
    past.pop_back();
  }
}

DeadTimeEstimatorParameters enabled() {
  DeadTimeEstimatorParameters p;
  p.enabled = true;
  return p;
}

TEST(DeadTimeEstimator, FindsAPureDelayToTheSample) {
  for (int delay : {1, 2, 4, 8, 12}) {
    DeadTimeEstimator est(enabled());
    drive(est, Plant{delay}, 5.0);
    ASSERT_TRUE(est.trusted()) << delay;
    // Noise-free and exactly in the model class: the least squares solve it but for the
    // prior's pull and the covariance bound, which leave coefficients of ~1e-5 at the
    // other lags; h+ keeps the positive ones. 1 % of a sample and 0.1 % of the gain.
    EXPECT_NEAR(est.estimate_s(), delay * kDt, 1e-5) << delay;
    EXPECT_NEAR(est.gain(), 1.0, 1e-3) << delay;
    EXPECT_NEAR(est.dead_time_s(), delay * kDt, 1e-5) << delay;
  }
}

TEST(DeadTimeEstimator, FindsTheCentroidOfADelayAndASpoolLag) {
  for (const auto& [delay, tau] : {std::pair{1, 0.003}, std::pair{4, 0.005}, std::pair{2, 0.0015}}) {
    const Plant plant{delay, tau, 0.85};
    DeadTimeEstimator est(enabled());
    drive(est, plant, 8.0);
    // The truncated lag is in the model class too: the same tolerances as a pure delay.
    EXPECT_NEAR(est.estimate_s(), plant.centroid_s(), 1e-5) << delay << " " << tau;
    double gain = 0.0;
    for (int j = 1; j <= kJ; ++j) gain += plant.h(j);
    EXPECT_NEAR(est.gain(), gain, 1e-3) << delay << " " << tau;
  }
}

TEST(DeadTimeEstimator, NoiseMovesTheEstimateLittle) {
  // z noise of 50 m/s^3 per sample: the campaign's pressure noise (300 Pa, 0.5-3x),
  // through the 3 ms low-pass, at 1 kHz, over 17 kg, is 30-250. The centroid's own
  // std must be below max_std_s (trusted), and the estimate within three of it, and
  // within half a sample, of the truth.
  const Plant plant{3, 0.004, 1.0, 50.0};
  DeadTimeEstimator est(enabled());
  drive(est, plant, 20.0);
  ASSERT_TRUE(est.trusted()) << est.estimate_std_s();
  EXPECT_NEAR(est.estimate_s(), plant.centroid_s(), 3.0 * est.estimate_std_s());
  EXPECT_NEAR(est.estimate_s(), plant.centroid_s(), 0.5 * kDt);
}

TEST(DeadTimeEstimator, TooMuchNoiseIsNotTrusted) {
  // Twenty times that: the centroid's std exceeds max_std_s (0.5 ms), and the applied
  // dead time stays at initial_s rather than follow a guess.
  const Plant plant{3, 0.004, 1.0, 1000.0};
  DeadTimeEstimator est(enabled());
  drive(est, plant, 5.0);
  EXPECT_GT(est.updates(), 1000);
  EXPECT_GT(est.estimate_std_s(), 5.0e-4);
  EXPECT_FALSE(est.trusted());
  EXPECT_DOUBLE_EQ(est.dead_time_s(), 0.0);
}

TEST(DeadTimeEstimator, ASlowModelErrorDoesNotSmearTheEstimate) {
  // The model's f off by a slow term that follows the command (a valve's phi 15 % off
  // does that through the pressures): z gains 0.2 times a 0.5 s running mean of w.
  // Differencing both sides takes it out; without it h would spread over every lag.
  DeadTimeEstimator est(enabled());
  Command command;
  std::deque<double> past(kJ, 0.0);
  double slow = 0.0;
  const Plant plant{4};
  for (int k = 0; k < 8000; ++k) {
    double z = 0.2 * slow;
    for (int j = 1; j <= kJ; ++j) z += plant.h(j) * past[j - 1];
    const double w = command.next(k);
    slow += (1.0 - std::exp(-kDt / 0.5)) * (w - slow);
    est.update(z, w, kDt);
    past.push_front(w);
    past.pop_back();
  }
  EXPECT_NEAR(est.estimate_s(), 0.004, 0.25 * kDt);
}

TEST(DeadTimeEstimator, AtRestNothingIsLearnt) {
  auto p = enabled();
  p.initial_s = 0.002;
  DeadTimeEstimator est(p);
  drive(est, Plant{5, 0.0, 1.0, 400.0}, 5.0, /*rest=*/true);
  EXPECT_EQ(est.updates(), 0);
  EXPECT_FALSE(est.trusted());
  EXPECT_DOUBLE_EQ(est.dead_time_s(), 0.002);
}

TEST(DeadTimeEstimator, AValveThatDoesNotAnswerIsNotTrusted) {
  // The pressures do not follow the command at all (a valve off, a closed supply):
  // h fits noise, sum h+ stays far below min_gain and the applied value is kept.
  DeadTimeEstimator est(enabled());
  drive(est, Plant{3, 0.0, 0.0, 400.0}, 10.0);
  EXPECT_GT(est.updates(), 1000);
  EXPECT_LT(est.gain(), 0.3);
  EXPECT_FALSE(est.trusted());
  EXPECT_DOUBLE_EQ(est.dead_time_s(), 0.0);
  EXPECT_EQ(est.force_loop_bandwidth(), std::numeric_limits<double>::infinity());
}

TEST(DeadTimeEstimator, FollowsALongerDelayFastAndAShorterOneSlowly) {
  auto p = enabled();
  p.memory_s = 0.5;  // the fit forgets in 0.5 s, so that the applied value's lags are what is seen
  DeadTimeEstimator est(p);
  drive(est, Plant{2}, 3.0);
  ASSERT_NEAR(est.dead_time_s(), 0.002, 1e-4);
  // Longer: the fit forgets at memory_s, the applied value then follows in 50 ms.
  drive(est, Plant{9}, 3.0, false, 6);
  const double after_rise = est.dead_time_s();
  EXPECT_GT(after_rise, 0.008);
  EXPECT_LE(after_rise, 0.009 + 1e-6);
  // Shorter again: after the same 3 s the applied value has come down by less
  // than the rise went up (2 s against 50 ms).
  drive(est, Plant{2}, 3.0, false, 7);
  EXPECT_GT(est.dead_time_s(), 0.002 + 0.5 * (after_rise - 0.002) * std::exp(-3.0 / 2.0));
  EXPECT_LT(est.estimate_s(), after_rise);
}

TEST(DeadTimeEstimator, NonFiniteInputRestartsTheHistory) {
  DeadTimeEstimator est(enabled());
  drive(est, Plant{4}, 2.0);
  const long updates = est.updates();
  const double estimate = est.estimate_s();
  est.update(std::numeric_limits<double>::quiet_NaN(), 10.0, kDt);
  // J samples of history are needed before the next update.
  for (int k = 0; k < kJ; ++k) est.update(0.0, 500.0, kDt);
  EXPECT_EQ(est.updates(), updates);
  EXPECT_NEAR(est.estimate_s(), estimate, 1e-12);
  est.update(0.0, 0.0, -1.0);  // a bad dt is refused the same way
  EXPECT_EQ(est.updates(), updates);
}

TEST(DeadTimeEstimator, BandwidthIsTheProductOverTheDeadTime) {
  auto p = enabled();
  p.bandwidth_product = 1.75;
  DeadTimeEstimator est(p);
  drive(est, Plant{7}, 3.0);
  EXPECT_NEAR(est.dead_time_s(), 0.007, 1e-5);
  EXPECT_DOUBLE_EQ(est.force_loop_bandwidth(), 1.75 / est.dead_time_s());
}

TEST(DeadTimeEstimator, BadParametersAreRefusedByName) {
  auto expect_refused = [](auto mutate, const std::string& key) {
    auto p = enabled();
    mutate(p);
    testing::expect_construction_refused<DeadTimeEstimator>(p, key);
  };
  using P = DeadTimeEstimatorParameters;
  expect_refused([](P& p) { p.memory_s = 0.0; }, "estimator.dead_time_memory_s");
  expect_refused([](P& p) { p.min_excitation = -1.0; }, "estimator.dead_time_min_excitation");
  expect_refused([](P& p) { p.min_gain = 0.0; }, "estimator.dead_time_min_gain");
  expect_refused([](P& p) { p.min_updates = -1; }, "estimator.dead_time_min_updates");
  expect_refused([](P& p) { p.max_std_s = 0.0; }, "estimator.dead_time_max_std_s");
  expect_refused([](P& p) { p.initial_s = std::nan(""); }, "estimator.dead_time_initial_s");
  expect_refused([](P& p) { p.rise_time_constant_s = 0.0; }, "estimator.dead_time_rise_time_constant_s");
  expect_refused([](P& p) { p.fall_time_constant_s = -1.0; }, "estimator.dead_time_fall_time_constant_s");
  expect_refused([](P& p) { p.bandwidth_product = 0.0; }, "estimator.dead_time_bandwidth_product");
}

// --- the cap in AMSMC ---------------------------------------------------------------

AdaptiveMovingSmcParameters<3> amsmc_parameters() { return testing::fixed_amsmc_parameters(); }

/// One step at rest on the reference 0 with the errors (e, e', e''), f = 0 and g = 100.
ControlOutput step_at(AdaptiveMovingSmc<3>& law, double e, double e_dot, double e_ddot) {
  AffineTerms<3> terms;
  terms.output << e, e_dot, e_ddot;
  terms.f = 0.0;
  terms.g_positive = terms.g_negative = 100.0;
  return law.compute(terms, Reference<3>::Zero(), kDt);
}

/// k_p after one step at e = `error_m` (S = c_1 e; 1e-4 m: U = 0.18 V, unsaturated).
double kp_after_step(AdaptiveMovingSmc<3>& law, double error_m = 1e-4) {
  (void)step_at(law, error_m, 0.0, 0.0);
  return law.adaptive_gains()(0);
}

TEST(AmsmcForceLoopCap, KeepsKpAtOrBelowTheBandwidthLessC2) {
  AdaptiveMovingSmc<3> law(amsmc_parameters());
  EXPECT_DOUBLE_EQ(kp_after_step(law), 110.0);  // no cap by default
  law.set_force_loop_bandwidth(150.0);          // w_F = c_2 + k_p <= 150: k_p <= 70
  EXPECT_DOUBLE_EQ(kp_after_step(law), 70.0);
  law.set_force_loop_bandwidth(60.0);           // below c_2: k_p at its floor, not negative
  EXPECT_DOUBLE_EQ(kp_after_step(law), 5.0);
  EXPECT_DOUBLE_EQ(law.theta_hat()(0), 110.0);  // the estimate is kept
  law.set_force_loop_bandwidth(std::numeric_limits<double>::infinity());
  EXPECT_DOUBLE_EQ(kp_after_step(law), 110.0);  // lifting the cap restores it
  law.set_force_loop_bandwidth(150.0);
  law.reset();                                  // the cap is the loop's: reset keeps it
  EXPECT_DOUBLE_EQ(kp_after_step(law), 70.0);
  EXPECT_DOUBLE_EQ(law.force_loop_bandwidth(), 150.0);
}

TEST(AmsmcForceLoopCap, AboveTheCapKpDoesNotWindUp) {
  auto p = amsmc_parameters();
  p.gamma_theta = {1.0e4, 0.0};  // S = 0.16 m/s^2, outside the dead zone: k_hat_p grows 0.26 a step
  AdaptiveMovingSmc<3> free_law(p), capped(p);
  capped.set_force_loop_bandwidth(150.0);
  for (int k = 0; k < 100; ++k) {
    (void)kp_after_step(free_law);
    EXPECT_DOUBLE_EQ(kp_after_step(capped), 70.0);
  }
  EXPECT_GT(free_law.theta_hat()(0), 115.0);         // it would have grown
  EXPECT_DOUBLE_EQ(capped.theta_hat()(0), 110.0);    // above the cap it is held
}


// --- the surface's cap in AMSMC (surface_bandwidth_ratio) ---------------------------

/// S after one step at e = 1e-4 m, e' = 2e-3 m/s, e'' = 0.05 m/s^2 (unsaturated).
double s_after_step(AdaptiveMovingSmc<3>& law) { return step_at(law, 1e-4, 2e-3, 0.05).s; }

TEST(AmsmcSurfaceCap, ScalesTheSurfaceDownInFrequencyAndKeepsItsDamping) {
  auto p = amsmc_parameters();  // c_hat = [1600, 80]: w_S = 40 rad/s, zeta = 1
  p.surface_bandwidth_ratio = 0.2;
  AdaptiveMovingSmc<3> law(p);
  EXPECT_EQ(law.surface_slopes(), p.c_initial);  // no bandwidth from the loop: no cap
  law.set_force_loop_bandwidth(500.0);           // 0.2 * 500 = 100 >= 40: no cap
  EXPECT_DOUBLE_EQ(s_after_step(law), 1600.0 * 1e-4 + 80.0 * 2e-3 + 0.05);
  law.set_force_loop_bandwidth(150.0);           // w_S <= 30: s = 0.75
  const Eigen::Vector2d c = law.surface_slopes();
  EXPECT_DOUBLE_EQ(c(0), 900.0);
  EXPECT_DOUBLE_EQ(c(1), 60.0);
  EXPECT_DOUBLE_EQ(c(1) / (2.0 * std::sqrt(c(0))), 1.0);  // the damping is kept
  EXPECT_DOUBLE_EQ(s_after_step(law), 900.0 * 1e-4 + 60.0 * 2e-3 + 0.05);
  // The force loop's cap then sees the scaled c_2: k_p <= 150 - 60.
  EXPECT_DOUBLE_EQ(law.adaptive_gains()(0), 90.0);
  EXPECT_EQ(law.c_hat(), p.c_initial);           // the estimate is kept
  law.set_force_loop_bandwidth(std::numeric_limits<double>::infinity());
  EXPECT_EQ(law.surface_slopes(), p.c_initial);  // lifting the cap restores it
}

TEST(AmsmcSurfaceCap, NeverGoesBelowTheBox) {
  auto p = amsmc_parameters();  // c_min = [100, 10]: w_S >= 10 rad/s
  p.surface_bandwidth_ratio = 0.2;
  AdaptiveMovingSmc<3> law(p);
  law.set_force_loop_bandwidth(10.0);  // asks w_S <= 2 rad/s
  const Eigen::Vector2d c = law.surface_slopes();
  EXPECT_DOUBLE_EQ(c(0), 100.0);       // s = 1/4 from c_1's floor
  EXPECT_DOUBLE_EQ(c(1), 20.0);
  EXPECT_TRUE((c.array() >= p.c_min.array()).all());
}

TEST(AmsmcSurfaceCap, OffByDefaultAndCappedCHatDoesNotWindUp) {
  auto p = amsmc_parameters();
  p.gamma_c = {1.0e6, 0.0};  // S > 0 with e > 0 and e > dead zone: c_hat_1 would grow
  AdaptiveMovingSmc<3> off(p);
  off.set_force_loop_bandwidth(150.0);
  p.surface_bandwidth_ratio = 0.2;
  AdaptiveMovingSmc<3> capped(p);
  capped.set_force_loop_bandwidth(150.0);
  for (int k = 0; k < 100; ++k) {
    (void)s_after_step(off);
    (void)s_after_step(capped);
  }
  EXPECT_GT(off.c_hat()(0), 1600.0);        // without the option it adapts as before
  EXPECT_EQ(off.surface_slopes(), off.c_hat());
  EXPECT_DOUBLE_EQ(capped.c_hat()(0), 1600.0);  // capped, its w_S is held
  EXPECT_DOUBLE_EQ(capped.surface_slopes()(0), 900.0);
  capped.reset();                           // the bandwidth is the loop's: reset keeps it
  EXPECT_DOUBLE_EQ(capped.surface_slopes()(0), 900.0);
}

TEST(AmsmcSurfaceCap, ABadRatioIsRefusedByName) {
  for (double bad : {-0.1, std::numeric_limits<double>::quiet_NaN()}) {
    auto p = amsmc_parameters();
    p.surface_bandwidth_ratio = bad;
    testing::expect_refused_by_name(p, "amsmc.surface_bandwidth_ratio");
  }
}

}  // namespace
}  // namespace amsmc
