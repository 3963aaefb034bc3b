// The SISO library's laws (make_siso_law, siso_law_config.hpp): at order 3 a law read
// from the controller file's table is the controller's own law (the same command, bit
// for bit, as make_law's on the same file), and at every order 1..4 a step of every
// law allocates nothing, with the global allocator instrumented.
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "amsmc/config/siso_law_config.hpp"
#include "amsmc/settings/toml_reader.hpp"

#include "counting_allocator.hpp"

namespace amsmc {
namespace {

const std::string kReference = std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml";

TEST(SisoLaws, AtOrderThreeTheControllerFilesTableGivesTheControllersLaw) {
  const ControllerConfig config = load_controller_config(kReference);
  const toml::table doc = parse_toml_file(kReference);
  const PneumaticControlModel model(config.model);
  const std::pair<const char*, const char*> laws[] = {{"smc", "smc"},
                                                      {"smc_boundary", "smc-boundary"},
                                                      {"super_twisting", "super-twisting"},
                                                      {"amsmc_paper", "amsmc-paper"},
                                                      {"amsmc", "amsmc"},
                                                      {"backstepping", "backstepping"}};
  for (const auto& [table, name] : laws) {
    auto siso = make_siso_law<3>(table, doc, kReference);
    auto controller = make_law(config, name);
    ASSERT_STREQ(siso->name(), controller->name());
    PneumaticControlModel::State x;
    x << 0.0, 0.0, 4.0e5, 4.3e5;
    for (int k = 0; k < 3000; ++k) {
      const double t = k * 1e-3;
      x(0) = 0.05 * std::sin(3 * t);
      x(1) = 0.15 * std::cos(3 * t);
      const auto terms = model.evaluate(x);
      const ControlOutput a = siso->compute(terms, Reference<3>::Zero(), 1e-3);
      const ControlOutput b = controller->compute(terms, Reference<3>::Zero(), 1e-3);
      ASSERT_EQ(a.u, b.u) << table << " at step " << k;
      ASSERT_EQ(a.s, b.s) << table << " at step " << k;
    }
  }
}

/// A law table of order N for every SISO law: slopes of (p + 10)^(n-1).
template <int N>
std::string tables() {
  std::string c = "[", gamma = "[", lo = "[", hi = "[", k = "[";
  for (int i = 0; i < N - 1; ++i) {
    double binom = 1.0;
    for (int j = 0; j < i; ++j) binom = binom * (N - 1 - j) / (j + 1);
    const double ci = binom * std::pow(10.0, N - 1 - i);  // coefficient of p^i in (p + 10)^(n-1)
    const std::string sep = i ? ", " : "";
    c += sep + std::to_string(ci), gamma += sep + "50.0", lo += sep + std::to_string(0.9 * ci);
    hi += sep + std::to_string(1.1 * ci);
  }
  for (int i = 0; i < N; ++i) k += std::string(i ? ", " : "") + "5.0";
  c += "]", gamma += "]", lo += "]", hi += "]", k += "]";
  return "[controller]\nu_max_v = 5.0\n"
         "[smc]\nc = " + c + "\neta = 2.0\n"
         "[smc_boundary]\nc = " + c + "\neta = 2.0\nboundary_width = 0.1\n"
         "[super_twisting]\nc = " + c + "\nlambda = 2.0\nalpha = 3.0\n"
         "[amsmc_paper]\nc_initial = " + c + "\ngamma_c = " + gamma + "\nc_min = " + lo + "\nc_bound = " + hi +
         "\ntheta_initial = [10.0, 0.0]\ngamma_k = 500.0\ntheta_bound = 40.0\ns_dot_filter_tau_s = 0.002\n"
         "[amsmc]\nc_initial = " + c + "\ngamma_c = " + gamma + "\nc_min = " + lo + "\nc_max = " + hi +
         "\nc_bound = " + hi + "\ntheta_initial = [10.0, 0.0]\ngamma_theta = [500.0, 500.0]\n"
         "theta_min = [0.0, 0.0]\ntheta_max = [40.0, 1.0]\ntheta_bound = 40.0\n"
         "s_dot_filter_tau_s = 0.002\nleakage_c = 0.5\n"
         "[backstepping]\nk = " + k + "\nrho = 1.0\n";
}

template <int N>
void steps_allocate_nothing() {
  const toml::table doc = parse_toml_text(tables<N>(), "<order " + std::to_string(N) + ">");
  for (const std::string& table : siso_law_tables()) {
    auto law = make_siso_law<N>(table, doc, "<test>");
    AffineTerms<N> terms;
    Reference<N> reference = Reference<N>::Zero();
    double sum = 0.0;
    int saturated = 0;
    g_allocations = 0;
    g_counting = true;
    for (int k = 0; k < 3000; ++k) {
      const double t = k * 1e-3;
      for (int i = 0; i < N; ++i) terms.output(i) = 0.3 * std::pow(3.0, i) * std::sin(3 * t + i * M_PI / 2);
      terms.f = 0.5 * std::sin(t);
      terms.g_positive = terms.g_negative = 2.0;
      const ControlOutput out = law->compute(terms, reference, 1e-3);
      sum += out.u;
      saturated += out.saturated ? 1 : 0;
    }
    g_counting = false;
    EXPECT_EQ(g_allocations.load(), 0) << table << " of order " << N << " (sum " << sum << ")";
    EXPECT_TRUE(std::isfinite(sum)) << table << " of order " << N;
  }
}

TEST(SisoLaws, AStepOfEveryLawOfEveryOrderAllocatesNothing) {
  g_allocations = 0;
  g_counting = true;
  void* volatile p = ::operator new(16);  // the counter sees an allocation, so the test can fail
  ::operator delete(p);
  g_counting = false;
  ASSERT_EQ(g_allocations.load(), 1);
  steps_allocate_nothing<1>();
  steps_allocate_nothing<2>();
  steps_allocate_nothing<3>();
  steps_allocate_nothing<4>();
}

TEST(SisoLaws, ABadValueIsRefusedAtItsLineAsTheControllerRefusesIt) {
  const toml::table doc = parse_toml_text("[smc]\nc = [4.0]\neta = -1.0\n", "x.toml");
  try {
    (void)make_siso_law<2>("smc", doc, "x.toml");
    FAIL() << "eta = -1 was taken";
  } catch (const ConfigError& e) {
    EXPECT_STREQ(e.what(), "x.toml:3:7: smc.eta must be > 0 y/s^2, got -1.0");
  }
}

}  // namespace
}  // namespace amsmc
