// Each law's output equals its closed-form formula (eqs. 9, 16-18, the
// baselines, backstepping and the passivity-based law) on hand-made inputs;
// the formulas are written out here independently of the implementation.
#include <gtest/gtest.h>

#include <cmath>

#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/backstepping.hpp"
#include "amsmc/core/passivity_based_control.hpp"
#include "amsmc/core/sliding_mode_laws.hpp"

namespace amsmc {
namespace {

constexpr double kTight = 1e-12;  // same arithmetic, different order: rounding only

AffineTerms<3> hand_terms() {
  AffineTerms<3> t;
  t.output << 0.0123, -0.2, 1.5;  // y (m), v (m/s), a (m/s^2)
  t.f = -35.0;
  t.g_positive = 110.0;
  t.g_negative = 90.0;
  return t;
}

Reference<3> hand_reference() { return Reference<3>(0.0100, -0.15, 1.2, -3.0); }

// e, e', e'' and S for slopes c, by hand.
struct HandErrors {
  double e0, e1, e2;
};
HandErrors hand_errors() {
  const AffineTerms<3> t = hand_terms();
  const Reference<3> r = hand_reference();
  return {t.output(0) - r(0), t.output(1) - r(1), t.output(2) - r(2)};
}

double hand_u(double bracket, const AffineTerms<3>& t) {
  return bracket / (bracket < 0 ? t.g_negative : t.g_positive);
}

TEST(ClassicSmc, MatchesEquation9) {
  ClassicSmcParameters<3> p;
  p.c << 1600.0, 80.0;
  p.eta = 50.0;
  p.common.u_max = 1000.0;
  ClassicSmc<3> law(p);
  const HandErrors e = hand_errors();
  const double s = 1600.0 * e.e0 + 80.0 * e.e1 + e.e2;
  const double bracket = 35.0 + (-3.0) - 1600.0 * e.e1 - 80.0 * e.e2 - 50.0 * (s > 0 ? 1.0 : -1.0);
  const ControlOutput out = law.compute(hand_terms(), hand_reference(), 1e-3);
  EXPECT_EQ(out.status, ControlStatus::kOk);
  EXPECT_NEAR(out.s, s, kTight * std::abs(s));
  EXPECT_NEAR(out.u, hand_u(bracket, hand_terms()), kTight * std::abs(out.u));
  EXPECT_EQ(out.g, bracket < 0 ? 90.0 : 110.0);
}

TEST(ClassicSmc, PicksTheGBranchByTheSignOfTheBracket) {
  ClassicSmcParameters<3> p;
  p.c << 1600.0, 80.0;
  p.common.u_max = 1000.0;
  ClassicSmc<3> law(p);
  AffineTerms<3> t = hand_terms();
  const Reference<3> r = hand_reference();
  t.f = -1000.0;  // bracket clearly positive
  EXPECT_GT(law.compute(t, r, 1e-3).u, 0.0);
  EXPECT_EQ(law.compute(t, r, 1e-3).g, t.g_positive);
  t.f = +1000.0;  // bracket clearly negative
  EXPECT_LT(law.compute(t, r, 1e-3).u, 0.0);
  EXPECT_EQ(law.compute(t, r, 1e-3).g, t.g_negative);
}

TEST(ClassicSmc, SaturatesAndReportsIt) {
  ClassicSmcParameters<3> p;
  p.c << 1600.0, 80.0;
  p.common.u_max = 0.1;
  ClassicSmc<3> law(p);
  const ControlOutput out = law.compute(hand_terms(), hand_reference(), 1e-3);
  EXPECT_TRUE(out.saturated);
  EXPECT_EQ(std::abs(out.u), 0.1);
  EXPECT_GT(std::abs(out.u_unsaturated), 0.1);
  EXPECT_EQ(std::signbit(out.u), std::signbit(out.u_unsaturated));
}

TEST(ClassicSmc, ReportsDegenerateAndNonFiniteInsteadOfDividing) {
  ClassicSmcParameters<3> p;
  p.c << 1600.0, 80.0;
  p.common.g_min = 1e-3;
  ClassicSmc<3> law(p);
  AffineTerms<3> t = hand_terms();
  t.g_positive = t.g_negative = 1e-6;
  EXPECT_EQ(law.compute(t, hand_reference(), 1e-3).status, ControlStatus::kDegenerateGain);
  EXPECT_EQ(law.compute(t, hand_reference(), 1e-3).u, 0.0);
  t = hand_terms();
  t.f = std::nan("");
  EXPECT_EQ(law.compute(t, hand_reference(), 1e-3).status, ControlStatus::kNonFinite);
}

TEST(BoundaryLayerSmc, IsLinearInsideTheLayerAndSwitchingOutside) {
  BoundaryLayerSmcParameters<3> p;
  p.smc.c << 1600.0, 80.0;
  p.smc.eta = 50.0;
  p.smc.common.u_max = 1000.0;
  const HandErrors e = hand_errors();
  const double s = 1600.0 * e.e0 + 80.0 * e.e1 + e.e2;
  for (double width : {10.0 * std::abs(s), 0.1 * std::abs(s)}) {
    p.boundary_width = width;
    BoundaryLayerSmc<3> law(p);
    const double sat = std::abs(s) < width ? s / width : (s > 0 ? 1.0 : -1.0);
    const double bracket = 35.0 - 3.0 - 1600.0 * e.e1 - 80.0 * e.e2 - 50.0 * sat;
    const ControlOutput out = law.compute(hand_terms(), hand_reference(), 1e-3);
    EXPECT_NEAR(out.u, hand_u(bracket, hand_terms()), kTight * std::abs(out.u)) << "width " << width;
  }
}

TEST(SuperTwistingSmc, IntegratesSignOfSOverTheMeasuredSteps) {
  SuperTwistingParameters<3> p;
  p.c << 1600.0, 80.0;
  p.lambda = 30.0;
  p.alpha = 400.0;
  p.common.u_max = 1000.0;
  SuperTwistingSmc<3> law(p);
  const HandErrors e = hand_errors();
  const double s = 1600.0 * e.e0 + 80.0 * e.e1 + e.e2;
  const double sgn = s > 0 ? 1.0 : -1.0;
  const double dts[] = {1e-3, 2e-3, 0.5e-3};
  double w = 0.0;
  for (double dt : dts) {
    const double bracket = 35.0 - 3.0 - 1600.0 * e.e1 - 80.0 * e.e2 - (30.0 * std::sqrt(std::abs(s)) * sgn + w);
    const ControlOutput out = law.compute(hand_terms(), hand_reference(), dt);
    EXPECT_NEAR(out.u, hand_u(bracket, hand_terms()), kTight * std::abs(out.u));
    w += 400.0 * sgn * dt;  // integrated after the output, for the next step
    EXPECT_NEAR(law.integral_term(), w, kTight * std::abs(w));
  }
  law.reset();
  EXPECT_EQ(law.integral_term(), 0.0);
}

AdaptiveMovingSmcParameters<3> hand_amsmc() {
  AdaptiveMovingSmcParameters<3> p;
  p.c_initial << 1600.0, 80.0;
  p.gamma_c << 2.0e4, 50.0;
  p.c_min << 400.0, 20.0;
  p.c_max << 6400.0, 160.0;
  p.c_bound << 1.0e4, 500.0;
  p.theta_initial << 100.0, 0.05;
  p.gamma_theta << 500.0, 1.0;
  p.theta_min << 0.0, 0.0;
  p.theta_max << 2000.0, 0.5;
  p.theta_bound = 2500.0;
  p.s_dot_filter_tau_s = 0.003;
  p.common.u_max = 1000.0;
  return p;
}

TEST(AdaptiveMovingSmc, MatchesEquations16To18OverTwoSteps) {
  AdaptiveMovingSmc<3> law(hand_amsmc());
  const HandErrors e = hand_errors();
  const double dt = 1e-3;
  double c1 = 1600.0, c2 = 80.0, kp = 100.0, kd = 0.05;

  // Step 1: the S' filter starts at 0.
  double s = c1 * e.e0 + c2 * e.e1 + e.e2;
  double bracket = 35.0 - 3.0 - c1 * e.e1 - c2 * e.e2 - (kp * s + kd * 0.0);
  ControlOutput out = law.compute(hand_terms(), hand_reference(), dt);
  EXPECT_NEAR(out.s, s, kTight * std::abs(s));
  EXPECT_EQ(out.s_dot, 0.0);
  EXPECT_NEAR(out.u, hand_u(bracket, hand_terms()), kTight * std::abs(out.u));
  // eq. 17 and 18, Euler over dt (no bound is active here).
  c1 += dt * 2.0e4 * s * e.e1;
  c2 += dt * 50.0 * s * e.e2;
  kp += dt * 500.0 * s * s;
  kd += dt * 1.0 * s * 0.0;
  EXPECT_NEAR(law.surface_slopes()(0), c1, kTight * c1);
  EXPECT_NEAR(law.surface_slopes()(1), c2, kTight * c2);
  EXPECT_NEAR(law.adaptive_gains()(0), kp, kTight * kp);
  EXPECT_NEAR(law.adaptive_gains()(1), kd, kTight);

  // Step 2: same errors, moved surface; S' = (S2 - S1) / (tau + dt) (backward Euler from 0).
  const double s1 = s;
  s = c1 * e.e0 + c2 * e.e1 + e.e2;
  const double s_dot = (s - s1) / (0.003 + dt);
  bracket = 35.0 - 3.0 - c1 * e.e1 - c2 * e.e2 - (kp * s + kd * s_dot);
  out = law.compute(hand_terms(), hand_reference(), dt);
  EXPECT_NEAR(out.s_dot, s_dot, 1e-9 * std::abs(s_dot));
  EXPECT_NEAR(out.u, hand_u(bracket, hand_terms()), 1e-10 * std::abs(out.u));
}

TEST(AdaptiveMovingSmc, FreezesWhileSaturated) {
  auto p = hand_amsmc();
  p.common.u_max = 1e-3;
  AdaptiveMovingSmc<3> saturated(p);
  EXPECT_TRUE(saturated.compute(hand_terms(), hand_reference(), 1e-3).saturated);
  EXPECT_EQ(saturated.surface_slopes(), p.c_initial);
  EXPECT_EQ(saturated.adaptive_gains(), p.theta_initial);

  AdaptiveMovingSmc<3> adapting(hand_amsmc());
  (void)adapting.compute(hand_terms(), hand_reference(), 1e-3);
  EXPECT_NE(adapting.adaptive_gains(), hand_amsmc().theta_initial);
  adapting.reset();
  EXPECT_EQ(adapting.adaptive_gains(), hand_amsmc().theta_initial);
}

// Each invalid parameter is refused with a message naming it and its value.
struct InvalidCase {
  const char* expected;
  void (*mutate)(AdaptiveMovingSmcParameters<3>&);
};

class AdaptiveMovingSmcRefuses : public ::testing::TestWithParam<InvalidCase> {};

TEST_P(AdaptiveMovingSmcRefuses, NamingTheParameterAndValue) {
  auto p = hand_amsmc();
  GetParam().mutate(p);
  try {
    AdaptiveMovingSmc<3> law(p);
    FAIL() << "accepted an invalid parameter set";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find(GetParam().expected), std::string::npos) << error.what();
  }
}

INSTANTIATE_TEST_SUITE_P(
    Table, AdaptiveMovingSmcRefuses,
    ::testing::Values(
        InvalidCase{"gamma_c[1] must be >= 0, got -3", [](auto& p) { p.gamma_c(1) = -3.0; }},
        InvalidCase{"c_min[0] must be > 0, got 0", [](auto& p) { p.c_min(0) = 0.0; }},
        InvalidCase{"c_max[1] must be > c_min[1] = 20, got 10", [](auto& p) { p.c_max(1) = 10.0; }},
        InvalidCase{"c_initial[0] must be in [400, 6400], got 7000", [](auto& p) { p.c_initial(0) = 7000.0; }},
        InvalidCase{"theta_min[0] must be >= 0, got -1", [](auto& p) { p.theta_min(0) = -1.0; }},
        InvalidCase{"theta_initial[1] must be in [0, 0.5], got 0.8",
                    [](auto& p) { p.theta_initial(1) = 0.8; }},
        InvalidCase{"s_dot_filter_tau_s must be > 0, got -0.001",
                    [](auto& p) { p.s_dot_filter_tau_s = -0.001; }},
        InvalidCase{"leakage_c must be >= 0, got nan", [](auto& p) { p.leakage_c = std::nan(""); }},
        InvalidCase{"u_max must be > 0, got 0", [](auto& p) { p.common.u_max = 0.0; }}));

// Backstepping, n = 3, by hand: the recursion z_1 = e, z_2 = e' + k_1 z_1,
// z_3 = z_2' + z_1 + k_2 z_2, and the last step z_3' = -z_2 - k_3 z_3 - U_rob,
// where z_3' = e^(3) + (k_1 + k_2) e'' + (1 + k_1 k_2) e' and e^(3) = f + g U - y_d^(3).
BacksteppingParameters<3> hand_backstepping() {
  BacksteppingParameters<3> p;
  p.k << 30.0, 40.0, 50.0;
  p.common.u_max = 1000.0;
  return p;
}

TEST(Backstepping, MatchesTheRecursiveDesignOnHandMadeInputs) {
  const HandErrors e = hand_errors();
  const double k1 = 30.0, k2 = 40.0, k3 = 50.0;
  const double z1 = e.e0;
  const double z2 = e.e1 + k1 * z1;
  const double z3 = e.e2 + k1 * e.e1 + z1 + k2 * z2;  // z_2' + z_1 + k_2 z_2
  const double z3_dot_without_jerk = (k1 + k2) * e.e2 + (1.0 + k1 * k2) * e.e1;
  for (double rho : {0.0, 7.0}) {
    auto p = hand_backstepping();
    p.rho = rho;
    p.epsilon = 0.5;
    Backstepping<3> law(p);
    // g U = -f + y_d^(3) - z3_dot_without_jerk - z_2 - k_3 z_3 - rho tanh(z_3 / epsilon)
    const double bracket = 35.0 + (-3.0) - z3_dot_without_jerk - z2 - k3 * z3 - rho * std::tanh(z3 / 0.5);
    const ControlOutput out = law.compute(hand_terms(), hand_reference(), 1e-3);
    EXPECT_EQ(out.status, ControlStatus::kOk);
    EXPECT_NEAR(out.s, z3, 1e-12 * std::abs(z3)) << "S reports z_3";
    EXPECT_NEAR(out.u, hand_u(bracket, hand_terms()), 1e-11 * std::abs(out.u)) << "rho " << rho;
    EXPECT_EQ(out.g, bracket < 0 ? 90.0 : 110.0);
  }
}

TEST(Backstepping, ItsClosedLoopPolynomialAndSurfaceAreTheHandOnes) {
  Backstepping<3> law(hand_backstepping());
  const double k1 = 30.0, k2 = 40.0, k3 = 50.0;
  // e^(3) + a_2 e'' + a_1 e' + a_0 e = -U_rob (+ d)
  EXPECT_NEAR(law.closed_loop_coefficients()(0), k1 + k3 + k1 * k2 * k3, kTight * 6e4);
  EXPECT_NEAR(law.closed_loop_coefficients()(1), 2.0 + k1 * k2 + k1 * k3 + k2 * k3, kTight * 5e3);
  EXPECT_NEAR(law.closed_loop_coefficients()(2), k1 + k2 + k3, kTight * 120);
  EXPECT_NEAR(law.surface_slopes()(0), 1.0 + k1 * k2, kTight * 1201);
  EXPECT_NEAR(law.surface_slopes()(1), k1 + k2, kTight * 70);
}

TEST(Backstepping, OnASecondOrderPlantIsTheTwoStepDesign) {
  BacksteppingParameters<2> p;
  p.k << 3.0, 4.0;
  p.common.u_max = 1000.0;
  Backstepping<2> law(p);
  AffineTerms<2> t;
  t.output << 0.3, -0.1;
  t.f = 2.0;
  t.g_positive = t.g_negative = 0.5;
  const Reference<2> r(0.1, 0.2, -0.4);
  const double e0 = 0.2, e1 = -0.3;
  const double z2 = e1 + 3.0 * e0;
  // z_2' = e'' + k_1 e' = -z_1 - k_2 z_2
  const double bracket = -2.0 + (-0.4) - 3.0 * e1 - e0 - 4.0 * z2;
  EXPECT_NEAR(law.compute(t, r, 1e-3).u, bracket / 0.5, 1e-12);
}

TEST(Backstepping, GoesThroughTheSameSaturationAndStatusPath) {
  auto p = hand_backstepping();
  p.common.u_max = 0.1;
  p.common.g_min = 1e-3;
  Backstepping<3> law(p);
  ControlOutput out = law.compute(hand_terms(), hand_reference(), 1e-3);
  EXPECT_TRUE(out.saturated);
  EXPECT_EQ(std::abs(out.u), 0.1);
  EXPECT_EQ(std::signbit(out.u), std::signbit(out.u_unsaturated));
  AffineTerms<3> t = hand_terms();
  t.g_positive = t.g_negative = 1e-6;
  EXPECT_EQ(law.compute(t, hand_reference(), 1e-3).status, ControlStatus::kDegenerateGain);
  t = hand_terms();
  t.output(2) = std::nan("");
  out = law.compute(t, hand_reference(), 1e-3);
  EXPECT_EQ(out.status, ControlStatus::kNonFinite);
  EXPECT_EQ(out.u, 0.0);
}

// Passivity-based, n = 3, by hand: s = e' + lambda e, the desired acceleration
// a_d = y_d'' - lambda e' - k_s s, z = a - a_d, and U makes z' = -k_z z - gamma s,
// with z' = f + g U - a_d', a_d' = y_d^(3) - lambda e'' - k_s s', s' = e'' + lambda e'.
PassivityParameters hand_passivity() {
  PassivityParameters p;
  p.lambda = 20.0;
  p.k_s = 30.0;
  p.k_z = 40.0;
  p.gamma = 500.0;
  p.common.u_max = 1000.0;
  return p;
}

TEST(PassivityBasedControl, MatchesTheCascadeDesignOnHandMadeInputs) {
  PassivityBasedControl<3> law(hand_passivity());
  const HandErrors e = hand_errors();
  const AffineTerms<3> t = hand_terms();
  const Reference<3> r = hand_reference();
  const double lambda = 20.0, k_s = 30.0, k_z = 40.0, gamma = 500.0;
  const double s = e.e1 + lambda * e.e0;
  const double a_d = r(2) - lambda * e.e1 - k_s * s;
  const double z = t.output(2) - a_d;
  const double a_d_dot = r(3) - lambda * e.e2 - k_s * (e.e2 + lambda * e.e1);
  const double bracket = -t.f + a_d_dot - k_z * z - gamma * s;
  const ControlOutput out = law.compute(t, r, 1e-3);
  EXPECT_EQ(out.status, ControlStatus::kOk);
  EXPECT_NEAR(out.s, z, 1e-12 * std::abs(z)) << "S reports z";
  EXPECT_NEAR(out.u, hand_u(bracket, t), 1e-11 * std::abs(out.u));
  EXPECT_EQ(out.g, bracket < 0 ? 90.0 : 110.0);
  EXPECT_NEAR(law.surface_slopes()(0), k_s * lambda, kTight * 600);
  EXPECT_NEAR(law.surface_slopes()(1), lambda + k_s, kTight * 50);
}

TEST(PassivityBasedControl, OnASecondOrderPlantIsSlotineLiWithDampingInjection) {
  PassivityBasedControl<2> law(hand_passivity());
  AffineTerms<2> t;
  t.output << 0.3, -0.1;
  t.f = 2.0;
  t.g_positive = t.g_negative = 0.5;
  const Reference<2> r(0.1, 0.2, -0.4);
  const double s = -0.3 + 20.0 * 0.2;
  // s' = y'' - (y_d'' - lambda e') = -k_s s
  const double bracket = -2.0 + (-0.4 - 20.0 * (-0.3)) - 30.0 * s;
  const ControlOutput out = law.compute(t, r, 1e-3);
  EXPECT_NEAR(out.s, s, 1e-15);
  EXPECT_NEAR(out.u, bracket / 0.5, 1e-12);
}

TEST(PassivityBasedControl, PicksTheGBranchAndSaturatesLikeTheOthers) {
  auto p = hand_passivity();
  PassivityBasedControl<3> law(p);
  AffineTerms<3> t = hand_terms();
  t.f = -1.0e6;
  EXPECT_EQ(law.compute(t, hand_reference(), 1e-3).g, t.g_positive);
  t.f = +1.0e6;
  EXPECT_EQ(law.compute(t, hand_reference(), 1e-3).g, t.g_negative);
  p.common.u_max = 0.1;
  PassivityBasedControl<3> saturating(p);
  const ControlOutput out = saturating.compute(hand_terms(), hand_reference(), 1e-3);
  EXPECT_TRUE(out.saturated);
  EXPECT_EQ(std::abs(out.u), 0.1);
  t = hand_terms();
  t.f = std::nan("");
  EXPECT_EQ(law.compute(t, hand_reference(), 1e-3).status, ControlStatus::kNonFinite);
}

TEST(NewLaws, RefuseInvalidGainsNamingTheParameterAndValue) {
  auto expect_message = [](auto construct, const std::string& expected) {
    try {
      construct();
      ADD_FAILURE() << "accepted: " << expected;
    } catch (const std::invalid_argument& error) {
      EXPECT_NE(std::string(error.what()).find(expected), std::string::npos) << error.what();
    }
  };
  auto b = hand_backstepping();
  b.k(2) = 0.0;
  expect_message([&] { Backstepping<3> law(b); }, "k[2] must be > 0, got 0");
  b = hand_backstepping();
  b.rho = -1.0;
  expect_message([&] { Backstepping<3> law(b); }, "rho must be >= 0, got -1");
  b = hand_backstepping();
  b.epsilon = std::nan("");
  expect_message([&] { Backstepping<3> law(b); }, "epsilon must be > 0, got nan");
  b = hand_backstepping();
  b.common.u_max = -1.0;
  expect_message([&] { Backstepping<3> law(b); }, "u_max must be > 0, got -1");
  auto q = hand_passivity();
  q.lambda = -2.0;
  expect_message([&] { PassivityBasedControl<3> law(q); }, "lambda must be > 0, got -2");
  q = hand_passivity();
  q.k_s = 0.0;
  expect_message([&] { PassivityBasedControl<3> law(q); }, "k_s must be > 0, got 0");
  q = hand_passivity();
  q.k_z = std::nan("");
  expect_message([&] { PassivityBasedControl<3> law(q); }, "k_z must be > 0, got nan");
  q = hand_passivity();
  q.gamma = 0.0;
  expect_message([&] { PassivityBasedControl<3> law(q); }, "gamma must be > 0, got 0");
  q.gamma = 1.0;
  q.common.g_min = 0.0;
  expect_message([&] { PassivityBasedControl<3> law(q); }, "g_min must be > 0, got 0");
  // n = 2 has no acceleration error: k_z and gamma are not used, so not checked.
  q = hand_passivity();
  q.k_z = q.gamma = 0.0;
  EXPECT_NO_THROW(PassivityBasedControl<2>{q});
}

TEST(ClassicSmc, RefusesANonHurwitzSurfaceAndANegativeGain) {
  ClassicSmcParameters<3> p;
  p.c << 1600.0, -80.0;
  EXPECT_THROW(
      {
        try {
          ClassicSmc<3> law(p);
        } catch (const std::invalid_argument& e) {
          EXPECT_NE(std::string(e.what()).find("c must make h(p)"), std::string::npos);
          EXPECT_NE(std::string(e.what()).find("[1600, -80]"), std::string::npos);
          throw;
        }
      },
      std::invalid_argument);
  p.c << 1600.0, 80.0;
  p.eta = -50.0;
  EXPECT_THROW(ClassicSmc<3>{p}, std::invalid_argument);
}

}  // namespace
}  // namespace amsmc
