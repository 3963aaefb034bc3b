// The inertia estimator on a carriage whose force and motion are known in
// closed form: y = A1 sin(w1 t) + A2 sin(w2 t), F = M a + b v + F_c tanh(v/v_c) + d,
// so the true mass is the reference. Sensors late by whole samples, noise,
// rest and slow motion are added one at a time.
#include <gtest/gtest.h>

#include <cmath>
#include <deque>
#include <random>

#include "amsmc/core/inertia_estimator.hpp"

namespace amsmc {
namespace {

constexpr double kModelMass = 17.0;
constexpr double kDt = 1e-3;

struct Carriage {
  double mass_kg = 11.0;
  double viscous = 80.0;
  double coulomb = 40.0;
  double load = 15.0;
  double a1 = 0.10, w1 = 2.0 * M_PI * 0.8;  // m, rad/s: peak a 2.5 m/s^2, v 0.5 m/s
  double a2 = 0.02, w2 = 2.0 * M_PI * 2.3;

  struct Sample {
    double y, v, force;
  };
  [[nodiscard]] Sample at(double t) const {
    const double y = a1 * std::sin(w1 * t) + a2 * std::sin(w2 * t);
    const double v = a1 * w1 * std::cos(w1 * t) + a2 * w2 * std::cos(w2 * t);
    const double a = -a1 * w1 * w1 * std::sin(w1 * t) - a2 * w2 * w2 * std::sin(w2 * t);
    return {y, v, mass_kg * a + viscous * v + coulomb * std::tanh(v / 1e-3) + load};
  }
};

struct Options {
  int delay_samples = 0;
  double position_noise_m = 0.0;
  double force_noise_n = 0.0;
  double seconds = 20.0;
};

InertiaEstimator run(const Carriage& c, const Options& o, InertiaEstimatorParameters p = {}) {
  p.enabled = true;
  InertiaEstimator est(p, kModelMass, 100.0);
  std::mt19937 rng(7);
  std::normal_distribution<double> unit(0.0, 1.0);
  std::deque<Carriage::Sample> late;
  for (int k = 0; k < static_cast<int>(o.seconds / kDt); ++k) {
    Carriage::Sample s = c.at(k * kDt);
    s.y += o.position_noise_m * unit(rng);
    s.force += o.force_noise_n * unit(rng);
    late.push_back(s);
    if (static_cast<int>(late.size()) <= o.delay_samples) continue;
    const Carriage::Sample r = late.front();  // every channel o.delay_samples late
    late.pop_front();
    est.update(r.force, r.y, r.v, kDt);
  }
  return est;
}

TEST(InertiaEstimator, RecoversTheMassOfAKnownCarriage) {
  const Carriage c;
  const InertiaEstimator est = run(c, {});
  // The regression has the carriage's form except sgn(v) for tanh(v / 1 mm/s) and
  // G's discretisation (a as a second difference of G y at 1 kHz, G at 15 Hz):
  // 1 % covers both with room.
  EXPECT_NEAR(est.mass_estimate_kg(), c.mass_kg, 0.01 * c.mass_kg);
  EXPECT_NEAR(est.parameters()(2), c.coulomb, 0.05 * c.coulomb) << "Coulomb";
  EXPECT_NEAR(est.ratio(), c.mass_kg / kModelMass, 0.01);
}

TEST(InertiaEstimator, SensorDelayDoesNotBiasIt) {
  // The reason it exists: the S-gradient estimate of the last session was biased
  // by a 3-sample delay; here every channel late by 3 (or 10) samples shifts both
  // sides of the regression alike.
  const Carriage c;
  const double on_time = run(c, {}).mass_estimate_kg();
  for (int delay : {3, 10}) {
    Options o;
    o.delay_samples = delay;
    EXPECT_NEAR(run(c, o).mass_estimate_kg(), on_time, 1e-3 * c.mass_kg) << delay << " samples late";
  }
}

TEST(InertiaEstimator, SensorNoiseCostsLittle) {
  // The reference rig's noise (5 um position, 300 Pa on 5e-3 m^2 ~ 1.5 N) times 3,
  // the campaigns' worst: the two-stage G keeps the second difference's noise
  // small and the force noise averages over the 20 s memory. Within 3 %.
  const Carriage c;
  Options o;
  o.position_noise_m = 15e-6;
  o.force_noise_n = 4.5;
  const InertiaEstimator est = run(c, o);
  EXPECT_NEAR(est.mass_estimate_kg(), c.mass_kg, 0.03 * c.mass_kg);
  EXPECT_LT(est.mass_std_kg(), 0.05 * kModelMass) << "it says it is sure enough to be applied";
}

TEST(InertiaEstimator, TheRatioIsClampedSoAHeavyRigKeepsTheModelAndAVeryLightOneTheFloor) {
  Carriage heavy;
  heavy.mass_kg = 60.0;
  EXPECT_NEAR(run(heavy, {}).mass_estimate_kg(), 60.0, 0.6);
  EXPECT_DOUBLE_EQ(run(heavy, {}).ratio(), 1.0) << "ratio_max = 1: never heavier than the model";
  Carriage feather;
  feather.mass_kg = 3.0;
  feather.coulomb = 5.0;
  EXPECT_NEAR(run(feather, {}).ratio(), 0.4, 1e-9) << "ratio_min";
}

TEST(InertiaEstimator, AtRestOrInASlowMoveNothingIsLearnedAndTheRatioStays) {
  Carriage rest;
  rest.a1 = rest.a2 = 0.0;
  Options o;
  o.position_noise_m = 15e-6;
  o.force_noise_n = 4.5;
  o.seconds = 60.0;
  InertiaEstimatorParameters p;
  p.ratio_initial = 0.8;
  const InertiaEstimator at_rest = run(rest, o, p);
  EXPECT_EQ(at_rest.updates(), 0) << "noise alone never passes the acceleration gate";
  EXPECT_EQ(at_rest.ratio(), 0.8);
  Carriage slow;  // 0.05 m at 0.3 Hz: peak a 0.18 m/s^2, below the 0.5 m/s^2 gate
  slow.a1 = 0.05;
  slow.w1 = 2.0 * M_PI * 0.3;
  slow.a2 = 0.0;
  const InertiaEstimator crawling = run(slow, {}, p);
  EXPECT_EQ(crawling.updates(), 0);
  EXPECT_EQ(crawling.ratio(), 0.8);
}

TEST(InertiaEstimator, AFewExcitedSamplesAreNotEnoughToMoveTheRatio) {
  // One short burst: more than min_updates samples, but the estimate's standard
  // deviation is still above 5 % of the model's mass, so the loop keeps the prior.
  InertiaEstimatorParameters p;
  p.enabled = true;
  InertiaEstimator est(p, kModelMass, 100.0);
  const Carriage c;
  for (int k = 0; k < 1000; ++k) {  // at rest: the filters settle
    est.update(c.load, 0.0, 0.0, kDt);
  }
  for (int k = 0; k < 120; ++k) {  // 120 ms of a 4 m/s^2 push
    const double t = k * kDt;
    const double a = 4.0, v = a * t, y = 0.5 * a * t * t;
    est.update(c.mass_kg * a + c.viscous * v + c.coulomb + c.load + 30.0 * std::sin(700.0 * t), y, v, kDt);
  }
  ASSERT_GE(est.updates(), p.min_updates);
  EXPECT_GT(est.mass_std_kg(), p.max_relative_std * kModelMass);
  EXPECT_EQ(est.ratio(), 1.0);
}

TEST(InertiaEstimator, NonFiniteInputsAreSkipped) {
  InertiaEstimatorParameters p;
  p.enabled = true;
  InertiaEstimator est(p, kModelMass, 100.0);
  const double nan = std::nan("");
  EXPECT_EQ(est.update(nan, 0.0, 0.0, kDt), 1.0);
  EXPECT_EQ(est.update(0.0, std::numeric_limits<double>::infinity(), 0.0, kDt), 1.0);
  EXPECT_EQ(est.update(0.0, 0.0, 0.0, 0.0), 1.0) << "dt = 0";
  EXPECT_TRUE(std::isfinite(est.mass_estimate_kg()));
}

TEST(InertiaEstimator, BadParametersAreRefusedNamingTheParameter) {
  InertiaEstimatorParameters p;
  p.ratio_initial = 1.5;  // above ratio_max = 1
  try {
    InertiaEstimator est(p, kModelMass, 100.0);
    FAIL() << "accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("ratio_initial must be in [ratio_min, ratio_max] = [0.4, 1], got 1.5"),
              std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace amsmc
