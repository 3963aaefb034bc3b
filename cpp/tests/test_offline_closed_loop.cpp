// The offline closed loop of the foundation issue: every law tracks the
// paper-like trajectory on the electropneumatic control model itself (the
// committed, identified model, with its tuned gains), AMSMC, boundary-layer SMC
// and super-twisting with max |e| < 0.5 mm. Classic SMC keeps the paper's
// eta = 50, and its tuned surface (c = [156.25, 17.5], a double-ish root at
// 12.5 rad/s) is slow: on the simulated rig a faster one cannot break Coulomb
// friction at eta = 50 (docs/results.md, "What the table says"). Offline, the sliding band
// |S| ~ eta T = 0.05 m/s^2 over c_1 = 156 1/s^2 is already 0.3 mm of e, plus
// the lag of the velocity differentiator: it gets 1 mm.
#include <gtest/gtest.h>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/core/closed_loop_simulation.hpp"

namespace amsmc {
namespace {

class OfflineClosedLoop : public ::testing::TestWithParam<std::string> {};

TEST_P(OfflineClosedLoop, TracksThePaperLikeTrajectoryWithinHalfAMillimetre) {
  const ControllerConfig config =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  const auto knots = load_trajectory_knots(std::string(AMSMC_SOURCE_DIR) + "/config/trajectories/paper_like.toml");
  SepticHermiteTrajectory trajectory;
  ASSERT_TRUE(trajectory.assign(knots.data(), static_cast<int>(knots.size())).ok());
  const PneumaticControlModel model(config.model);
  ClosedLoopOptions options;
  options.duration_s = 9.5;
  options.velocity_filter_tau_s = config.velocity.tau_s;
  options.velocity_filter_order = config.velocity.order;
  ClosedLoopSimulation<3, 4> sim(
      model, [&model](double, const PneumaticControlModel::State& x, double u) { return model.state_derivative(x, u); },
      options);
  PneumaticControlModel::State x0;
  const double pp = 4e5;
  const auto& m = config.model;
  x0 << 0.0, 0.0, pp,
      (m.piston_area_p_m2 * pp - (m.piston_area_p_m2 - m.piston_area_n_m2) * m.exhaust_pressure_pa) / m.piston_area_n_m2;
  auto law = make_law(config, GetParam());
  const auto records = sim.run(*law, trajectory, x0);
  double worst = 0.0;
  for (const auto& r : records) {
    ASSERT_EQ(r.output.status, ControlStatus::kOk) << "t = " << r.t;
    worst = std::max(worst, std::abs(r.state(0) - r.reference(0)));
  }
  const double limit = GetParam() == "smc" ? 1.0e-3 : 0.5e-3;
  EXPECT_LT(worst, limit) << GetParam();
  // Well inside: the trajectory actually moved 250 mm.
  EXPECT_NEAR(records[static_cast<std::size_t>(3.0 / 1e-3)].state(0), 0.125, 0.5e-3);
}

INSTANTIATE_TEST_SUITE_P(EveryLaw, OfflineClosedLoop, ::testing::ValuesIn(law_names()),
                         [](const auto& test_param) {
                           std::string name = test_param.param;
                           for (char& c : name) c = c == '-' ? '_' : c;
                           return name;
                         });

}  // namespace
}  // namespace amsmc
