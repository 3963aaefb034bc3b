// The paper's AMSMC (`amsmc-paper`) held to the paper's equations on hand-made
// inputs: eqs. 13-16 for U, eqs. 17-18 for the adaptation, eqs. 28-30 for the
// projection, and the four discrete-time necessities of paper_amsmc.hpp (the
// measured step, the filtered S', the Hurwitz box, the retraction). Every
// expected value is computed here from the equations, not by the class.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "amsmc/core/paper_amsmc.hpp"

namespace amsmc {
namespace {

// Same arithmetic in another order: rounding only, a few ulps of the largest term
// (|c_1 e| and the bracket are about 1e1..1e2 here, their differences 1e-2).
constexpr double kTight = 1e-12;

PaperAmsmcParameters<3> hand_paper() {
  PaperAmsmcParameters<3> p;
  p.c_initial << 1600.0, 80.0;
  p.gamma_c << 2.0e4, 50.0;
  p.c_min << 400.0, 20.0;
  p.c_bound << 1.0e4, 500.0;
  p.theta_initial << 100.0, 0.05;
  p.gamma_k = 500.0;
  p.theta_bound = 2500.0;
  p.s_dot_filter_tau_s = 0.003;
  p.s_dot_filter_order = 1;
  p.common.u_max = 1000.0;
  return p;
}

AffineTerms<3> terms(double y, double v, double a) {
  AffineTerms<3> t;
  t.output << y, v, a;
  t.f = -35.0;
  t.g_positive = 110.0;
  t.g_negative = 90.0;
  return t;
}

const Reference<3> kReference(0.0100, -0.15, 1.2, -3.0);  // y_d, y_d', y_d'', y_d'''

// U of eq. 16 by hand: the bracket, then the g of its sign's branch.
double hand_u(double bracket, const AffineTerms<3>& t) {
  return bracket / (bracket < 0 ? t.g_negative : t.g_positive);
}

TEST(PaperAmsmc, MatchesEquations13To18OverThreeStepsOfMeasuredLength) {
  PaperAmsmc<3> law(hand_paper());
  const double tau = 0.003;
  // Three samples with different errors and different measured steps: the Euler steps
  // and the S' filter must use each step's own dt.
  const AffineTerms<3> samples[3] = {terms(0.0123, -0.2, 1.5), terms(0.0119, -0.17, 1.1), terms(0.0104, -0.16, 1.25)};
  const double steps[3] = {1.0e-3, 1.3e-3, 0.8e-3};
  double c1 = 1600.0, c2 = 80.0, kp = 100.0, kd = 0.05;
  double s_previous = 0.0, s_dot = 0.0;
  for (int k = 0; k < 3; ++k) {
    const AffineTerms<3>& t = samples[k];
    const double dt = steps[k];
    const double e0 = t.output(0) - kReference(0), e1 = t.output(1) - kReference(1), e2 = t.output(2) - kReference(2);
    const double s = c1 * e0 + c2 * e1 + e2;  // eq. 42, with the current c_hat
    // S' by backward Euler of s / (tau s + 1) on the measured step; the first sample seeds it at 0.
    s_dot = k == 0 ? 0.0 : tau / (tau + dt) * s_dot + (s - s_previous) / (tau + dt);
    const double u_pd = kp * s + kd * s_dot;                            // eqs. 14-15
    const double bracket = -(-35.0) + kReference(3) - c1 * e1 - c2 * e2 - u_pd;  // eqs. 16, 45
    const ControlOutput out = law.compute(t, kReference, dt);
    ASSERT_EQ(out.status, ControlStatus::kOk);
    ASSERT_FALSE(out.saturated);
    EXPECT_NEAR(out.s, s, kTight * 100.0) << "step " << k;
    // S' divides a difference of S (about 1e-2 of S's 1e1) by tau + dt = 4e-3: the
    // rounding of S, 1e-14 relative, grows by S / (S' (tau + dt)) to about 1e-10 of S'.
    EXPECT_NEAR(out.s_dot, s_dot, 1e-10 * std::max(1.0, std::abs(s_dot))) << "step " << k;
    EXPECT_NEAR(out.u, hand_u(bracket, t), 1e-10 * std::abs(out.u)) << "step " << k;
    // eqs. 17-18 (46), forward Euler over dt; no bound is active on these inputs.
    c1 += dt * 2.0e4 * s * e1;
    c2 += dt * 50.0 * s * e2;
    kp += dt * 500.0 * s * s;
    kd += dt * 500.0 * s * s_dot;  // the same gamma_k for k_d: the paper's scalar
    // The estimates carry the rounding of S and S' above into a product with a 1e1..1e4
    // gain over 1e-3 s: relative 1e-10 of each estimate.
    EXPECT_NEAR(law.surface_slopes()(0), c1, 1e-10 * c1) << "step " << k;
    EXPECT_NEAR(law.surface_slopes()(1), c2, 1e-10 * c2) << "step " << k;
    EXPECT_NEAR(law.adaptive_gains()(0), kp, 1e-10 * kp) << "step " << k;
    EXPECT_NEAR(law.adaptive_gains()(1), kd, 1e-10 * std::max(1.0, std::abs(kd))) << "step " << k;
    s_previous = s;
  }
  EXPECT_GT(std::abs(kd - 0.05), 1e-3) << "k_d moved: eq. 18 acts on both gains";
  law.reset();
  EXPECT_EQ(law.surface_slopes(), hand_paper().c_initial);
  EXPECT_EQ(law.adaptive_gains(), hand_paper().theta_initial);
}

TEST(PaperAmsmc, AdaptsWhileSaturatedAndForEverySmallS) {
  // The paper has no dead zone and no freeze while saturated: eq. 17-18 act on every
  // step (the robust law's AdaptiveMovingSmc freezes in both cases).
  auto p = hand_paper();
  p.common.u_max = 1e-3;
  PaperAmsmc<3> law(p);
  const AffineTerms<3> t = terms(0.0123, -0.2, 1.5);
  const double e0 = 0.0023, e1 = -0.05, e2 = 0.3;  // t minus kReference, by hand
  const double s = 1600.0 * e0 + 80.0 * e1 + e2;
  const ControlOutput out = law.compute(t, kReference, 1e-3);
  ASSERT_TRUE(out.saturated);
  EXPECT_NEAR(law.surface_slopes()(0), 1600.0 + 1e-3 * 2.0e4 * s * e1, 1e-10 * 1600.0);
  EXPECT_NEAR(law.surface_slopes()(1), 80.0 + 1e-3 * 50.0 * s * e2, 1e-10 * 80.0);
  EXPECT_NEAR(law.adaptive_gains()(0), 100.0 + 1e-3 * 500.0 * s * s, 1e-10 * 100.0);

  // A tiny S still moves k_p by gamma_k S^2 dt: no dead zone.
  PaperAmsmc<3> small(hand_paper());
  const Eigen::Vector3d tiny_e(1e-9, 0.0, 0.0);
  small.adapt(1e-6, tiny_e, Eigen::Vector2d(1e-6, 0.0), 1e-3);
  EXPECT_GT(small.adaptive_gains()(0), 100.0);
  EXPECT_DOUBLE_EQ(small.adaptive_gains()(0), 100.0 + 1e-3 * 500.0 * 1e-12);
}

TEST(PaperAmsmc, ProjectsThetaOnTheBallByEquation30AndRetractsAfterTheEulerStep) {
  // theta_hat(0) = [30, 40] on the ball ||theta|| <= M = 50.
  auto p = hand_paper();
  p.theta_initial << 30.0, 40.0;
  p.theta_bound = 50.0;
  const Eigen::Vector3d e(0.0, 0.0, 0.0);  // c_hat does not move
  const double dt = 1e-3, s = 2.0;
  {
    // Outward: S theta^T Psi > 0, so eq. 28's second case: P = r - theta theta^T r / |theta|^2 (eq. 30).
    PaperAmsmc<3> law(p);
    const Eigen::Vector2d psi(2.0, 3.0);
    const double r0 = 500.0 * s * 2.0, r1 = 500.0 * s * 3.0;  // gamma_k S Psi
    const double radial = (30.0 * r0 + 40.0 * r1) / 2500.0;
    const double n0 = 30.0 + dt * (r0 - 30.0 * radial), n1 = 40.0 + dt * (r1 - 40.0 * radial);
    // The tangential Euler step leaves the ball (|n| = sqrt(50^2 + dt^2 |P|^2) > 50);
    // the retraction goes back along the segment from the box's corner 0: n M / |n|.
    const double norm = std::hypot(n0, n1);
    ASSERT_GT(norm, 50.0);
    law.adapt(s, e, psi, dt);
    // The retraction shrinks by 1e-12 to stay inside: tolerance 3e-12 of M.
    EXPECT_NEAR(law.adaptive_gains()(0), n0 * 50.0 / norm, 3e-12 * 50.0);
    EXPECT_NEAR(law.adaptive_gains()(1), n1 * 50.0 / norm, 3e-12 * 50.0);
    EXPECT_LE(law.adaptive_gains().norm(), 50.0);
  }
  {
    // Inward (S theta^T Psi < 0): eq. 28's first case, the rate as it is.
    PaperAmsmc<3> law(p);
    const Eigen::Vector2d psi(-2.0, 1.0);  // theta^T Psi = -60 + 40 = -20
    law.adapt(s, e, psi, dt);
    // The same products in the same order: a few ulps at most.
    EXPECT_DOUBLE_EQ(law.adaptive_gains()(0), 30.0 + dt * (500.0 * s * -2.0));
    EXPECT_DOUBLE_EQ(law.adaptive_gains()(1), 40.0 + dt * (500.0 * s * 1.0));
  }
  {
    // k_d driven below 0: the box's floor, k_d = 0 (k_p untouched by the retraction).
    auto q = hand_paper();
    q.theta_initial << 100.0, 0.01;
    PaperAmsmc<3> law(q);
    law.adapt(1.0, e, Eigen::Vector2d(0.0, -100.0), dt);  // k_d' = 500 x 1 x -100: -50 in one step
    EXPECT_EQ(law.adaptive_gains()(1), 0.0);
    EXPECT_EQ(law.adaptive_gains()(0), 100.0);
  }
}

TEST(PaperAmsmc, StopsCHatAtMcByEquation29AndKeepsItInTheHurwitzBox) {
  auto p = hand_paper();
  p.c_initial << 1.0e4, 20.0;  // c_hat_1 at M_c_1, c_hat_2 at c_min_2
  PaperAmsmc<3> law(p);
  const double dt = 1e-3;
  // S c_hat_1 e' > 0 at |c_hat_1| = M_c_1: eq. 29's second case, P = r - r = 0;
  // S e'' < 0 with c_hat_2 at its floor: the Euler step leaves the box, the clamp holds it.
  const Eigen::Vector3d e(0.0, 0.01, -0.5);
  law.adapt(1.0, e, Eigen::Vector2d(1.0, 0.0), dt);
  // P = r - c (c r) / c^2 is 0 up to the rounding of c r / c^2 (1e-16 relative of r = 200, over dt).
  EXPECT_NEAR(law.surface_slopes()(0), 1.0e4, 1e-12);
  EXPECT_EQ(law.surface_slopes()(1), 20.0);
  // Inward from M_c_1 (S e' < 0): the rate as it is, gamma_c S e' dt.
  const Eigen::Vector3d inward(0.0, -0.01, 0.0);
  law.adapt(1.0, inward, Eigen::Vector2d(1.0, 0.0), dt);
  EXPECT_NEAR(law.surface_slopes()(0), 1.0e4 - 0.2, 1e-9);  // rounding of 1e4 (2e-12) and of the step
}

TEST(PaperAmsmc, TakesNoModelEstimates) {
  PaperAmsmc<3> law(hand_paper());
  EXPECT_FALSE(law.takes_model_estimates());
  EXPECT_STREQ(law.name(), "amsmc-paper");
}

TEST(PaperAmsmc, ARepeatedSampleOrANonFiniteInputLeavesTheEstimates) {
  PaperAmsmc<3> law(hand_paper());
  (void)law.compute(terms(0.0123, -0.2, 1.5), kReference, 0.0);  // dt = 0: a repeated sample
  EXPECT_EQ(law.surface_slopes(), hand_paper().c_initial);
  EXPECT_EQ(law.adaptive_gains(), hand_paper().theta_initial);
  const ControlOutput out = law.compute(terms(std::nan(""), -0.2, 1.5), kReference, 1e-3);
  EXPECT_EQ(out.status, ControlStatus::kNonFinite);
  EXPECT_EQ(law.surface_slopes(), hand_paper().c_initial);
  EXPECT_EQ(law.adaptive_gains(), hand_paper().theta_initial);
}

struct InvalidPaper {
  const char* expected;
  void (*mutate)(PaperAmsmcParameters<3>&);
};

class PaperAmsmcRefuses : public ::testing::TestWithParam<InvalidPaper> {};

TEST_P(PaperAmsmcRefuses, NamingTheParameterAndValue) {
  auto p = hand_paper();
  GetParam().mutate(p);
  try {
    PaperAmsmc<3> law(p);
    FAIL() << "accepted an invalid parameter set";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find(GetParam().expected), std::string::npos) << error.what();
  }
}

INSTANTIATE_TEST_SUITE_P(
    Table, PaperAmsmcRefuses,
    ::testing::Values(
        InvalidPaper{"gamma_c[1] must be > 0, got 0", [](auto& p) { p.gamma_c(1) = 0.0; }},
        InvalidPaper{"c_min[0] must be > 0, got -1", [](auto& p) { p.c_min(0) = -1.0; }},
        InvalidPaper{"c_bound[1] must be > c_min[1] = 20, got 10",
                     [](auto& p) { p.c_bound(1) = 10.0; }},
        InvalidPaper{"c_initial[0] must be in [400, 10000], got 20000",
                     [](auto& p) { p.c_initial(0) = 2.0e4; }},
        InvalidPaper{"theta_initial[1] must be >= 0, got -0.1",
                     [](auto& p) { p.theta_initial(1) = -0.1; }},
        InvalidPaper{"gamma_k must be > 0, got nan", [](auto& p) { p.gamma_k = std::nan(""); }},
        InvalidPaper{"theta_bound must be > 0 and >= ||theta_initial|| = 50, got 40",
                     [](auto& p) {
                       p.theta_initial << 30.0, 40.0;
                       p.theta_bound = 40.0;
                     }},
        InvalidPaper{"s_dot_filter_order must be 1 or 2, got 3",
                     [](auto& p) { p.s_dot_filter_order = 3; }},
        InvalidPaper{"u_max must be > 0, got 0", [](auto& p) { p.common.u_max = 0.0; }}));

}  // namespace
}  // namespace amsmc
