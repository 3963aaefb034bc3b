// The electropneumatic control model (eqs. 31-41): f and g are what the
// state equations (eq. 38) imply for the jerk, the sgn(u) branches are the
// right ones, and bad parameters are refused by name.
#include <gtest/gtest.h>

#include "amsmc/core/pneumatic_control_model.hpp"

namespace amsmc {
namespace {

// Plausible hand-made polynomials (not the identified ones): phi positive at
// low pressure and negative near supply, psi positive and falling with p.
PneumaticParameters hand_parameters() {
  PneumaticParameters p;
  p.valve.pressure_unit_pa = 1.0e5;
  p.valve.working_range_min_pa = 1.0e5;
  p.valve.working_range_max_pa = 7.0e5;
  p.valve.phi_kg_per_s << 4e-4, -1e-4, 0.0, 0.0, 0.0, 0.0;                 // zero at 4 bar
  p.valve.psi_positive_kg_per_s_per_v << 2.6e-3, -1e-4, -2e-5, 0.0, 0.0, 0.0;  // > 0 up to 7 bar
  p.valve.psi_negative_kg_per_s_per_v << 2e-4, 3e-4, 0.0, 0.0, 0.0, 0.0;
  return p;
}

TEST(PneumaticControlModel, JerkFromTheStateEquationsEqualsFPlusGU) {
  const PneumaticControlModel model(hand_parameters());
  PneumaticControlModel::State x;
  x << 0.05, 0.2, 4.2e5, 3.1e5;
  for (double u : {-6.0, -0.5, 0.5, 6.0}) {
    // d/dt a = (S_P dp_P - S_N dp_N - b_v dv) / M along eq. 38: an independent
    // route to the jerk, through the state derivative rather than eq. 41.
    const auto dx = model.state_derivative(x, u);
    const auto& p = model.parameters();
    const double jerk =
        (p.piston_area_p_m2 * dx(2) - p.piston_area_n_m2 * dx(3) - p.viscous_friction_n_s_per_m * dx(1)) / p.mass_kg;
    const AffineTerms<3> terms = model.evaluate(x);
    const double predicted = terms.f + terms.g_for(u) * u;
    EXPECT_NEAR(predicted, jerk, 1e-10 * std::abs(jerk)) << "u = " << u;
    EXPECT_NEAR(terms.output(2), dx(1), 1e-12);  // acceleration from the pressures, eq. 31
  }
}

TEST(PneumaticControlModel, GIsPositiveOnBothBranchesAndUsesTheMatchingPsi) {
  const PneumaticParameters p = hand_parameters();
  const PneumaticControlModel model(p);
  PneumaticControlModel::State x;
  x << 0.0, 0.0, 3.0e5, 5.0e5;
  const AffineTerms<3> t = model.evaluate(x);
  EXPECT_GT(t.g_positive, 0.0);
  EXPECT_GT(t.g_negative, 0.0);
  const double krt_m = p.polytropic_k * p.gas_constant_j_per_kg_k * p.temperature_k / p.mass_kg;
  const double sp_vp = p.piston_area_p_m2 / model.volume_p(0.0);
  const double sn_vn = p.piston_area_n_m2 / model.volume_n(0.0);
  auto poly = [](const Eigen::Matrix<double, 6, 1>& a, double pa) {
    double z = pa / 1e5, v = 0, zk = 1;
    for (int k = 0; k < 6; ++k, zk *= z) v += a(k) * zk;
    return v;
  };
  // U > 0: P fills through psi(p_P, +), N empties through psi(p_N, -).
  EXPECT_NEAR(t.g_positive,
              krt_m * (sp_vp * poly(p.valve.psi_positive_kg_per_s_per_v, 3e5) +
                       sn_vn * poly(p.valve.psi_negative_kg_per_s_per_v, 5e5)),
              1e-12 * t.g_positive);
  EXPECT_NEAR(t.g_negative,
              krt_m * (sp_vp * poly(p.valve.psi_negative_kg_per_s_per_v, 3e5) +
                       sn_vn * poly(p.valve.psi_positive_kg_per_s_per_v, 5e5)),
              1e-12 * t.g_negative);
}

TEST(PneumaticControlModel, VolumesFollowEquations35And36AndStayPositive) {
  const PneumaticControlModel model(hand_parameters());
  EXPECT_NEAR(model.volume_p(0.0), 5e-5 + 5.027e-3 * 0.25, 1e-15);
  EXPECT_NEAR(model.volume_n(0.1), 5e-5 + 4.536e-3 * 0.15, 1e-15);
  EXPECT_NEAR(model.volume_n(1.0), 5e-5, 1e-15);  // clamped at the stroke end
  EXPECT_GT(model.volume_p(-1.0), 0.0);
}

TEST(PneumaticControlModel, AtRestWithBalancedForcesAccelerationIsZero) {
  const PneumaticParameters p = hand_parameters();
  const PneumaticControlModel model(p);
  PneumaticControlModel::State x;
  const double pp = 4e5;
  x << 0.0, 0.0, pp, (p.piston_area_p_m2 * pp - (p.piston_area_p_m2 - p.piston_area_n_m2) * 1e5) / p.piston_area_n_m2;
  EXPECT_NEAR(model.acceleration(x), 0.0, 1e-10);
}

struct BadParameter {
  const char* expected;
  void (*mutate)(PneumaticParameters&);
};
class PneumaticControlModelRefuses : public ::testing::TestWithParam<BadParameter> {};

TEST_P(PneumaticControlModelRefuses, NamingTheParameterAndValue) {
  PneumaticParameters p = hand_parameters();
  GetParam().mutate(p);
  try {
    PneumaticControlModel model(p);
    FAIL() << "accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(GetParam().expected), std::string::npos) << e.what();
  }
}

INSTANTIATE_TEST_SUITE_P(
    Table, PneumaticControlModelRefuses,
    ::testing::Values(
        BadParameter{"mass_kg must be > 0, got -17", [](auto& p) { p.mass_kg = -17.0; }},
        BadParameter{"polytropic_k must be in [1, 1.4]", [](auto& p) { p.polytropic_k = 1.6; }},
        BadParameter{"supply_pressure_pa must be > exhaust_pressure_pa = 100000, got 50000",
                     [](auto& p) { p.supply_pressure_pa = 5e4; }},
        BadParameter{"valve.working_range_pa[1] must be > valve.working_range_pa[0]",
                     [](auto& p) { p.valve.working_range_max_pa = 0.5e5; }},
        BadParameter{"valve.phi_kg_per_s[2] must be finite, got inf",
                     [](auto& p) { p.valve.phi_kg_per_s(2) = INFINITY; }},
        BadParameter{"valve.psi_pos_kg_per_s_per_v at p = ",
                     [](auto& p) { p.valve.psi_positive_kg_per_s_per_v(0) = -1e-3; }}));

}  // namespace
}  // namespace amsmc
