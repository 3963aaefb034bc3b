// The degree-7 Hermite interpolation: knot values, C3 continuity, exactness on
// polynomials of degree <= 7, holds outside the knots, and validation.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "amsmc/core/septic_hermite_trajectory.hpp"

namespace amsmc {
namespace {

// A random polynomial of degree `degree` and its derivatives, evaluated directly.
struct Poly {
  std::vector<double> a;  // ascending
  double derivative(int m, double t) const {
    double sum = 0.0;
    for (std::size_t k = m; k < a.size(); ++k) {
      double f = 1.0;
      for (int j = 0; j < m; ++j) f *= static_cast<double>(k - j);
      sum += a[k] * f * std::pow(t, static_cast<double>(k - m));
    }
    return sum;
  }
  TrajectoryKnot knot(double t) const {
    return {t, derivative(0, t), derivative(1, t), derivative(2, t), derivative(3, t)};
  }
};

std::vector<TrajectoryKnot> random_knots(std::mt19937& rng, int count) {
  std::uniform_real_distribution<double> dt(0.05, 0.8), value(-1.0, 1.0);
  std::vector<TrajectoryKnot> knots;
  double t = value(rng);
  for (int i = 0; i < count; ++i) {
    knots.push_back({t, 0.1 * value(rng), value(rng), 5.0 * value(rng), 50.0 * value(rng)});
    t += dt(rng);
  }
  return knots;
}

TEST(SepticHermite, ReproducesTheKnotValuesAndDerivatives) {
  std::mt19937 rng(1);
  const auto knots = random_knots(rng, 12);
  SepticHermiteTrajectory tr;
  ASSERT_TRUE(tr.assign(knots.data(), static_cast<int>(knots.size())).ok());
  for (std::size_t i = 0; i < knots.size(); ++i) {
    const auto r = tr.evaluate(knots[i].t_s);
    // Relative 1e-9: a 4x4 solve and powers of h ~ 0.1 lose a few digits on jerk.
    EXPECT_NEAR(r(0), knots[i].y_m, 1e-12) << i;
    EXPECT_NEAR(r(1), knots[i].v_m_s, 1e-10) << i;
    EXPECT_NEAR(r(2), knots[i].a_m_s2, 1e-8) << i;
    EXPECT_NEAR(r(3), knots[i].j_m_s3, 1e-6) << i;
  }
}

TEST(SepticHermite, IsC3AtTheKnots) {
  std::mt19937 rng(2);
  const auto knots = random_knots(rng, 10);
  SepticHermiteTrajectory tr;
  ASSERT_TRUE(tr.assign(knots.data(), static_cast<int>(knots.size())).ok());
  // Left and right limits of y..y''' agree; the 4th derivative may jump.
  // At eps from the knot each side differs from the knot value by at most
  // |y^(m+1)| eps (to first order), so the two differ by at most
  // (|left^(m+1)| + |right^(m+1)|) eps, plus 1e-9 relative for rounding.
  const double eps = 1e-8;
  for (std::size_t i = 1; i + 1 < knots.size(); ++i) {
    const auto left = tr.evaluate(knots[i].t_s - eps);
    const auto right = tr.evaluate(knots[i].t_s + eps);
    for (int m = 0; m < 4; ++m) {
      const double bound = 1.01 * eps * (std::abs(left(m + 1)) + std::abs(right(m + 1))) +
                           1e-9 * std::max(1.0, std::abs(left(m)));
      EXPECT_NEAR(left(m), right(m), bound) << "knot " << i << " derivative " << m;
    }
  }
  // The test can fail: the snap does jump at the knots of random jerks.
  double largest_snap_jump = 0.0;
  for (std::size_t i = 1; i + 1 < knots.size(); ++i) {
    largest_snap_jump = std::max(largest_snap_jump, std::abs(tr.evaluate(knots[i].t_s - eps)(4) -
                                                             tr.evaluate(knots[i].t_s + eps)(4)));
  }
  EXPECT_GT(largest_snap_jump, 1.0);
}

class SepticHermiteExactness : public ::testing::TestWithParam<int> {};

TEST_P(SepticHermiteExactness, ReproducesAnyPolynomialUpToDegreeSeven) {
  const int degree = GetParam();
  std::mt19937 rng(100 + degree);
  std::uniform_real_distribution<double> coef(-1.0, 1.0);
  Poly poly;
  for (int k = 0; k <= degree; ++k) poly.a.push_back(coef(rng));
  const std::vector<double> times = {-0.7, -0.2, 0.1, 0.6, 1.3};
  std::vector<TrajectoryKnot> knots;
  for (double t : times) knots.push_back(poly.knot(t));
  SepticHermiteTrajectory tr;
  ASSERT_TRUE(tr.assign(knots.data(), static_cast<int>(knots.size())).ok());
  for (double t = -0.7; t <= 1.3; t += 0.01) {
    const auto r = tr.evaluate(t);
    // Values are O(1): 1e-11 absolute is rounding in the 4x4 solve and Horner.
    for (int m = 0; m < 5; ++m) {
      EXPECT_NEAR(r(m), poly.derivative(m, t), 1e-9 * std::pow(10.0, m)) << "degree " << degree << " m " << m;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Degrees, SepticHermiteExactness, ::testing::Range(0, 8));

TEST(SepticHermite, DoesNotReproduceDegreeEightSoTheTestAboveCanFail) {
  Poly poly{{0, 0, 0, 0, 0, 0, 0, 0, 1.0}};  // t^8
  std::vector<TrajectoryKnot> knots = {poly.knot(0.0), poly.knot(1.0)};
  SepticHermiteTrajectory tr;
  ASSERT_TRUE(tr.assign(knots.data(), 2).ok());
  EXPECT_GT(std::abs(tr.evaluate(0.5)(0) - std::pow(0.5, 8)), 1e-4);
}

TEST(SepticHermite, HoldsTheEndPointsOutsideTheKnots) {
  const std::vector<TrajectoryKnot> knots = {{1.0, 0.0, 0, 0, 0}, {2.5, 0.125, 0, 0, 0}};
  SepticHermiteTrajectory tr;
  ASSERT_TRUE(tr.assign(knots.data(), 2).ok());
  EXPECT_EQ(tr.evaluate(0.0), (SepticHermiteTrajectory::Sample() << 0.0, 0, 0, 0, 0).finished());
  EXPECT_EQ(tr.evaluate(10.0), (SepticHermiteTrajectory::Sample() << 0.125, 0, 0, 0, 0).finished());
  // Point-to-point: the midpoint of a rest-to-rest septic is half way, by symmetry.
  EXPECT_NEAR(tr.evaluate(1.75)(0), 0.0625, 1e-15);
  // Peak velocity of the septic smoothstep: 35/16 * distance / duration.
  EXPECT_NEAR(tr.evaluate(1.75)(1), 35.0 / 16.0 * 0.125 / 1.5, 1e-12);
}

TEST(SepticHermite, EvaluatesCorrectlyWhenTimeJumpsBackwards) {
  std::mt19937 rng(3);
  const auto knots = random_knots(rng, 20);
  SepticHermiteTrajectory tr, fresh;
  ASSERT_TRUE(tr.assign(knots.data(), 20).ok());
  const double late = knots[15].t_s + 0.01, early = knots[2].t_s + 0.01;
  (void)tr.evaluate(late);  // moves the cursor forward
  ASSERT_TRUE(fresh.assign(knots.data(), 20).ok());
  EXPECT_EQ(tr.evaluate(early), fresh.evaluate(early));
}

TEST(SepticHermiteValidation, RefusesStructurallyBadKnotsAndKeepsTheOldTrajectory) {
  SepticHermiteTrajectory tr;
  const std::vector<TrajectoryKnot> good = {{0.0, 0.0, 0, 0, 0}, {1.0, 0.1, 0, 0, 0}};
  ASSERT_TRUE(tr.assign(good.data(), 2).ok());

  std::vector<TrajectoryKnot> bad = {{0.0, 0.0, 0, 0, 0}, {0.0, 0.1, 0, 0, 0}};
  KnotCheck check = tr.assign(bad.data(), 2);
  EXPECT_EQ(check.error, KnotError::kTimesNotIncreasing);
  EXPECT_EQ(check.index, 1);
  EXPECT_EQ(check.describe(), "knot 1: t = 0 s does not increase (previous t = 0 s)");
  EXPECT_NEAR(tr.evaluate(1.0)(0), 0.1, 1e-15);  // the old trajectory is still active

  bad = {{0.0, std::nan(""), 0, 0, 0}};
  EXPECT_EQ(tr.assign(bad.data(), 1).error, KnotError::kNonFinite);
  EXPECT_EQ(tr.assign(bad.data(), 0).error, KnotError::kTooFew);
  std::vector<TrajectoryKnot> many(SepticHermiteTrajectory::kMaxKnots + 1);
  for (std::size_t i = 0; i < many.size(); ++i) many[i].t_s = static_cast<double>(i);
  check = tr.assign(many.data(), static_cast<int>(many.size()));
  EXPECT_EQ(check.error, KnotError::kTooMany);
  EXPECT_EQ(check.describe(), "trajectory has 257 knots, more than the bound of 256");
}

TEST(SepticHermiteValidation, ChecksTheInterpolantAgainstTheLimits) {
  TrajectoryLimits limits;
  limits.position_min_m = -0.24;
  limits.position_max_m = 0.24;
  limits.velocity_max_m_s = 1.0;
  limits.acceleration_max_m_s2 = 10.0;
  limits.start_tolerance_m = 0.005;
  SepticHermiteTrajectory tr;

  // 0 -> 0.125 m in 1.5 s: peak v 0.18 m/s, peak a ~0.47 m/s^2: fine.
  std::vector<TrajectoryKnot> move = {{0.0, 0.0, 0, 0, 0}, {1.5, 0.125, 0, 0, 0}};
  ASSERT_TRUE(tr.assign(move.data(), 2).ok());
  EXPECT_TRUE(tr.check_limits(limits, 0.001).ok());
  EXPECT_EQ(tr.check_limits(limits, 0.01).error, KnotError::kFirstKnotFarFromStart);

  // Both knots inside the stroke, but a large end velocity makes the
  // interpolant overshoot beyond it between them.
  std::vector<TrajectoryKnot> overshoot = {{0.0, 0.2, 0, 0, 0}, {0.5, 0.23, -2.0, 0, 0}};
  limits.velocity_max_m_s = 10.0;
  limits.acceleration_max_m_s2 = 1e3;
  ASSERT_TRUE(tr.assign(overshoot.data(), 2).ok());
  KnotCheck check = tr.check_limits(limits);
  EXPECT_EQ(check.error, KnotError::kPositionOutOfStroke) << check.describe();

  limits.velocity_max_m_s = 0.1;
  limits.acceleration_max_m_s2 = 10.0;
  ASSERT_TRUE(tr.assign(move.data(), 2).ok());
  check = tr.check_limits(limits);
  EXPECT_EQ(check.error, KnotError::kVelocityTooHigh);
  // The first sample over the limit is reported: above it, below the peak.
  EXPECT_GT(check.value, 0.1);
  EXPECT_LE(check.value, 35.0 / 16.0 * 0.125 / 1.5 + 1e-12);
  limits.velocity_max_m_s = 1.0;
  limits.acceleration_max_m_s2 = 0.1;
  EXPECT_EQ(tr.check_limits(limits).error, KnotError::kAccelerationTooHigh);
}

TEST(SepticHermiteValidation, RefusesFiniteKnotsWhoseInterpolantOverflows) {
  // Hostile but finite knots: their interpolant overflows to inf or to NaN. A NaN
  // passes every comparison with a limit, so it is refused on its own.
  TrajectoryLimits limits;
  limits.position_min_m = -0.24;
  limits.position_max_m = 0.24;
  SepticHermiteTrajectory tr;
  int non_finite = 0;
  for (const double big : {1e308, -1e308, 1.7e308}) {
    for (int field = 0; field < 3; ++field) {  // v, a, j at the first knot, their opposite at the second
      std::vector<TrajectoryKnot> knots = {{0.0, 0.0, 0, 0, 0}, {1.0, 0.0, 0, 0, 0}};
      double* first[] = {&knots[0].v_m_s, &knots[0].a_m_s2, &knots[0].j_m_s3};
      double* second[] = {&knots[1].v_m_s, &knots[1].a_m_s2, &knots[1].j_m_s3};
      *first[field] = big;
      *second[field] = -big;
      ASSERT_TRUE(tr.assign(knots.data(), 2).ok());
      const KnotCheck check = tr.check_limits(limits);
      EXPECT_FALSE(check.ok()) << big << " in field " << field;
      non_finite += check.error == KnotError::kInterpolantNonFinite;
    }
  }
  EXPECT_GT(non_finite, 0) << "some of them overflow to NaN: the check that catches them can fail";
}

}  // namespace
}  // namespace amsmc
