// The robust-adaptation options of AMSMC (docs/design/robust-extensions.md):
// leakage, normalisation and the adaptation while saturated, and the box the
// estimates are kept in. Each claim is checked against an analytic bound, and
// each test also shows the property failing with its option off where that is
// the point.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <random>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/closed_loop_simulation.hpp"
#include "amsmc/core/mass_spring_damper.hpp"

namespace amsmc {
namespace {

// The reference rig's slopes, with a box that allows almost no damping
// (c_2 / (2 sqrt(c_1)) down to 10 / 280 = 0.036).
AdaptiveMovingSmcParameters<3> wide_box() {
  AdaptiveMovingSmcParameters<3> p;
  p.c_initial << 4900.0, 140.0;
  p.gamma_c << 2.0e4, 50.0;
  p.c_min << 400.0, 10.0;
  p.c_max << 19600.0, 280.0;
  p.c_bound << 39200.0, 560.0;
  p.theta_initial << 30.0, 0.0;
  p.gamma_theta << 100.0, 1.0;
  p.theta_min << 0.0, 0.0;
  p.theta_max << 150.0, 0.5;
  p.theta_bound = 2500.0;
  p.s_dot_filter_tau_s = 0.003;
  return p;
}

// (c) The box is never left, whatever the adaptation is fed: huge, tiny,
// non-finite regressors and steps, with every option on. Rounding: each bound
// holds to 1e-12, relative.
TEST(AdaptiveMovingSmcBox, IsNeverLeftUnderAdversarialUpdates) {
  auto p = wide_box();
  p.gamma_c << 1e6, 1e4;
  p.leakage_c = 5.0;
  p.leakage_theta = 5.0;
  p.theta_normalisation = 10.0;
  p.c_normalisation = 1.0;
  AdaptiveMovingSmc<3> law(p);
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::uniform_int_distribution<int> kind(0, 9);
  Eigen::Vector2d lowest = Eigen::Vector2d::Constant(1e300), highest = Eigen::Vector2d::Zero();
  for (int k = 0; k < 100000; ++k) {
    const double scale = std::pow(10.0, 6.0 * unit(rng));
    double s = scale * unit(rng);
    Eigen::Vector3d e(scale * unit(rng), scale * unit(rng), scale * unit(rng));
    Eigen::Vector2d psi(s, scale * unit(rng));
    double dt = std::pow(10.0, -5.0 + 4.0 * std::abs(unit(rng)));  // 10 us .. 0.1 s
    switch (kind(rng)) {
      case 0: s = std::nan(""); break;
      case 1: e(1) = std::numeric_limits<double>::infinity(); break;
      case 2: psi(1) = -std::numeric_limits<double>::infinity(); break;
      case 3: dt = 10.0; break;
      case 4: e(2) = 1e300; s = 1e300; break;  // a product that overflows
      default: break;
    }
    law.adapt(s, e, psi, dt);
    const Eigen::Vector2d c = law.surface_slopes();
    ASSERT_TRUE(c.allFinite()) << k;
    for (int i = 0; i < 2; ++i) {
      ASSERT_GE(c(i), p.c_min(i) * (1.0 - 1e-12)) << "step " << k << ": " << c.transpose();
      ASSERT_LE(c(i), p.c_max(i) * (1.0 + 1e-12)) << "step " << k << ": " << c.transpose();
    }
    lowest = lowest.cwiseMin(c);
    highest = highest.cwiseMax(c);
    const Eigen::Vector2d th = law.adaptive_gains();
    ASSERT_TRUE(th.allFinite() && th(0) >= 0.0 && th(0) <= 150.0 && th(1) >= 0.0 && th(1) <= 0.5) << k;
  }
  // The updates did push against both corners of the box.
  EXPECT_EQ(lowest, p.c_min);
  EXPECT_EQ(highest, p.c_max);
}

TEST(AdaptiveMovingSmcBox, ItsRobustOptionsAreRefusedByName) {
  struct Case {
    const char* expected;
    void (*mutate)(AdaptiveMovingSmcParameters<3>&);
  };
  const Case cases[] = {
      {"leakage_theta must be >= 0, got -1", [](auto& p) { p.leakage_theta = -1.0; }},
      {"theta_normalisation must be >= 0, got nan", [](auto& p) { p.theta_normalisation = std::nan(""); }},
  };
  for (const Case& c : cases) {
    auto p = wide_box();
    c.mutate(p);
    try {
      AdaptiveMovingSmc<3> law(p);
      ADD_FAILURE() << "accepted: " << c.expected;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(c.expected), std::string::npos) << e.what();
    }
  }
}

// (d) With normalisation the k_d rate is bounded whatever S S' is:
//     |gamma_kd S S' / (1 + (S^2 + S'^2) / m^2)| <= gamma_kd m^2 / 2,
// so one step moves k_d by at most gamma_kd m^2 dt / 2. Without it, S S' = 1e4
// moves k_d by gamma_kd 1e4 dt = 10 per step, twenty times its range [0, 0.5].
int bound_to_bound_flips(double normalisation, double* largest_step) {
  auto p = wide_box();
  p.theta_initial << 30.0, 0.25;
  p.theta_normalisation = normalisation;
  AdaptiveMovingSmc<3> law(p);
  const double dt = 1e-3;
  const Eigen::Vector2d regressors[] = {{100.0, 100.0}, {10.0, 1000.0}, {1.0, 1.0e4}, {1.0e4, 1.0}};
  int flips = 0;
  *largest_step = 0.0;
  for (int k = 0; k < 400; ++k) {
    Eigen::Vector2d psi = regressors[(k / 2) % 4];
    if (k % 2) psi(1) = -psi(1);  // S S' = +1e4, then -1e4
    const double before = law.adaptive_gains()(1);
    law.adapt(psi(0), Eigen::Vector3d::Zero(), psi, dt);
    const double after = law.adaptive_gains()(1);
    *largest_step = std::max(*largest_step, std::abs(after - before));
    if (std::abs(after - before) >= 0.5 - 1e-12) ++flips;
  }
  return flips;
}

TEST(AdaptiveMovingSmcNormalisation, KdDoesNotFlipBetweenItsBoundsUnderSSDotOf1e4) {
  double step = 0.0;
  const double m = 10.0;  // units of Psi
  EXPECT_EQ(bound_to_bound_flips(m, &step), 0);
  EXPECT_LE(step, 1.0 * m * m * 1e-3 / 2.0 * (1.0 + 1e-12));
  EXPECT_GT(step, 0.0) << "k_d does adapt";
  EXPECT_GT(bound_to_bound_flips(0.0, &step), 100) << "without normalisation k_d flips 0 <-> cap";
}

// (a), (b) on the mass-spring-damper (n = 2), k_d = 0 and c fixed
// (gamma_c = 0): on the surface S' = -k_p S + d exactly, between samples.
constexpr double kT = 1e-3;
constexpr double kD = 2.0;      // disturbance bound, m/s^2
constexpr double kKp0 = 20.0;   // k_p(0), 1/s
constexpr double kGamma = 5000.0;
constexpr double kL = 100.0;    // bound on |dd/dt| and the intra-sample growth (test_msd_convergence.cpp)

double disturbance(double t) { return kD * (0.7 * std::sin(7.0 * t) + 0.3 * std::cos(23.0 * t)); }

SepticHermiteTrajectory sine(double duration) {
  std::vector<TrajectoryKnot> knots;
  const int n = std::min(250, static_cast<int>(duration * 20.0) + 2);  // kMaxKnots = 256
  const double h = (duration + 0.1) / n;
  for (int i = 0; i <= n; ++i) {
    const double t = i * h;
    knots.push_back({t, 0.1 * std::sin(2 * t), 0.2 * std::cos(2 * t), -0.4 * std::sin(2 * t), -0.8 * std::cos(2 * t)});
  }
  SepticHermiteTrajectory tr;
  EXPECT_TRUE(tr.assign(knots.data(), static_cast<int>(knots.size())).ok());
  return tr;
}

AdaptiveMovingSmcParameters<2> msd_law(double leakage) {
  AdaptiveMovingSmcParameters<2> p;
  p.c_initial << 5.0;
  p.gamma_c << 0.0;
  p.c_min << 1.0;
  p.c_max << 50.0;
  p.c_bound << 100.0;
  p.theta_initial << kKp0, 0.0;
  p.gamma_theta << kGamma, 0.0;
  p.theta_max << 900.0, 0.0;  // k_p T < 1: the discrete filter below is a contraction
  p.theta_bound = 1000.0;
  p.leakage_c = leakage;
  p.leakage_theta = leakage;
  p.common.u_max = 1e4;
  return p;
}

// The mass-spring-damper with a disturbance d(t) added to its acceleration, both
// states measured, 10 sub-steps a sample.
ClosedLoopSimulation<2, 2> msd_simulation(double duration, std::function<double(double)> d) {
  static const MassSpringDamper plant({});
  ClosedLoopOptions options;
  options.duration_s = duration;
  options.measure_velocity = true;
  options.substeps = 10;
  return ClosedLoopSimulation<2, 2>(
      plant, [d = std::move(d)](double t, const MassSpringDamper::State& x, double u) {
        return plant.state_derivative(x, u, d(t));
      }, options);
}

std::vector<ClosedLoopRecord<2, 2>> run_msd(AdaptiveMovingSmc<2>& law, double duration, double noise) {
  ClosedLoopSimulation<2, 2> sim = msd_simulation(duration, disturbance);
  std::mt19937 rng(5);
  std::normal_distribution<double> gauss(0.0, 1.0);
  sim.set_measurement([noise, rng, gauss](double, const MassSpringDamper::State& x) mutable {
    return MassSpringDamper::State(x(0) + noise * gauss(rng), x(1) + 10.0 * noise * gauss(rng));
  });
  return sim.run(law, sine(duration), MassSpringDamper::State(0.2, 0.0));
}

// The discrete leakage step x+ = x0 + (x + dt r - x0) q, q = exp(-sigma dt), with
// |r| <= G keeps |x - x0| <= dt G q / (1 - q) (~ G / sigma) once it is there.
double leakage_bound(double rate_bound, double sigma) {
  const double q = std::exp(-sigma * kT);
  return kT * rate_bound * q / (1.0 - q);
}

TEST(AdaptiveMovingSmcLeakage, KeepsKpWithinTheBoundOfItsRegressorUnderNoiseAndDisturbance) {
  // From t1 on, with G = gamma sup_{t > t1} S^2:
  //   k_p(t) - k_p(0) <= q^((t - t1) / T) (k_p(t1) - k_p(0)) + T G q / (1 - q),
  // the initial transient forgotten at the leakage rate.
  const double sigma = 1.0, duration = 120.0, noise = 2e-4, t1 = 5.0;
  AdaptiveMovingSmc<2> leaky(msd_law(sigma));
  const auto r = run_msd(leaky, duration, noise);
  const std::size_t k1 = static_cast<std::size_t>(t1 / kT);
  double sup_s2 = 0.0;
  for (std::size_t k = k1; k < r.size(); ++k) sup_s2 = std::max(sup_s2, r[k].output.s * r[k].output.s);
  const double residual = leakage_bound(kGamma * sup_s2, sigma);
  const double start = r[k1 - 1].gains(0) - kKp0;
  double late_bound = 0.0;
  for (std::size_t k = 0; k < r.size(); ++k) {
    ASSERT_GE(r[k].gains(0), kKp0) << "t = " << r[k].t << ": gamma S^2 >= 0 and the leakage stops at k_p(0)";
    ASSERT_EQ(r[k].slopes(0), 5.0);
    if (k < k1) continue;
    const double bound = kKp0 + std::exp(-sigma * (r[k].t - r[k1 - 1].t)) * start + residual;
    ASSERT_LE(r[k].gains(0), bound * (1.0 + 1e-12)) << "t = " << r[k].t;
    late_bound = bound;
  }
  // Without leakage the same noise and disturbance drift k_p up past that bound
  // (k_p^3 grows like 3 gamma ∫ (k_p S)^2 dt, without end).
  AdaptiveMovingSmc<2> drifting(msd_law(0.0));
  const auto d = run_msd(drifting, duration, noise);
  EXPECT_GT(d.back().gains(0), 2.0 * late_bound);
  EXPECT_GT(d.back().gains(0), d[d.size() / 2].gains(0) + 5.0) << "still growing";
}

TEST(AdaptiveMovingSmcLeakage, SReachesTheResidualSetOfTheLeastGain) {
  // k_p >= k_p(0) throughout, so sampled with a zero-order hold
  //   |S_{k+1}| <= (1 - k_p T) |S_k| + D T + L T^2 / 2,
  // and |S| ends within (D + L T / 2) / k_p(0) once e^(-k_p(0) t) |S_0| has died (t > 2 s:
  // e^-40). With a large leakage k_p stays near k_p(0) and the residual is
  // most of that bound, so the bound is not vacuous.
  const double residual = (kD + kL * kT / 2.0) / kKp0;
  for (double sigma : {1.0, 200.0}) {
    AdaptiveMovingSmc<2> law(msd_law(sigma));
    const auto r = run_msd(law, 30.0, 0.0);
    double worst = 0.0;
    for (const auto& rec : r) {
      if (rec.t > 2.0) worst = std::max(worst, std::abs(rec.output.s));
    }
    EXPECT_LE(worst, residual) << "sigma = " << sigma;
    if (sigma > 100.0) {
      EXPECT_GT(worst, 0.6 * residual) << "near k_p(0) the bound is nearly reached";
    }
  }
}

// Anti-windup: a step the actuator cannot follow (|U| <= 30 on a reference that
// asks for ~70 m/s^2) saturates the loop. Without normalisation the loop
// chatters in and out of saturation at a period of 1-10 samples whatever is done
// while saturated: each unsaturated step's gamma S^2 dt with S ~ -6 raises k_p by
// ~7, which saturates the next step. With normalisation (|k_p'| <= gamma m^2 / 2)
// every mode enters and leaves saturation a few times only, none within 5
// samples of the previous toggle, and converges.
struct SaturationStats {
  int saturated_samples = 0;
  int toggles = 0;
  int fast_toggles = 0;
  double final_error = 0.0;
  double largest_kp = 0.0;
};

SaturationStats run_saturating(SaturatedAdaptation mode, double normalisation) {
  static const MassSpringDamper plant({});
  AdaptiveMovingSmcParameters<2> p;
  p.c_initial << 10.0;
  p.gamma_c << 5.0;
  p.c_min << 2.0;
  p.c_max << 50.0;
  p.c_bound << 100.0;
  p.theta_initial << 5.0, 0.0;
  p.gamma_theta << 200.0, 0.0;
  p.theta_max << 500.0, 0.0;
  p.leakage_c = 0.5;
  p.leakage_theta = 0.5;
  p.saturated_adaptation = mode;
  p.theta_normalisation = normalisation;
  p.common.u_max = 30.0;
  AdaptiveMovingSmc<2> law(p);
  ClosedLoopOptions options;
  options.duration_s = 6.0;
  options.measure_velocity = true;
  ClosedLoopSimulation<2, 2> sim(
      plant, [](double, const MassSpringDamper::State& x, double u) { return plant.state_derivative(x, u); },
      options);
  const TrajectoryKnot knots[] = {{0.0, 0.0, 0.0, 0.0, 0.0}, {0.3, 1.0, 0.0, 0.0, 0.0}, {7.0, 1.0, 0.0, 0.0, 0.0}};
  SepticHermiteTrajectory step;
  EXPECT_TRUE(step.assign(knots, 3).ok());
  const auto r = sim.run(law, step, MassSpringDamper::State(0.0, 0.0));
  SaturationStats st;
  int last_toggle = -1000;
  for (std::size_t k = 0; k < r.size(); ++k) {
    st.saturated_samples += r[k].output.saturated ? 1 : 0;
    st.largest_kp = std::max(st.largest_kp, r[k].gains(0));
    if (k > 0 && r[k].output.saturated != r[k - 1].output.saturated) {
      ++st.toggles;
      if (static_cast<int>(k) - last_toggle <= 5) ++st.fast_toggles;
      last_toggle = static_cast<int>(k);
    }
  }
  st.final_error = std::abs(r.back().state(0) - r.back().reference(0));
  return st;
}

TEST(AdaptiveMovingSmcSaturation, WithNormalisationEachModeConvergesWithoutALimitCycleOfSaturation) {
  for (auto mode : {SaturatedAdaptation::kFreeze, SaturatedAdaptation::kLeak, SaturatedAdaptation::kConditional}) {
    const SaturationStats st = run_saturating(mode, 0.5);
    const int m = static_cast<int>(mode);
    EXPECT_GT(st.saturated_samples, 50) << m << ": the step does saturate";
    EXPECT_LE(st.toggles, 6) << m;
    EXPECT_EQ(st.fast_toggles, 0) << m;
    EXPECT_LT(st.final_error, 1e-4) << m;
  }
  const SaturationStats paper = run_saturating(SaturatedAdaptation::kFreeze, 0.0);
  EXPECT_GT(paper.fast_toggles, 5) << "without normalisation: in and out of saturation every few samples";
}

// (a), (c) on the pneumatic control model: the committed controller file's law
// with leakage and normalisation, the paper-like trajectory and then a long hold,
// with sensor noise and a force disturbance. The estimates stay inside their box at
// every sample, on a box of damped surfaces (where the loop tracks) and on a wide one.
struct PneumaticRun {
  double worst_error_m = 0.0;
  bool inside = true;
};

PneumaticRun run_pneumatic(const AdaptiveMovingSmcParameters<3>& p, double duration) {
  const ControllerConfig config =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/cpp/tests/data/controller_fixture.toml");
  const auto knots = load_trajectory_knots(std::string(AMSMC_SOURCE_DIR) + "/config/trajectories/paper_like.toml");
  SepticHermiteTrajectory trajectory;
  EXPECT_TRUE(trajectory.assign(knots.data(), static_cast<int>(knots.size())).ok());
  const PneumaticControlModel model(config.model);
  ClosedLoopOptions options;
  options.duration_s = duration;
  options.velocity_filter_tau_s = config.velocity.tau_s;
  options.velocity_filter_order = config.velocity.order;
  const double mass = config.model.mass_kg;
  ClosedLoopSimulation<3, 4> sim(
      model,
      [&model, mass](double t, const PneumaticControlModel::State& x, double u) {
        PneumaticControlModel::State dx = model.state_derivative(x, u);
        dx(1) += (40.0 * std::sin(3.0 * t) + 15.0 * std::sin(17.0 * t)) / mass;  // N: unmodelled force
        return dx;
      },
      options);
  std::mt19937 rng(9);
  std::normal_distribution<double> gauss(0.0, 1.0);
  sim.set_measurement([rng, gauss](double, const PneumaticControlModel::State& x) mutable {
    PneumaticControlModel::State m = x;
    m(0) += 1e-5 * gauss(rng);   // m
    m(2) += 300.0 * gauss(rng);  // Pa
    m(3) += 300.0 * gauss(rng);
    return m;
  });
  PneumaticControlModel::State x0;
  const double pp = 4e5;
  const auto& m = config.model;
  x0 << 0.0, 0.0, pp,
      (m.piston_area_p_m2 * pp - (m.piston_area_p_m2 - m.piston_area_n_m2) * m.exhaust_pressure_pa) / m.piston_area_n_m2;
  AdaptiveMovingSmcParameters<3> q = p;
  q.common = config.amsmc.common;
  AdaptiveMovingSmc<3> law(q);
  const auto records = sim.run(law, trajectory, x0);
  PneumaticRun out;
  for (const auto& r : records) {
    const Eigen::Vector2d c = r.slopes;
    out.worst_error_m = std::max(out.worst_error_m, std::abs(r.state(0) - r.reference(0)));
    out.inside = out.inside && c.allFinite() && (c.array() >= p.c_min.array()).all() &&
                 (c.array() <= p.c_max.cwiseMin(p.c_bound).array()).all();
    out.inside = out.inside && r.gains(0) >= p.theta_min(0) && r.gains(0) <= p.theta_max(0) &&
                 r.gains(1) >= p.theta_min(1) && r.gains(1) <= p.theta_max(1) && r.gains.allFinite();
  }
  return out;
}

TEST(AdaptiveMovingSmcOnThePneumaticModel, EstimatesStayInTheirBoxUnderNoiseAndDisturbance) {
  const ControllerConfig config =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/cpp/tests/data/controller_fixture.toml");
  AdaptiveMovingSmcParameters<3> robust = config.amsmc;
  // A box whose every surface has zeta >= 140 / (2 sqrt(10000)) = 0.7.
  robust.c_min << 2500.0, 140.0;
  robust.c_max << 10000.0, 280.0;
  robust.gamma_theta << 100.0, 0.01;
  robust.leakage_c = 0.5;
  robust.leakage_theta = 0.5;
  robust.theta_normalisation = 10.0;
  robust.saturated_adaptation = SaturatedAdaptation::kLeak;
  const PneumaticRun r = run_pneumatic(robust, 40.0);
  EXPECT_TRUE(r.inside);
  EXPECT_LT(r.worst_error_m, 2e-3) << "it tracks";
  AdaptiveMovingSmcParameters<3> wide = robust;
  wide.c_min << 400.0, 10.0;  // the wide box: zeta down to 0.036
  EXPECT_TRUE(run_pneumatic(wide, 40.0).inside);
}

}  // namespace
}  // namespace amsmc
