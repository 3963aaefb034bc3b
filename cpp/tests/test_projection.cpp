// The projection never lets an estimate leave its set, even under adversarial
// inputs: huge, tiny, alternating and non-finite regressors and steps.
#include <gtest/gtest.h>

#include <random>

#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/projection.hpp"

namespace amsmc {
namespace {

TEST(ProjectBallRate, RemovesOnlyTheOutwardRadialComponentOnTheBoundary) {
  const Eigen::Vector2d on_boundary(3.0, 4.0);  // ||x|| = 5
  const Eigen::Vector2d outward(1.0, 1.0);
  const Eigen::Vector2d projected = project_ball_rate<2>(on_boundary, outward, 5.0);
  EXPECT_NEAR(projected.dot(on_boundary), 0.0, 1e-12);  // tangent: eq. 30
  EXPECT_NEAR((outward - projected).norm(), outward.dot(on_boundary) / 5.0, 1e-12);
  const Eigen::Vector2d inward(-1.0, -1.0);
  EXPECT_EQ(project_ball_rate<2>(on_boundary, inward, 5.0), inward);  // eq. 28, first case
  EXPECT_EQ(project_ball_rate<2>(Eigen::Vector2d(1.0, 1.0), outward, 5.0), outward);  // inside
}

TEST(RetractIntoBoxAndBall, AlwaysReturnsAPointOfTheIntersection) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> wide(-1e6, 1e6);
  const Eigen::Vector2d lower(1.0, 0.0), upper(100.0, 50.0);
  const double radius = 60.0;
  for (int i = 0; i < 100000; ++i) {
    const Eigen::Vector2d x(wide(rng), wide(rng));
    const Eigen::Vector2d r = retract_into_box_and_ball<2>(x, lower, upper, radius);
    ASSERT_TRUE((r.array() >= lower.array()).all() && (r.array() <= upper.array()).all()) << r.transpose();
    ASSERT_LE(r.norm(), radius) << r.transpose();
  }
  // Inside both: untouched.
  EXPECT_EQ(retract_into_box_and_ball<2>(Eigen::Vector2d(10.0, 10.0), lower, upper, radius),
            Eigen::Vector2d(10.0, 10.0));
  // Non-finite: back to the lower corner, never NaN.
  const Eigen::Vector2d nan_in(std::nan(""), 3.0);
  EXPECT_TRUE(retract_into_box_and_ball<2>(nan_in, lower, upper, radius).allFinite());
}

TEST(AdaptiveMovingSmcProjection, EstimatesStayInTheirSetsUnderAdversarialAdaptation) {
  AdaptiveMovingSmcParameters<3> p;
  p.c_initial << 1600.0, 80.0;
  p.gamma_c << 1e6, 1e4;  // absurdly fast adaptation
  p.c_min << 400.0, 20.0;
  p.c_max << 6400.0, 160.0;
  p.c_bound << 5000.0, 500.0;  // the ball is tighter than the box for c_1
  p.theta_initial << 100.0, 0.1;
  p.gamma_theta << 1e6, 1e6;
  p.theta_min << 0.0, 0.0;
  p.theta_max << 2000.0, 0.5;
  p.theta_bound = 1500.0;  // tighter than the box corner
  AdaptiveMovingSmc<3> law(p);

  std::mt19937 rng(42);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::uniform_int_distribution<int> kind(0, 9);
  for (int k = 0; k < 200000; ++k) {
    const double scale = std::pow(10.0, 6.0 * unit(rng));  // 1e-6 .. 1e6
    double s = scale * unit(rng);
    Eigen::Vector3d e(scale * unit(rng), scale * unit(rng), scale * unit(rng));
    Eigen::Vector2d psi(s, scale * unit(rng));
    double dt = std::abs(unit(rng)) * 0.1;
    switch (kind(rng)) {
      case 0: s = std::nan(""); break;
      case 1: e(1) = std::numeric_limits<double>::infinity(); break;
      case 2: psi(1) = -std::numeric_limits<double>::infinity(); break;
      case 3: dt = 10.0; break;  // a long stall between samples
      default: break;
    }
    law.adapt(s, e, psi, dt);
    const Eigen::Vector2d c = law.surface_slopes();
    const Eigen::Vector2d th = law.adaptive_gains();
    ASSERT_TRUE(c.allFinite() && th.allFinite()) << "step " << k;
    ASSERT_GE(c(0), 400.0);
    ASSERT_LE(c(0), 5000.0);  // min(c_max, M_c)
    ASSERT_GE(c(1), 20.0);
    ASSERT_LE(c(1), 160.0);
    ASSERT_GE(th(0), 0.0);
    ASSERT_LE(th(0), 2000.0);
    ASSERT_GE(th(1), 0.0);
    ASSERT_LE(th(1), 0.5);
    ASSERT_LE(th.norm(), 1500.0) << "step " << k;
  }
}

}  // namespace
}  // namespace amsmc
