// The robust-adaptation options of AMSMC (docs/design/robust-extensions.md):
// the damped surface set, leakage, normalisation and the adaptation while
// saturated. Each claim is checked against an analytic bound, and each test
// also shows the property failing with its option off where that is the point.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <random>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/closed_loop_simulation.hpp"
#include "amsmc/core/damped_surface_set.hpp"
#include "amsmc/core/mass_spring_damper.hpp"

namespace amsmc {
namespace {

constexpr double kZetaMin = 0.7;
constexpr double kOmegaMin = 30.0;   // rad/s
constexpr double kOmegaMax = 140.0;  // rad/s

// The reference rig's slopes, with a box that allows almost no damping
// (c_2 / (2 sqrt(c_1)) down to 10 / 280 = 0.036): the box alone cannot bound zeta.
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
  p.dead_zone = 0.0;
  p.s_dot_filter_tau_s = 0.003;
  return p;
}

AdaptiveMovingSmcParameters<3> damped(AdaptiveMovingSmcParameters<3> p) {
  p.surface_set = SurfaceSet::kDamped;
  p.zeta_min = kZetaMin;
  p.omega_min_rad_s = kOmegaMin;
  p.omega_max_rad_s = kOmegaMax;
  return p;
}

DampedSurfaceSet reference_set() {
  const auto p = wide_box();
  return DampedSurfaceSet(kZetaMin, kOmegaMin, kOmegaMax, p.c_min, p.c_max.cwiseMin(p.c_bound), p.gamma_c);
}

// Rounding: every bound below holds to 1e-12, relative.
void expect_damped(const Eigen::Vector2d& c, const DampedSurfaceSet& set, const std::string& where) {
  ASSERT_TRUE(c.allFinite()) << where;
  ASSERT_GE(DampedSurfaceSet::damping(c), kZetaMin - 1e-12) << where << ": " << c.transpose();
  ASSERT_GE(DampedSurfaceSet::natural_frequency(c), set.omega_lo() * (1.0 - 1e-12)) << where;
  ASSERT_LE(DampedSurfaceSet::natural_frequency(c), set.omega_hi() * (1.0 + 1e-12)) << where;
  ASSERT_LE(c(1), 280.0 * (1.0 + 1e-12)) << where;
}

double metric_distance(const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Eigen::Vector2d& gamma) {
  return std::sqrt((a - b).cwiseAbs2().cwiseQuotient(gamma).sum());
}

TEST(DampedSurfaceSet, IsTheBoxCutByOneTangentInsideTheDampedSet) {
  const DampedSurfaceSet set = reference_set();
  EXPECT_NEAR(set.omega_lo(), kOmegaMin, 1e-12);
  EXPECT_NEAR(set.omega_hi(), kOmegaMax, 1e-12);
  EXPECT_NEAR(set.tangent_omega(), std::sqrt(kOmegaMin * kOmegaMax), 1e-12);
  ASSERT_EQ(set.vertex_count(), 4) << "the tangent cuts the lower corners off the box";
  for (int k = 0; k < set.vertex_count(); ++k) {
    const Eigen::Vector2d& v = set.vertex(k);
    expect_damped(v, set, "vertex " + std::to_string(k));
    // Convex, counter-clockwise: every turn is to the left.
    const Eigen::Vector2d a = set.vertex((k + 1) % set.vertex_count()) - v;
    const Eigen::Vector2d b = set.vertex((k + 2) % set.vertex_count()) - set.vertex((k + 1) % set.vertex_count());
    EXPECT_GT(a(0) * b(1) - a(1) * b(0), 0.0) << "vertex " << k;
  }
  // The lower boundary demands exactly zeta_min (rho + 1/rho) / 2: zeta_min at
  // the tangent point, 1.31 zeta_min at the ends of a 30-140 rad/s range.
  for (double w : {kOmegaMin, set.tangent_omega(), 100.0, kOmegaMax}) {
    const double c2 = 2.0 * set.least_damping(w) * w;
    EXPECT_TRUE(set.contains(Eigen::Vector2d(w * w, c2 * (1.0 + 1e-9)))) << w;
    EXPECT_FALSE(set.contains(Eigen::Vector2d(w * w, c2 * (1.0 - 1e-9)))) << w;
  }
  EXPECT_DOUBLE_EQ(set.least_damping(set.tangent_omega()), kZetaMin);
  EXPECT_NEAR(set.least_damping(kOmegaMax) / kZetaMin, (std::sqrt(140.0 / 30.0) + std::sqrt(30.0 / 140.0)) / 2.0,
              1e-12);
  EXPECT_FALSE(set.contains(Eigen::Vector2d(20.0 * 20.0, 100.0))) << "below omega_min";
  EXPECT_FALSE(set.contains(Eigen::Vector2d(150.0 * 150.0, 280.0))) << "above omega_max";
}

TEST(DampedSurfaceSet, RetractIsTheNearestPointInTheMetricOfTheLyapunovFunction) {
  const DampedSurfaceSet set = reference_set();
  const Eigen::Vector2d gamma = wide_box().gamma_c;
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> c1(-5000.0, 30000.0), c2(-100.0, 500.0);
  // Points of the set on a grid, to compare with.
  std::vector<Eigen::Vector2d> inside;
  for (double a = 800.0; a <= 19700.0; a += 100.0) {
    for (double b = 40.0; b <= 281.0; b += 1.0) {
      if (set.contains(Eigen::Vector2d(a, b))) inside.emplace_back(a, b);
    }
  }
  ASSERT_GT(inside.size(), 1000u);
  for (int i = 0; i < 300; ++i) {
    const Eigen::Vector2d x(c1(rng), c2(rng));
    const Eigen::Vector2d r = set.retract(x);
    ASSERT_TRUE(set.contains(r)) << x.transpose();
    if (set.contains(x)) {
      EXPECT_EQ(r, x);
      continue;
    }
    const double d = metric_distance(r, x, gamma);
    for (const auto& q : inside) {
      // Non-expansive towards every point of the set (what keeps V from growing)...
      ASSERT_LE(metric_distance(r, q, gamma), metric_distance(x, q, gamma) * (1.0 + 1e-9)) << x.transpose();
      // ...and nearest: no point of the grid is closer (1e-6: the 1e-9 shrink).
      ASSERT_GE(metric_distance(q, x, gamma), d * (1.0 - 1e-6)) << x.transpose() << " vs " << q.transpose();
    }
  }
  EXPECT_TRUE(set.retract(Eigen::Vector2d(std::nan(""), 1.0)).allFinite());
}

// (c) The set is never left, whatever the adaptation is fed: huge, tiny,
// non-finite regressors and steps, with every option on. The same sequence
// on the box lets zeta fall far below zeta_min: what the damped set is for.
double adversarial_minimum_damping(const AdaptiveMovingSmcParameters<3>& p, bool check_every_step) {
  AdaptiveMovingSmc<3> law(p);
  const DampedSurfaceSet set = reference_set();
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::uniform_int_distribution<int> kind(0, 9);
  double least = 1e9;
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
    if (check_every_step) {
      expect_damped(c, set, "step " + std::to_string(k));
      const Eigen::Vector2d th = law.adaptive_gains();
      EXPECT_TRUE(th.allFinite() && th(0) >= 0.0 && th(0) <= 150.0 && th(1) >= 0.0 && th(1) <= 0.5) << k;
      if (::testing::Test::HasFailure()) return least;
    }
    least = std::min(least, DampedSurfaceSet::damping(c));
  }
  return least;
}

TEST(AdaptiveMovingSmcDampedSet, IsNeverLeftUnderAdversarialUpdates) {
  auto p = damped(wide_box());
  p.gamma_c << 1e6, 1e4;
  p.leakage_c = 5.0;
  p.leakage_theta = 5.0;
  p.theta_normalisation = 10.0;
  p.c_normalisation = 1.0;
  const double least = adversarial_minimum_damping(p, true);
  EXPECT_GE(least, kZetaMin - 1e-12);
  EXPECT_LT(least, kZetaMin * 1.05) << "the updates did push against the damping bound";

  auto box = wide_box();
  box.gamma_c << 1e6, 1e4;
  EXPECT_LT(adversarial_minimum_damping(box, false), 0.2) << "the box alone lets zeta fall below zeta_min";
}

TEST(AdaptiveMovingSmcDampedSet, IsRefusedForOtherOrdersAndOutsideItsSet) {
  AdaptiveMovingSmcParameters<2> p2;
  p2.c_initial << 5.0;
  p2.gamma_c << 1.0;
  p2.c_min << 1.0;
  p2.c_max << 50.0;
  p2.c_bound << 100.0;
  p2.surface_set = SurfaceSet::kDamped;
  try {
    AdaptiveMovingSmc<2> law(p2);
    FAIL() << "accepted a damped set for n = 2";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("amsmc.surface_set = \"damped\" is defined for n = 3"), std::string::npos)
        << e.what();
    EXPECT_NE(std::string(e.what()).find("got n = 2"), std::string::npos) << e.what();
  }
  struct Case {
    const char* expected;
    void (*mutate)(AdaptiveMovingSmcParameters<3>&);
  };
  const Case cases[] = {
      {"amsmc.c_initial must lie in the damped set", [](auto& p) { p.c_initial << 4900.0, 80.0; }},  // zeta 0.57
      {"amsmc.zeta_min must be > 0, got -0.5", [](auto& p) { p.zeta_min = -0.5; }},
      {"amsmc.omega_max_rad_s must be > amsmc.omega_min_rad_s = 30, got 20", [](auto& p) { p.omega_max_rad_s = 20.0; }},
      {"amsmc.gamma_c[1] must be > 0 with amsmc.surface_set = \"damped\"", [](auto& p) { p.gamma_c(1) = 0.0; }},
      {"amsmc.zeta_min = 5 leaves no surface", [](auto& p) { p.zeta_min = 5.0; p.c_initial << 4900.0, 280.0; }},
      {"amsmc.leakage_theta must be >= 0, got -1", [](auto& p) { p.leakage_theta = -1.0; }},
      {"amsmc.theta_normalisation must be >= 0, got nan", [](auto& p) { p.theta_normalisation = std::nan(""); }},
  };
  for (const Case& c : cases) {
    auto p = damped(wide_box());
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

// (a), (c) on the pneumatic control model: the committed controller file with
// the damped set, leakage and normalisation, the paper-like trajectory and then
// a long hold, with sensor noise and a force disturbance. The estimates stay
// inside their sets at every sample; the same run on the wide box takes zeta
// far below zeta_min (eq. 17 lowers c_2 on a rig with sensor delay and spool lag).
struct PneumaticRun {
  double least_damping = 1e9;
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
    out.least_damping = std::min(out.least_damping, DampedSurfaceSet::damping(c));
    out.worst_error_m = std::max(out.worst_error_m, std::abs(r.state(0) - r.reference(0)));
    if (p.surface_set == SurfaceSet::kDamped) {
      out.inside = out.inside && DampedSurfaceSet::damping(c) >= p.zeta_min - 1e-12 &&
                   std::sqrt(c(0)) >= p.omega_min_rad_s * (1.0 - 1e-12) &&
                   std::sqrt(c(0)) <= p.omega_max_rad_s * (1.0 + 1e-12) && c(1) <= p.c_max(1) * (1.0 + 1e-12);
    }
    out.inside = out.inside && r.gains(0) >= p.theta_min(0) && r.gains(0) <= p.theta_max(0) &&
                 r.gains(1) >= p.theta_min(1) && r.gains(1) <= p.theta_max(1) && r.gains.allFinite();
  }
  return out;
}

TEST(AdaptiveMovingSmcOnThePneumaticModel, EstimatesStayInTheDampedSetUnderNoiseAndDisturbance) {
  const ControllerConfig config =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/cpp/tests/data/controller_fixture.toml");
  AdaptiveMovingSmcParameters<3> box = config.amsmc;
  box.c_min << 400.0, 10.0;  // the wide box: zeta down to 0.036
  box.gamma_theta << 100.0, 0.01;
  AdaptiveMovingSmcParameters<3> robust = box;
  robust.surface_set = SurfaceSet::kDamped;
  robust.zeta_min = kZetaMin;
  robust.omega_min_rad_s = 50.0;
  robust.omega_max_rad_s = 100.0;
  robust.leakage_c = 0.5;
  robust.leakage_theta = 0.5;
  robust.theta_normalisation = 10.0;
  robust.saturated_adaptation = SaturatedAdaptation::kLeak;
  const PneumaticRun r = run_pneumatic(robust, 40.0);
  EXPECT_TRUE(r.inside);
  EXPECT_GE(r.least_damping, kZetaMin - 1e-12);
  EXPECT_LT(r.worst_error_m, 2e-3) << "it tracks";
  const PneumaticRun b = run_pneumatic(box, 40.0);
  EXPECT_TRUE(b.inside);
  EXPECT_LT(b.least_damping, 0.5 * kZetaMin) << "on the box eq. 17 takes the damping down";
}

// A held reference with a constant disturbance d0: without the integral term the
// PD part holds S at d0 / k_p, so e settles at d0 / (k_p c_1); with it, S' = 0 at
// rest forces e = 0 and z carries the disturbance (c_0 z = d0 / k_p at rest).
std::vector<ClosedLoopRecord<2, 2>> run_held(AdaptiveMovingSmc<2>& law, double d0, double duration) {
  ClosedLoopSimulation<2, 2> sim = msd_simulation(duration, [d0](double) { return d0; });
  std::vector<TrajectoryKnot> knots{{0.0, 0.1, 0.0, 0.0, 0.0}, {duration + 1.0, 0.1, 0.0, 0.0, 0.0}};
  SepticHermiteTrajectory held;
  EXPECT_TRUE(held.assign(knots.data(), static_cast<int>(knots.size())).ok());
  return sim.run(law, held, MassSpringDamper::State(0.1, 0.0));
}

AdaptiveMovingSmcParameters<2> held_law(double integral_gain, double limit = 10.0) {
  AdaptiveMovingSmcParameters<2> p = msd_law(0.0);
  p.gamma_theta << 0.0, 0.0;  // fixed k_p: the integral term alone makes the difference
  p.integral_gain = integral_gain;
  p.integral_limit = limit;
  return p;
}

TEST(AdaptiveMovingSmcIntegral, RemovesTheStaticErrorOfAConstantDisturbance) {
  const double d0 = 2.0, c1 = 5.0, duration = 20.0;
  AdaptiveMovingSmc<2> plain(held_law(0.0));
  const auto a = run_held(plain, d0, duration);
  // The analytic offset without it (the sign: the disturbance pushes y up).
  EXPECT_NEAR(a.back().state(0) - 0.1, d0 / (kKp0 * c1), 1e-3 * d0 / (kKp0 * c1));
  AdaptiveMovingSmc<2> integral(held_law(4.0));  // p^2 + 5 p + 4: roots -1 and -4, settled in 20 s
  const auto b = run_held(integral, d0, duration);
  EXPECT_LT(std::abs(b.back().state(0) - 0.1), 1e-4 * d0 / (kKp0 * c1));
  EXPECT_NEAR(4.0 * integral.error_integral(), d0 / kKp0, 1e-3 * d0 / kKp0) << "c_0 z balances the disturbance";
}

TEST(AdaptiveMovingSmcIntegral, IsBoundedByItsLimitAndHeldWhileSaturated) {
  // A disturbance the limit cannot balance: c_0 z stops at the limit, and e keeps the rest.
  const double d0 = 2.0, limit = 0.02;  // d0 / k_p = 0.1 > limit
  AdaptiveMovingSmc<2> law(held_law(4.0, limit));
  const auto r = run_held(law, d0, 20.0);
  EXPECT_NEAR(std::abs(4.0 * law.error_integral()), limit, 1e-12);
  EXPECT_NEAR(r.back().state(0) - 0.1, (d0 / kKp0 - limit) / 5.0, 1e-3);
  // Saturated every step: z never moves.
  AdaptiveMovingSmcParameters<2> p = held_law(4.0);
  p.common.u_max = 1e-6;
  AdaptiveMovingSmc<2> saturated(p);
  run_held(saturated, d0, 2.0);
  EXPECT_EQ(saturated.error_integral(), 0.0);
}

TEST(AdaptiveMovingSmcIntegral, IsRefusedWhereItWouldLeaveTheSurfaceNonHurwitz) {
  AdaptiveMovingSmcParameters<3> p = wide_box();
  p.integral_gain = 1.01 * p.c_min(0) * p.c_min(1);
  try {
    AdaptiveMovingSmc<3> law(p);
    FAIL() << "an integral gain above c_min_1 c_min_2 must be refused";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find("amsmc.integral_gain"), std::string::npos) << error.what();
  }
  p.integral_gain = 0.99 * p.c_min(0) * p.c_min(1);
  EXPECT_NO_THROW(AdaptiveMovingSmc<3> law(p));
  p.integral_limit = 0.0;
  EXPECT_THROW(AdaptiveMovingSmc<3> law(p), std::invalid_argument);
}

}  // namespace
}  // namespace amsmc
