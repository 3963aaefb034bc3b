// The dead-time estimator on plants whose impulse response is known in closed
// form: z_k = G sum_j h_j w_{k-j} with h a pure delay of D samples, or a delay
// followed by a discrete first-order lag, so the centroid of h is the reference.
// Noise, rest, a dead valve and a change of delay are added one at a time.
#include <gtest/gtest.h>

#include <cmath>
#include <deque>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>

#include "amsmc/core/dead_time_estimator.hpp"
#include "refused.hpp"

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

TEST(DeadTimeEstimator, BadParametersAreRefusedByName) {
  auto expect_refused = [](auto mutate, const std::string& name) {
    auto p = enabled();
    mutate(p);
    testing::expect_construction_refused<DeadTimeEstimator>(p, name);
  };
  using P = DeadTimeEstimatorParameters;
  expect_refused([](P& p) { p.memory_s = 0.0; }, "memory_s must be");
  expect_refused([](P& p) { p.min_excitation = -1.0; }, "min_excitation must be");
  expect_refused([](P& p) { p.min_gain = 0.0; }, "min_gain must be");
  expect_refused([](P& p) { p.min_updates = -1; }, "min_updates must be");
  expect_refused([](P& p) { p.max_std_s = 0.0; }, "max_std_s must be");
  expect_refused([](P& p) { p.initial_s = std::nan(""); }, "initial_s must be");
  expect_refused([](P& p) { p.rise_time_constant_s = 0.0; }, "rise_time_constant_s must be");
  expect_refused([](P& p) { p.fall_time_constant_s = -1.0; }, "fall_time_constant_s must be");
}

}  // namespace
}  // namespace amsmc
