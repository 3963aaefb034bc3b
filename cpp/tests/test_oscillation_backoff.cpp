// OscillationBackoff: the leaky count of rail-to-rail reversals against its
// closed form, the moves it must leave alone, the factor's fall and floor,
// and the refusals. ControlLoop's use of it is in test_control_loop.cpp.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "amsmc/core/oscillation_backoff.hpp"
#include "refused.hpp"

namespace amsmc {
namespace {

constexpr double kDt = 0.001;

OscillationBackoffParameters enabled() {
  OscillationBackoffParameters p;
  p.enabled = true;
  return p;
}

// A command at the rails, +u_max for `half` steps, then -u_max for `half`, ...:
// the step at which the first detection comes, or -1 within `steps`.
long first_detection(OscillationBackoff& b, int half, long steps) {
  for (long k = 0; k < steps; ++k) {
    const double u = (k / half) % 2 == 0 ? 15.0 : -15.0;
    if (b.update(true, u, kDt)) return k;
  }
  return -1;
}

TEST(OscillationBackoff, ALimitCycleAtTheRailsIsDetectedWhenTheLeakyCountReachesItsThreshold) {
  // Reversals every h = half dt apart, each decayed by r = exp(-h / memory) before
  // the next: after k of them the count is (1 - r^k) / (1 - r). The detection is
  // the sample of the first k at which that reaches `reversals`, k >= 1 at step
  // k half (the first reversal is at sample `half`).
  // The count tends to 1 / (1 - r), above 6 for h < 91 ms.
  for (const int half : {25, 40, 80}) {
    OscillationBackoff b(enabled());
    const double r = std::exp(-half * kDt / b.parameters().memory_s);
    ASSERT_GT(1.0 / (1.0 - r), b.parameters().reversals);
    int k = 1;
    while ((1.0 - std::pow(r, k)) / (1.0 - r) < b.parameters().reversals) ++k;
    EXPECT_EQ(first_detection(b, half, 100000), long(k) * half) << "half period " << half << " samples";
    EXPECT_DOUBLE_EQ(b.factor(), 0.8);
    EXPECT_EQ(b.count(), 0.0) << "a detection empties the count";
  }
}

TEST(OscillationBackoff, ASlowOscillationNeverReachesTheCount) {
  // Reversals h apart: the count saw-tooths up to 1 / (1 - r), r = exp(-h / memory),
  // which is below 6 for h >= 91 ms: at 100 ms apart 5.52 (a 5 Hz cycle at the
  // rails is left alone too), at 500 ms 1.58. 120 s end h - 1 samples after the
  // last reversal, so the count is then 1 / (1 - r) times exp(-(h - 1) dt / memory).
  for (const int half : {100, 500}) {
    OscillationBackoff b(enabled());
    const double memory = b.parameters().memory_s;
    EXPECT_EQ(first_detection(b, half, 120000), -1) << "half period " << half << " samples";
    EXPECT_DOUBLE_EQ(b.factor(), 1.0);
    const double peak = 1.0 / (1.0 - std::exp(-half * kDt / memory));
    EXPECT_NEAR(b.count(), peak * std::exp(-(half - 1) * kDt / memory), 1e-9);
  }
}

TEST(OscillationBackoff, MovesThatSaturateAcceleratingAndBrakingAreLeftAlone) {
  // Every second: 80 ms at +rail, 80 ms at -rail, then unsaturated at +-9 V
  // (inside the rails: not counted however it swings), for 60 s.
  OscillationBackoff b(enabled());
  long detections = 0;
  for (long k = 0; k < 60000; ++k) {
    const long phase = k % 1000;
    bool saturated = phase < 160;
    double u = phase < 80 ? 12.0 : -12.0;
    if (!saturated) u = (k / 20) % 2 == 0 ? 9.0 : -9.0;
    detections += b.update(saturated, u, kDt) ? 1 : 0;
  }
  EXPECT_EQ(detections, 0);
  EXPECT_DOUBLE_EQ(b.factor(), 1.0);
  EXPECT_LT(b.count(), 1.0 / (1.0 - std::exp(-2.0)) + 1e-9) << "one reversal a second, decayed by e^-2";
}

TEST(OscillationBackoff, TheFactorFallsByItsStepPerDetectionAndStopsAtTheFloor) {
  auto p = enabled();
  p.step = 0.7;
  p.floor = 0.3;
  OscillationBackoff b(p);
  // 0.7^3 = 0.343 > 0.3 > 0.7^4: three lowerings at the step, then one to the floor, then none.
  const double expected[] = {0.7, 0.49, 0.343, 0.3, 0.3, 0.3};
  int lowered = 0;
  for (int d = 0; d < 6; ++d) {
    const long before = b.detections();
    bool this_lowered = false;
    for (long k = 0; k < 10000 && b.detections() == before; ++k) {
      this_lowered = b.update(true, (k / 30) % 2 == 0 ? 11.0 : -11.0, kDt);
    }
    ASSERT_EQ(b.detections(), before + 1) << "detection " << d;
    EXPECT_NEAR(b.factor(), expected[d], 1e-12) << "detection " << d;
    lowered += this_lowered ? 1 : 0;
  }
  EXPECT_EQ(lowered, 4) << "a detection at the floor does not report a lowering";
  b.reset();
  EXPECT_DOUBLE_EQ(b.factor(), 1.0);
  EXPECT_EQ(b.detections(), 0);
}

TEST(OscillationBackoff, NanZeroAndBadStepsNameNoRailAndCountNothing) {
  OscillationBackoff b(enabled());
  for (long k = 0; k < 5000; ++k) {
    const double u = (k / 30) % 2 == 0 ? 11.0 : -11.0;
    EXPECT_FALSE(b.update(true, k % 2 == 0 ? std::nan("") : 0.0, kDt));
    EXPECT_FALSE(b.update(true, u, 0.0));
    EXPECT_FALSE(b.update(true, u, std::nan("")));
    EXPECT_FALSE(b.update(false, u, kDt));
  }
  EXPECT_EQ(b.count(), 0.0);
  EXPECT_EQ(b.detections(), 0);
}

// The same rail-to-rail square wave, with the loop's dead time given each step by
// `dead_time(k)`: the step of the first detection, or -1.
template <class DeadTime>
long first_detection_with(OscillationBackoff& b, int half, long steps, DeadTime dead_time) {
  for (long k = 0; k < steps; ++k) {
    b.on_dead_time(dead_time(k));
    if (b.update(true, (k / half) % 2 == 0 ? 15.0 : -15.0, kDt)) return k;
  }
  return -1;
}

TEST(OscillationBackoff, NothingIsCountedBeforeTheDeadTimeIsApplied) {
  // Half period 25 samples: alone, the first detection is at sample 175 (7 reversals,
  // the first test). With no dead time applied until sample 1000, none before it,
  // and then the same count from the first reversal after it: sample 1175.
  OscillationBackoff b(enabled());
  EXPECT_EQ(first_detection_with(b, 25, 1000, [](long) { return 0.0; }), -1);
  EXPECT_EQ(b.count(), 0.0);
  OscillationBackoff c(enabled());
  EXPECT_EQ(first_detection_with(c, 25, 5000, [](long k) { return k < 1000 ? 0.0 : 0.008; }), 1175);
}

TEST(OscillationBackoff, ADeadTimeStillRisingEmptiesTheCountAndACreepDoesNot) {
  // The dead time steps from 8 to 8.4 ms (5 %) at sample 150, one reversal before the
  // detection of 175: the count starts again there, with the reversal at 150 itself
  // as its first, so the 7th (sample 150 + 6 x 25 = 300) detects.
  OscillationBackoff b(enabled());
  EXPECT_EQ(first_detection_with(b, 25, 5000, [](long k) { return k < 150 ? 0.008 : 0.0084; }), 300);
  // A creep of 1.5 % over the same samples is not a rising dead time: 175, as alone.
  OscillationBackoff c(enabled());
  EXPECT_EQ(first_detection_with(c, 25, 5000, [](long k) { return 0.008 * (1.0 + 0.015 * static_cast<double>(std::min(k, 1000L)) / 1000.0); }),
            175);
  // Nor is a fall: a falling dead time leaves the count as it is.
  OscillationBackoff d(enabled());
  EXPECT_EQ(first_detection_with(d, 25, 5000, [](long k) { return 0.008 - 1e-6 * static_cast<double>(k); }), 175);
}

TEST(OscillationBackoff, BadParametersAreRefusedNamingTheParameter) {
  auto refused = [](auto edit, const std::string& name) {
    auto p = enabled();
    edit(p);
    testing::expect_construction_refused<OscillationBackoff>(p, name);
  };
  refused([](auto& p) { p.reversals = 1.0; }, "reversals must be");
  refused([](auto& p) { p.reversals = std::nan(""); }, "reversals must be");
  refused([](auto& p) { p.memory_s = 0.0; }, "memory_s must be");
  refused([](auto& p) { p.step = 1.0; }, "step must be");
  refused([](auto& p) { p.step = 0.0; }, "step must be");
  refused([](auto& p) { p.floor = 0.0; }, "floor must be");
  refused([](auto& p) { p.floor = 1.5; }, "floor must be");
}

}  // namespace
}  // namespace amsmc
