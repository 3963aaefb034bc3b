// Backstepping and the passivity-based law on the electropneumatic control
// model (n = 3, the committed identified model) with a matched disturbance d
// on the jerk: the model is exact up to d and x is measured, so each law
// leaves the linear error system P(p) e = d of its design (P written out here
// by hand), and the run must converge to its closed-form steady state.
//
// d enters as an extra pressure rate in chamber P: a' = (S_P p_P' - S_N p_N'
// - b_v v') / M, so dp_P/dt += M d / S_P adds exactly d to the jerk.
#include <gtest/gtest.h>

#include <cmath>
#include <complex>
#include <functional>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/core/closed_loop_simulation.hpp"

namespace amsmc {
namespace {

constexpr double kD = 20.0;  // m/s^3: disturbance bound on the jerk

double disturbance(double t) { return kD * (0.7 * std::sin(7.0 * t) + 0.3 * std::cos(23.0 * t)); }

// y_d = 0.05 sin(2 t) m about mid-stroke, as septic knots (error ~(w h)^8 / 8!, negligible).
SepticHermiteTrajectory sine_reference(double duration) {
  std::vector<TrajectoryKnot> knots;
  const double h = (duration + 0.1) / 200.0;
  for (int i = 0; i <= 200; ++i) {
    const double t = i * h;
    knots.push_back({t, 0.05 * std::sin(2 * t), 0.1 * std::cos(2 * t), -0.2 * std::sin(2 * t),
                     -0.4 * std::cos(2 * t)});
  }
  SepticHermiteTrajectory tr;
  EXPECT_TRUE(tr.assign(knots.data(), static_cast<int>(knots.size())).ok());
  return tr;
}

using Records = std::vector<ClosedLoopRecord<3, 4>>;

Records run(ControlLaw<3>& law, double duration, double bound_scale) {
  const ControllerConfig config =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  const PneumaticControlModel model(config.model);
  const auto& m = config.model;
  ClosedLoopOptions options;
  options.duration_s = duration;
  options.measure_velocity = true;
  ClosedLoopSimulation<3, 4> sim(
      model,
      [&model, &m, bound_scale](double t, const PneumaticControlModel::State& x, double u) {
        PneumaticControlModel::State dx = model.state_derivative(x, u);
        dx(2) += m.mass_kg * bound_scale * disturbance(t) / m.piston_area_p_m2;
        return dx;
      },
      options);
  // At rest at y = 0 with the forces balanced, the reference's own velocity:
  // e(0) = e'(0) = 0, only e''(0) from the viscous force of v = 0.1 m/s.
  PneumaticControlModel::State x0;
  const double pp = 4e5;
  x0 << 0.0, 0.1, pp,
      (m.piston_area_p_m2 * pp - (m.piston_area_p_m2 - m.piston_area_n_m2) * m.exhaust_pressure_pa) / m.piston_area_n_m2;
  return sim.run(law, sine_reference(duration), x0);
}

using Polynomial = std::function<std::complex<double>(std::complex<double>)>;

double predicted_error(const Polynomial& P, double scale, double t) {
  const std::complex<double> j(0.0, 1.0);
  return scale * kD *
         (0.7 * std::imag(std::exp(j * 7.0 * t) / P(7.0 * j)) + 0.3 * std::real(std::exp(j * 23.0 * t) / P(23.0 * j)));
}

double amplitude(const Polynomial& P, double scale) {
  const std::complex<double> j(0.0, 1.0);
  return scale * kD * (0.7 / std::abs(P(7.0 * j)) + 0.3 / std::abs(P(23.0 * j)));
}

// max |e - e_predicted| over [from, end], relative to the predicted amplitude;
// every step must be unsaturated and ok (the theory has no saturation).
double worst_relative_deviation(const Records& r, const Polynomial& P, double scale, double from) {
  double worst = 0.0;
  for (const auto& rec : r) {
    EXPECT_EQ(rec.output.status, ControlStatus::kOk) << "t = " << rec.t;
    EXPECT_FALSE(rec.output.saturated) << "t = " << rec.t;
    if (rec.t < from) continue;
    worst = std::max(worst, std::abs(rec.state(0) - rec.reference(0) - predicted_error(P, scale, rec.t)));
  }
  return worst / amplitude(P, scale);
}

// Tolerance: U is held over each 1 ms sample while f, g, y_d^(3) and d move:
// the T/2 delay changes the disturbance response by ~omega T / 2 (0.4 % at
// 7 rad/s, 1.2 % at 23), and the held feed-forward leaves a tracking error of
// its own that does not scale with d (measured: 1.2 % of the amplitude at
// D = 20 m/s^3, 0.8 % at 40). 3 % leaves room for both; a coefficient of the
// law wrong by 10 % (a_0 of backstepping, say) moves |P(7j)| by 5 % or more.
constexpr double kHeldSampleTolerance = 0.03;

TEST(BacksteppingOnPneumaticModel, ConvergesToTheClosedFormResidualOfTheDisturbance) {
  BacksteppingParameters<3> p;
  p.k << 30.0, 40.0, 50.0;
  p.common.u_max = 10.0;
  Backstepping<3> law(p);
  // e''' + (k1 + k2 + k3) e'' + (2 + k1 k2 + k1 k3 + k2 k3) e' + (k1 + k3 + k1 k2 k3) e = d
  const Polynomial P = [](std::complex<double> s) {
    return s * s * s + 120.0 * s * s + 4702.0 * s + 60080.0;
  };
  for (double scale : {1.0, 2.0}) {
    const Records r = run(law, 3.0, scale);
    // Roots -30.1, -40, -49.9 rad/s: e^-45 of the start-up error by 1.5 s.
    EXPECT_LT(worst_relative_deviation(r, P, scale, 1.5), kHeldSampleTolerance) << "scale " << scale;
  }
  EXPECT_GT(amplitude(P, 1.0), 1e-4) << "the residual is well above rounding";
}

PassivityParameters passivity_parameters() {
  PassivityParameters p;
  p.lambda = 30.0;
  p.k_s = 40.0;
  p.k_z = 50.0;
  p.gamma = 400.0;
  p.common.u_max = 10.0;
  return p;
}

TEST(PassivityOnPneumaticModel, ConvergesToTheClosedFormResidualOfTheDisturbance) {
  PassivityBasedControl<3> law(passivity_parameters());
  // (p + lambda)(p^2 + (k_s + k_z) p + k_s k_z + gamma) e = d
  const Polynomial P = [](std::complex<double> s) { return (s + 30.0) * (s * s + 90.0 * s + 2400.0); };
  for (double scale : {1.0, 2.0}) {
    const Records r = run(law, 3.0, scale);
    // Slowest root -30 rad/s: e^-45 of the start-up error by 1.5 s.
    EXPECT_LT(worst_relative_deviation(r, P, scale, 1.5), kHeldSampleTolerance) << "scale " << scale;
  }
}

TEST(PassivityOnPneumaticModel, TheAccelerationErrorObeysItsL2Gain) {
  // H = s^2/2 + z^2/(2 gamma): H' = -k_s s^2 - (k_z / gamma) z^2 + z d / gamma.
  // Integrated from H = 0: k_z ||z||^2 <= <z, d> <= ||z|| ||d||, so the L2 gain
  // from d to z is at most 1 / k_z whatever lambda, k_s and gamma. Checked on
  // the window after the start-up has decayed (e^-45 of it by 1.5 s).
  const PassivityParameters p = passivity_parameters();
  PassivityBasedControl<3> law(p);
  const Records r = run(law, 3.0, 1.0);
  double z2 = 0.0, d2 = 0.0;
  for (const auto& rec : r) {
    if (rec.t < 1.5) continue;
    z2 += rec.output.s * rec.output.s;
    d2 += disturbance(rec.t) * disturbance(rec.t);
  }
  EXPECT_LE(std::sqrt(z2 / d2), 1.0 / p.k_z);
  EXPECT_GT(std::sqrt(z2 / d2), 0.05 / p.k_z) << "z responds to d: the check is not vacuous";
}

}  // namespace
}  // namespace amsmc
