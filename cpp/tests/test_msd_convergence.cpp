// The laws on the simple plant (a mass-spring-damper, n = 2) with a known
// matched disturbance |d| <= D, integrated here by RK4 at 1 kHz sampling:
// the Lyapunov claims of eqs. 10-12 and 21-27, in discrete time, and the
// closed-form residuals of backstepping and the passivity-based law.
#include <gtest/gtest.h>

#include <cmath>
#include <complex>
#include <functional>

#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/backstepping.hpp"
#include "amsmc/core/closed_loop_simulation.hpp"
#include "amsmc/core/mass_spring_damper.hpp"
#include "amsmc/core/passivity_based_control.hpp"
#include "amsmc/core/sliding_mode_laws.hpp"

namespace amsmc {
namespace {

constexpr double kT = 1e-3;     // sample period (s)
constexpr double kC = 5.0;      // surface S = c e + e' (1/s)
constexpr double kEta = 5.0;    // m/s^2
constexpr double kD = 2.0;      // disturbance bound (m/s^2), eta > D

using Records = std::vector<ClosedLoopRecord<2, 2>>;

// A reference y_d = 0.1 sin(2t), as a knot-free trajectory: only the first
// three derivatives are needed for n = 2, so it is sampled as septic knots.
SepticHermiteTrajectory sine_reference(double duration) {
  std::vector<TrajectoryKnot> knots;
  // 200 intervals: the septic's error on a sine is ~(w h)^8 / 8!, below 1e-10.
  const double h = (duration + 0.1) / 200.0;
  for (int i = 0; i <= 200; ++i) {
    const double t = i * h;
    knots.push_back({t, 0.1 * std::sin(2 * t), 0.2 * std::cos(2 * t), -0.4 * std::sin(2 * t),
                     -0.8 * std::cos(2 * t)});
  }
  SepticHermiteTrajectory tr;
  EXPECT_TRUE(tr.assign(knots.data(), static_cast<int>(knots.size())).ok());
  return tr;
}

double disturbance(double t, double bound) { return bound * (0.7 * std::sin(7.0 * t) + 0.3 * std::cos(23.0 * t)); }

Records run(ControlLaw<2>& law, double duration, double bound) {
  static const MassSpringDamper plant({});
  ClosedLoopOptions options;
  options.duration_s = duration;
  options.measure_velocity = true;  // the paper assumes x measured
  options.substeps = 20;
  ClosedLoopSimulation<2, 2> sim(
      plant, [bound](double t, const MassSpringDamper::State& x, double u) {
        return plant.state_derivative(x, u, disturbance(t, bound));
      }, options);
  const SepticHermiteTrajectory reference = sine_reference(duration);
  return sim.run(law, reference, MassSpringDamper::State(0.2, 0.0));
}

ClassicSmcParameters<2> smc_parameters() {
  ClassicSmcParameters<2> p;
  p.c << kC;
  p.eta = kEta;
  p.common.u_max = 1e3;  // not saturating: the theory has no saturation
  return p;
}

// Intra-sample growth of S' beyond the held value: U is held for T while x,
// y_d'' and d move. |d/dt (f + c e' - y_d'' + d)| <= L with, for this plant and
// reference, f' = -(k v + b a)/m ~ 10*0.6 + 1*8, c e'' ~ 5*8, y_d''' = 0.8,
// d' <= D (0.7*7 + 0.3*23) = 23.6: L = 100 m/s^3 is a safe bound. Over one
// sample it adds at most L T^2 / 2 to |Delta S|.
constexpr double kL = 100.0;

TEST(SmcOnMassSpringDamper, ReachesTheSurfaceInTheTimeEq12PredictsAndStaysInTheBand) {
  ClassicSmc<2> law(smc_parameters());
  const Records r = run(law, 4.0, kD);
  const double s0 = std::abs(r.front().output.s);
  // eq. 12 integrated: |S| falls at least at (eta - D), so it reaches the band by
  // t_reach <= |S0| / (eta - D), plus one sample of discretisation.
  const double t_reach = s0 / (kEta - kD) + kT;
  // Band: one held sample moves S by at most (eta + D) T + L T^2 / 2.
  const double band = (kEta + kD) * kT + kL * kT * kT / 2.0;
  double worst = 0.0;
  for (const auto& rec : r) {
    if (rec.t > t_reach) worst = std::max(worst, std::abs(rec.output.s));
  }
  EXPECT_LE(worst, band);
  EXPECT_GT(worst, 0.3 * (kEta - kD) * kT) << "the band is real chattering, not an idle loop";
}

TEST(SmcOnMassSpringDamper, LyapunovFunctionFallsAtTheRateOfEq12UntilTheBand) {
  ClassicSmc<2> law(smc_parameters());
  const Records r = run(law, 1.0, kD);
  const double band = (kEta + kD) * kT + kL * kT * kT / 2.0;
  int checked = 0;
  for (std::size_t k = 0; k + 1 < r.size(); ++k) {
    const double s = r[k].output.s, s_next = r[k + 1].output.s;
    if (std::abs(s) <= band) break;
    const double dv = 0.5 * s_next * s_next - 0.5 * s * s;
    // V_{k+1} - V_k = S dS + dS^2/2 with dS = -eta sgn(S) T + int d + O(L T^2):
    // the continuous bound -(eta - D)|S| T plus the two discretisation terms.
    const double bound = -(kEta - kD) * std::abs(s) * kT + std::abs(s) * kL * kT * kT / 2.0 +
                         0.5 * std::pow((kEta + kD) * kT + kL * kT * kT / 2.0, 2);
    EXPECT_LE(dv, bound) << "k = " << k;
    ++checked;
  }
  EXPECT_GT(checked, 50) << "the reaching phase should last many samples";
}

TEST(SmcOnMassSpringDamper, TrackingErrorGoesToTheBandOverC) {
  ClassicSmc<2> law(smc_parameters());
  const Records r = run(law, 6.0, kD);
  // On the band |c e + e'| <= W, e obeys a first-order filter: |e| -> W / c.
  const double band = (kEta + kD) * kT + kL * kT * kT / 2.0;
  double worst = 0.0;
  for (const auto& rec : r) {
    if (rec.t > 4.0) worst = std::max(worst, std::abs(rec.state(0) - rec.reference(0)));
  }
  EXPECT_LE(worst, band / kC * 1.05);  // 5 %: e^-(c (4 s - t_reach)) of the initial error, ~1e-7
  EXPECT_GT(std::abs(r.front().state(0) - r.front().reference(0)), 1000 * worst) << "it did converge";
}

AdaptiveMovingSmcParameters<2> amsmc_parameters() {
  AdaptiveMovingSmcParameters<2> p;
  p.c_initial << kC;
  p.gamma_c << 5.0;
  p.c_min << 1.0;
  p.c_max << 50.0;
  p.c_bound << 100.0;
  p.theta_initial << 1.0, 0.0;
  p.gamma_theta << 5000.0, 0.0;  // k_d fixed at 0 here: U_PD = k_p S (see the Lyapunov test)
  p.theta_min << 0.0, 0.0;
  p.theta_max << 2000.0, 0.0;
  p.theta_bound = 3000.0;
  p.s_dot_filter_tau_s = 0.002;
  p.common.u_max = 1e3;
  return p;
}

double rms_s(const Records& r, double from, double to) {
  double sum = 0.0;
  int n = 0;
  for (const auto& rec : r) {
    if (rec.t >= from && rec.t < to) {
      sum += rec.output.s * rec.output.s;
      ++n;
    }
  }
  return std::sqrt(sum / n);
}

// With k_d = 0 the closed loop on the surface is S' = -k_p S + d + (c - c_hat) e',
// so a persistent d leaves S as d filtered by 1/(s + k_p): for
// d = D (0.7 sin 7t + 0.3 cos 23t) its RMS is
//     D sqrt((0.7^2 / (49 + k_p^2) + 0.3^2 / (529 + k_p^2)) / 2),
// and since k_p keeps growing while S != 0 that residual keeps shrinking.
double predicted_rms_s(double bound, double kp) {
  return bound * std::sqrt((0.49 / (49.0 + kp * kp) + 0.09 / (529.0 + kp * kp)) / 2.0);
}

void expect_estimates_in_bounds(const Records& r) {
  const auto p = amsmc_parameters();
  for (const auto& rec : r) {
    ASSERT_GE(rec.slopes(0), p.c_min(0));
    ASSERT_LE(rec.slopes(0), p.c_max(0));
    ASSERT_GE(rec.gains(0), p.theta_min(0));
    ASSERT_LE(rec.gains(0), p.theta_max(0));
    ASSERT_LE(rec.gains.norm(), p.theta_bound);
  }
}

TEST(AmsmcOnMassSpringDamper, DrivesSToZeroWithoutDisturbance) {
  AdaptiveMovingSmc<2> law(amsmc_parameters());
  const Records r = run(law, 10.0, 0.0);
  expect_estimates_in_bounds(r);
  EXPECT_LT(rms_s(r, 9.0, 10.0), 1e-3 * rms_s(r, 0.0, 1.0));
}

TEST(AmsmcOnMassSpringDamper, UnderDisturbanceSShrinksAsTheAdaptedGainGrows) {
  AdaptiveMovingSmc<2> law(amsmc_parameters());
  const Records r = run(law, 20.0, kD);
  expect_estimates_in_bounds(r);
  const double early = rms_s(r, 0.0, 1.0), middle = rms_s(r, 9.0, 10.0), late = rms_s(r, 19.0, 20.0);
  EXPECT_LT(middle, 0.2 * early);
  EXPECT_LT(late, middle);
  // 10 %: k_p drifts within the window, c_hat != c adds a small e' term, and
  // the response to the 23 rad/s part is sampled at 1 kHz.
  EXPECT_NEAR(late, predicted_rms_s(kD, r.back().gains(0)), 0.1 * late);
}

TEST(AmsmcOnMassSpringDamper, LyapunovFunctionFallsOnceTheAdaptedGainDominatesTheDisturbance) {
  AdaptiveMovingSmc<2> law(amsmc_parameters());
  const Records r = run(law, 5.0, kD);
  int checked = 0;
  // Records hold the estimates after each step's adaptation, so step k used
  // those of record k - 1 (the initial ones for k = 0).
  const auto p = amsmc_parameters();
  for (std::size_t k = 0; k + 1 < r.size(); ++k) {
    const double s = r[k].output.s, s_next = r[k + 1].output.s;
    const double kp_used = k == 0 ? p.theta_initial(0) : r[k - 1].gains(0);
    const double c_used = k == 0 ? p.c_initial(0) : r[k - 1].slopes(0);
    const double u_pd = kp_used * s;  // k_d = 0
    const double margin = std::abs(u_pd) - kD;
    if (margin <= 0.0) continue;  // the adapted term does not dominate yet
    // As eq. 12 with eta replaced by |U_PD|: S'(t) = -U_PD + d + O(L (t - t_k)),
    // plus the moving surface: S_{k+1} uses c_hat_{k+1}, so it also moves by
    // (c_hat_{k+1} - c_hat_k) e_{k+1}.
    const double e_next = r[k + 1].state(0) - r[k + 1].reference(0);
    const double surface_move = std::abs((r[k].slopes(0) - c_used) * e_next);
    const double step = (std::abs(u_pd) + kD) * kT + kL * kT * kT / 2.0 + surface_move;
    const double bound = -margin * std::abs(s) * kT + std::abs(s) * (kL * kT * kT / 2.0 + surface_move) +
                         0.5 * step * step;
    EXPECT_LE(0.5 * s_next * s_next - 0.5 * s * s, bound) << "k = " << k;
    ++checked;
  }
  EXPECT_GT(checked, 50);
}

TEST(AmsmcOnMassSpringDamper, ADoubledDisturbanceStillConvergesWithLargerGains) {
  AdaptiveMovingSmc<2> nominal(amsmc_parameters()), doubled(amsmc_parameters());
  const Records a = run(nominal, 20.0, kD);
  const Records b = run(doubled, 20.0, 2.0 * kD);
  expect_estimates_in_bounds(b);
  EXPECT_LT(rms_s(b, 19.0, 20.0), 0.2 * rms_s(b, 0.0, 1.0));
  EXPECT_NEAR(rms_s(b, 19.0, 20.0), predicted_rms_s(2.0 * kD, b.back().gains(0)), 0.1 * rms_s(b, 19.0, 20.0));
  EXPECT_GT(b.back().gains(0), 1.2 * a.back().gains(0));
}

// ---- Backstepping and the passivity-based law on the same plant -------------
//
// Both cancel f with the model and leave a linear error system driven by d:
// P(p) e = d, with P from each law's design (written out here by hand). For
// d = D (0.7 sin 7t + 0.3 cos 23t) the steady state is therefore known in closed
// form, sample by sample, and the tests compare the run to it.
using Polynomial = std::function<std::complex<double>(std::complex<double>)>;

double predicted_error(const Polynomial& P, double bound, double t) {
  const std::complex<double> j(0.0, 1.0);
  return bound * (0.7 * std::imag(std::exp(j * 7.0 * t) / P(7.0 * j)) +
                  0.3 * std::real(std::exp(j * 23.0 * t) / P(23.0 * j)));
}

double amplitude_bound(const Polynomial& P, double bound) {
  const std::complex<double> j(0.0, 1.0);
  return bound * (0.7 / std::abs(P(7.0 * j)) + 0.3 / std::abs(P(23.0 * j)));
}

// The largest |e - e_predicted| after `from` s, relative to the predicted amplitude.
double worst_relative_deviation(const Records& r, const Polynomial& P, double bound, double from) {
  double worst = 0.0;
  for (const auto& rec : r) {
    if (rec.t < from) continue;
    const double e = rec.state(0) - rec.reference(0);
    worst = std::max(worst, std::abs(e - predicted_error(P, bound, rec.t)));
  }
  return worst / amplitude_bound(P, bound);
}

BacksteppingParameters<2> backstepping_parameters() {
  BacksteppingParameters<2> p;
  p.k << 5.0, 5.0;
  p.common.u_max = 1e3;
  return p;
}

// z_1 = e, z_2 = e' + k_1 e, z_2' = -z_1 - k_2 z_2 + d:
// e'' + (k_1 + k_2) e' + (1 + k_1 k_2) e = d.
std::complex<double> backstepping_polynomial(std::complex<double> p) { return p * p + 10.0 * p + 26.0; }

// Tolerance of the closed-form comparisons: U is held over each 1 ms sample
// while d, f and y_d'' move. The delay of T/2 costs ~omega T / 2 of the
// response (1.2 % at 23 rad/s, on its 6 % share of the amplitude), the held
// feed-forward y_d'' adds ~|y_d^(3)| T / 2 / P(0) = 1.5e-5 m (0.1 % of the
// 15-20 mm amplitudes); measured: 0.4 %. 2 % fails for any other P: a gain
// wrong by 10 % moves the response by 5-10 %.
constexpr double kHeldSampleTolerance = 0.02;

TEST(BacksteppingOnMassSpringDamper, ConvergesToTheClosedFormResidualOfTheDisturbance) {
  Backstepping<2> law(backstepping_parameters());
  const Records r = run(law, 10.0, kD);
  // The transient decays as e^(-5 t) (roots -5 +- 1j): e^-40 by 8 s.
  EXPECT_LT(worst_relative_deviation(r, backstepping_polynomial, kD, 8.0), kHeldSampleTolerance);
  EXPECT_GT(std::abs(r.front().state(0) - r.front().reference(0)), 5.0 * amplitude_bound(backstepping_polynomial, kD))
      << "it started well away from the residual";
}

TEST(BacksteppingOnMassSpringDamper, ErrorsStayInTheLyapunovBallAndTheRobustTermShrinksIt) {
  // V = |z|^2 / 2, V' <= -min k |z|^2 + |z_2| D: |z| is ultimately <= D / min k.
  // With rho >= D, V' <= -min k |z|^2 + 0.2785 rho eps: |z|^2 <= 0.2785 rho eps / min k.
  auto worst_z = [](const Records& r, double k1) {
    double worst = 0.0;
    for (const auto& rec : r) {
      if (rec.t < 8.0) continue;
      const double e = rec.state(0) - rec.reference(0), e_dot = rec.state(1) - rec.reference(1);
      worst = std::max(worst, std::hypot(e, e_dot + k1 * e));
    }
    return worst;
  };
  Backstepping<2> plain(backstepping_parameters());
  const double without = worst_z(run(plain, 10.0, kD), 5.0);
  EXPECT_LE(without, kD / 5.0);
  auto p = backstepping_parameters();
  p.rho = 1.5 * kD;
  p.epsilon = 0.05;
  Backstepping<2> robust(p);
  const double with = worst_z(run(robust, 10.0, kD), 5.0);
  // 2 %: the sampled tanh term (rho / eps T = 0.06 per sample) is a slightly weaker feedback.
  EXPECT_LE(with, 1.02 * std::sqrt(0.2785 * p.rho * p.epsilon / 5.0));
  EXPECT_LT(with, 0.6 * without) << "the robust term must tighten the bound it claims";
}

PassivityParameters passivity_parameters() {
  PassivityParameters p;
  p.lambda = 5.0;
  p.k_s = 8.0;
  p.common.u_max = 1e3;
  return p;
}

// s = e' + lambda e, s' = -k_s s + d:  (p + lambda)(p + k_s) e = d.
std::complex<double> passivity_polynomial(std::complex<double> p) { return (p + 5.0) * (p + 8.0); }

TEST(PassivityOnMassSpringDamper, ConvergesToTheClosedFormResidualOfTheDisturbance) {
  PassivityBasedControl<2> law(passivity_parameters());
  const Records r = run(law, 10.0, kD);
  // Slowest root -5: e^-40 of the initial error by 8 s.
  EXPECT_LT(worst_relative_deviation(r, passivity_polynomial, kD, 8.0), kHeldSampleTolerance);
}

TEST(PassivityOnMassSpringDamper, TheDissipationInequalityHoldsOverTheRun) {
  // H = s^2 / 2 and H' = s d - k_s s^2: over the run, H(T) - H(0) equals the
  // supplied energy int s d minus the dissipated int k_s s^2. Integrated here
  // by the trapezoid rule on the samples (d is known at every sample), the two
  // sides agree to the held-sample error: 1 % of the dissipated energy.
  PassivityBasedControl<2> law(passivity_parameters());
  const Records r = run(law, 4.0, kD);
  double supplied = 0.0, dissipated = 0.0;
  for (std::size_t k = 0; k + 1 < r.size(); ++k) {
    const double s0 = r[k].output.s, s1 = r[k + 1].output.s;
    supplied += 0.5 * kT * (s0 * disturbance(r[k].t, kD) + s1 * disturbance(r[k + 1].t, kD));
    dissipated += 0.5 * kT * 8.0 * (s0 * s0 + s1 * s1);
  }
  const double stored = 0.5 * r.back().output.s * r.back().output.s - 0.5 * r.front().output.s * r.front().output.s;
  EXPECT_NEAR(stored, supplied - dissipated, 0.01 * dissipated);
  EXPECT_LT(stored, 0.0) << "it started with stored energy and dissipated it";
  // Output strict passivity gives the L2 gain 1 / k_s from d to s on the late window.
  double s2 = 0.0, d2 = 0.0;
  for (const auto& rec : r) {
    if (rec.t < 2.0) continue;
    s2 += rec.output.s * rec.output.s;
    d2 += disturbance(rec.t, kD) * disturbance(rec.t, kD);
  }
  EXPECT_LE(std::sqrt(s2 / d2), 1.0 / 8.0);
}

}  // namespace
}  // namespace amsmc
