// The controller configuration: the committed file loads, and every invalid
// file or value is refused with a message naming the key and the value.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <regex>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/config/parameter_keys.hpp"

namespace amsmc {
namespace {

const std::string kReference = std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml";
// Stable lines and values for the refusal and option tests (the shipped gains move with each tuning).
const std::string kFixture = std::string(AMSMC_SOURCE_DIR) + "/cpp/tests/data/controller_fixture.toml";

std::string read(const std::string& path) {
  std::ifstream in(path);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// The fixture file with one `key = value` line (in its table) replaced.
std::string with_line(const std::string& pattern, const std::string& replacement) {
  const std::string text = read(kFixture);
  const std::string out = std::regex_replace(text, std::regex(pattern), replacement,
                                             std::regex_constants::format_first_only);
  EXPECT_TRUE(out != text) << "pattern not found: " << pattern;
  const auto path = std::filesystem::temp_directory_path() /
                    ("amsmc_config_" + std::to_string(std::hash<std::string>{}(pattern + replacement)) + ".toml");
  std::ofstream(path) << out;
  return path.string();
}

TEST(ControllerConfig, TheCommittedReferenceFileLoads) {
  for (const std::string& file : {kReference, kFixture}) {
    const ControllerConfig c = load_controller_config(file);
    EXPECT_EQ(c.model.mass_kg, 17.0) << file;
    EXPECT_NO_THROW(PneumaticControlModel{c.model});
    for (const std::string& law : law_names()) EXPECT_STREQ(make_law(c, law)->name(), law.c_str()) << file;
  }
  EXPECT_EQ(load_controller_config(kFixture).smc.eta, 50.0);  // the paper's eta, as the fixture keeps it
}

struct BadFile {
  const char* pattern;
  const char* replacement;
  const char* expected;
};
class ControllerConfigRefuses : public ::testing::TestWithParam<BadFile> {};

TEST_P(ControllerConfigRefuses, NamingTheKeyAndTheValue) {
  const std::string path = with_line(GetParam().pattern, GetParam().replacement);
  try {
    (void)load_controller_config(path);
    FAIL() << "accepted " << path;
  } catch (const ConfigError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(path), std::string::npos) << what;
    EXPECT_NE(what.find(GetParam().expected), std::string::npos) << what;
  }
}

INSTANTIATE_TEST_SUITE_P(
    Table, ControllerConfigRefuses,
    ::testing::Values(
        BadFile{R"(law = "amsmc")", R"(law = "pid")",
                R"(:13:7: controller.law must be "smc", "smc-boundary", "super-twisting", "amsmc", "amsmc-paper", )"
                R"("backstepping" or "passivity", got "pid")"},
        BadFile{R"(c_bound = \[39200\.0, 560\.0\]( +# M_c of eq\. 29: the box))", "c_bound = [39200.0, 10.0]$1",
                "amsmc_paper.c_bound[1] must be > amsmc_paper.c_min[1] = 35, got 10"},
        BadFile{R"(c_initial = \[4900\.0, 140\.0\]( +# c_hat_1 \(1/s\^2\), c_hat_2 \(1/s\) at start\n))",
                "c_initial = [4900.0, -1.0]$1", "amsmc_paper.c_initial[1] must be > 0 1/s, got -1.0"},
        BadFile{R"(gamma_k = 100\.0)", "gamma_k = -100.0", "amsmc_paper.gamma_k must be > 0, got -100.0"},
        BadFile{R"(gamma_k = 100\.0[^\n]*)", "", "missing key amsmc_paper.gamma_k"},
        BadFile{R"((\[backstepping\]\n[^\[]*?)k = \[[^\]]*\])", "$1k = [40.0, -5.0, 40.0]",
                "backstepping.k[1] must be > 0 1/s, got -5.0"},
        BadFile{R"((\[backstepping\]\n[^\[]*?)k = \[[^\]]*\])", "$1k = [40.0, 40.0]",
                "backstepping.k must be an array of 3 numbers"},
        BadFile{R"(rho = [^\n]*)", "rho = -1.0", "backstepping.rho must be >= 0 m/s^3, got -1.0"},
        BadFile{R"(epsilon = [^\n]*)", "epsilon = 0.0", "backstepping.epsilon must be > 0 m/s^2, got 0.0"},
        BadFile{R"(gamma = [^\n]*)", "gamma = 0.0", "passivity.gamma must be > 0 1/s^2, got 0.0"},
        BadFile{R"(k_s = [^\n]*)", "k_s = -2.0", "passivity.k_s must be > 0 1/s, got -2.0"},
        BadFile{R"(k_z = [^\n]*)", "", "missing key passivity.k_z"},
        BadFile{R"(eta = 50\.0 )", "eta = -50.0 ", ":89:7: smc.eta must be > 0 m/s^3, got -50.0"},
        BadFile{R"(gamma_c = \[[^\]]*\])", "gamma_c = [1.0, -3.0]", "amsmc.gamma_c[1] must be >= 0, got -3.0"},
        BadFile{R"((\[smc\]\n[^\[]*?)c = \[[^\]]*\])", "$1c = [1600.0, -80.0]", "smc.c[1] must be > 0 1/s, got -80.0"},
        BadFile{R"(c_min = \[[^\]]*\])", "c_min = [400.0]", "amsmc.c_min must be an array of 2 numbers (1/s^2, 1/s), each > 0, got [ 400.0 ]"},
        BadFile{R"(theta_max = \[[^\]]*\])", "theta_max = [2000.0, \"big\"]",
                "amsmc.theta_max[1] must be a number, got \"big\""},
        BadFile{R"(mass_kg = [^\n]*)", "mass_kg = 0.0", ":19:11: model.mass_kg must be > 0 kg, got 0.0"},
        BadFile{R"(phi_kg_per_s = \[[^\]]*\])", "phi_kg_per_s = [1.0, 2.0, 3.0]",
                "model.valve.phi_kg_per_s must be an array of 6 numbers"},
        BadFile{R"(boundary_width = [^\n]*)", "", "missing key smc_boundary.boundary_width"},
        BadFile{R"(\[smc\])", "[smc", "Error while parsing table header"},
        BadFile{R"(theta_max = \[150\.0, 0\.5\] )", "theta_max = [150.0, 0.5]\nsaturated_adaptation = \"always\" ",
                R"(amsmc.saturated_adaptation must be "freeze", "leak" or "conditional", got "always")"},
        BadFile{R"(theta_max = \[150\.0, 0\.5\] )", "theta_max = [150.0, 0.5]\nleakage_c = -1.0 ", "amsmc.leakage_c must be >= 0 1/s, got -1.0"},
        BadFile{R"(theta_max = \[150\.0, 0\.5\] )", "theta_max = [150.0, 0.5]\ntheta_normalisation = \"big\" ",
                "amsmc.theta_normalisation must be a number (units of Psi), got \"big\""},
        BadFile{R"(theta_max = \[150\.0, 0\.5\] )", "theta_max = [150.0, 0.5]\ndisturbance_observer_rad_s = 600.0 ",
                "amsmc.disturbance_observer_rad_s must be in [0, 500] rad/s, got 600.0"},
        BadFile{R"(theta_max = \[150\.0, 0\.5\] )", "theta_max = [150.0, 0.5]\ndisturbance_observer_rad_s = 60.0\n"
                "disturbance_observer_limit = -1.0 ", "amsmc.disturbance_observer_limit must be > 0"},
        BadFile{R"(theta_max = \[150\.0, 0\.5\] )", "theta_max = [150.0, 0.5]\ndisturbance_observer_limit = 0.0 ",
                "amsmc.disturbance_observer_limit must be > 0 m/s^2, got 0.0"},
        // A key the robust law does not have is refused by name, as any unknown key is.
        BadFile{R"(theta_max = \[150\.0, 0\.5\] )", "theta_max = [150.0, 0.5]\ndead_zone = 0.1 ", "unknown key amsmc.dead_zone = 0.1"},
        BadFile{R"(theta_max = \[150\.0, 0\.5\] )", "theta_max = [150.0, 0.5]\nsurface_set = \"damped\" ", "unknown key amsmc.surface_set"},
        BadFile{R"(\[estimator\])", "[estimator]\ndead_time_bandwidth_product = 1.3",
                "unknown key estimator.dead_time_bandwidth_product = 1.3"},
        BadFile{R"(\[estimator\])", "[estimator]\ninertia_ratio_max = 0.5",
                "estimator.inertia_ratio_max must be >= 1, got 0.5"},
        BadFile{R"(\[estimator\])", "[estimator]\ninertia_filter_hz = -15.0",
                "estimator.inertia_filter_hz must be > 0 Hz, got -15.0"},
        BadFile{R"(\[estimator\])", "[estimator]\ndead_time_min_updates = 1.5",
                "estimator.dead_time_min_updates"},
        BadFile{R"(\[estimator\])", "[estimator]\ndead_time = \"yes\"", "estimator.dead_time"},
        BadFile{R"(\[estimator\])", "[estimator]\noscillation_backoff_step = 1.2",
                "estimator.oscillation_backoff_step must be in (0, 1), got 1.2"},
        BadFile{R"(\[estimator\])", "[estimator]\noscillation_backoff_floor = 0.0",
                "estimator.oscillation_backoff_floor must be in (0, 1], got 0"},
        BadFile{R"(\[estimator\])", "[estimator]\noscillation_reversals = 0.5",
                "estimator.oscillation_reversals must be > 1"},
        BadFile{R"(\[estimator\])", "[estimator]\noscillation_memory_s = -1.0",
                "estimator.oscillation_memory_s must be > 0 s, got -1.0"},
        BadFile{R"(\[estimator\])", "[estimator]\noscillation_backoff = 1", "estimator.oscillation_backoff"},
        // Refusals of the core's constructors (conditions across keys), named by the file's keys
        // and found at the value of the first.
        BadFile{R"(c_max = \[19600\.0, 280\.0\])", "c_max = [19600.0, 20.0]",
                ":106:9: amsmc.c_max[1] must be > amsmc.c_min[1] = 35, got 20"},
        BadFile{R"(supply_pressure_pa = 700000\.0)", "supply_pressure_pa = 50000.0",
                ":29:22: model.supply_pressure_pa must be > model.exhaust_pressure_pa = 100000, got 50000"},
        BadFile{R"(\[estimator\])", "[estimator]\ninertia_ratio_initial = 0.3",
                ":72:25: estimator.inertia_ratio_initial must be in [estimator.inertia_ratio_min, "
                "estimator.inertia_ratio_max] = [0.4, 1], got 0.3"}));

// The core's names become the file's keys word by word: an index and a full stop stay, a
// word that makes no key (or is a key already, or a number) is left as it is, and an
// alias wins over the prefixes.
TEST(ParameterKeys, TheCoresNamesBecomeTheFilesKeys) {
  const auto is_key = [](const std::string& k) {
    return k == "amsmc.c_max" || k == "amsmc.c_min" || k == "controller.u_max_v" || k == "estimator.oscillation_backoff_step";
  };
  const ParameterKeys amsmc{{"amsmc."}, {{"u_max", "controller.u_max_v"}}};
  EXPECT_EQ(with_file_keys("c_max[1] must be > c_min[1] = 20, got 10", amsmc, is_key),
            "amsmc.c_max[1] must be > amsmc.c_min[1] = 20, got 10");
  EXPECT_EQ(with_file_keys("c_min/c_max must bound a box, got c_min = [1e-05, 2].", amsmc, is_key),
            "amsmc.c_min/amsmc.c_max must bound a box, got amsmc.c_min = [1e-05, 2].");
  EXPECT_EQ(with_file_keys("u_max must be > 0, got 0; amsmc.c_min stays", amsmc, is_key),
            "controller.u_max_v must be > 0, got 0; amsmc.c_min stays");
  const ParameterKeys backoff{{"estimator.oscillation_", "estimator.oscillation_backoff_"}, {}};
  EXPECT_EQ(with_file_keys("step must be in (0, 1), got 1.2", backoff, is_key),
            "estimator.oscillation_backoff_step must be in (0, 1), got 1.2");
  EXPECT_EQ(with_file_keys("", backoff, is_key), "");
}

TEST(ControllerConfig, TheInertiaEstimatorIsOffByDefaultAndOnInTheShippedController) {
  EXPECT_FALSE(load_controller_config(kFixture).inertia.enabled);
  const ControllerConfig shipped = load_controller_config(kReference);
  EXPECT_TRUE(shipped.inertia.enabled);
  EXPECT_EQ(shipped.inertia.ratio_max, 1.0) << "never heavier than the model";
}

TEST(ControllerConfig, TheDeadTimeEstimatorIsOffByDefaultAndOnInTheShippedController) {
  const ControllerConfig fixture = load_controller_config(kFixture);
  EXPECT_FALSE(fixture.dead_time.enabled);
  const ControllerConfig shipped = load_controller_config(kReference);
  EXPECT_TRUE(shipped.dead_time.enabled);
  EXPECT_EQ(shipped.dead_time.min_updates, 200);
  EXPECT_EQ(shipped.dead_time.initial_s, 0.0) << "no dead time until the rig has shown it";
}

TEST(ControllerConfig, TheOscillationBackoffIsOffByDefaultAndOnInTheShippedController) {
  EXPECT_FALSE(load_controller_config(kFixture).backoff.enabled);
  const ControllerConfig shipped = load_controller_config(kReference);
  EXPECT_TRUE(shipped.backoff.enabled);
  EXPECT_EQ(shipped.backoff.reversals, 6.0);
  EXPECT_EQ(shipped.backoff.memory_s, 0.5);
  EXPECT_EQ(shipped.backoff.step, 0.8);
  EXPECT_EQ(shipped.backoff.floor, shipped.inertia.ratio_min) << "no lower than the inertia estimator may go";
}

TEST(ControllerConfig, TheRobustAdaptationOptionsAreOffByDefaultAndLoad) {
  const ControllerConfig reference = load_controller_config(kFixture);  // a file without them
  EXPECT_EQ(reference.amsmc.leakage_c, 0.0);
  EXPECT_EQ(reference.amsmc.leakage_theta, 0.0);
  EXPECT_EQ(reference.amsmc.theta_normalisation, 0.0);
  EXPECT_EQ(reference.amsmc.c_normalisation, 0.0);
  EXPECT_EQ(reference.amsmc.saturated_adaptation, SaturatedAdaptation::kFreeze);
  EXPECT_EQ(reference.amsmc.disturbance_observer_rad_s, 0.0);
  const std::string path = with_line(
      R"(theta_max = \[150\.0, 0\.5\] )",
      "theta_max = [150.0, 0.5]\n"
      "leakage_c = 1.5\nleakage_theta = 2.5\ntheta_normalisation = 10.0\nc_normalisation = 0.5\n"
      "saturated_adaptation = \"conditional\"\ndisturbance_observer_rad_s = 45.0\ndisturbance_observer_limit = 3.0 ");
  const ControllerConfig c = load_controller_config(path);
  EXPECT_EQ(c.amsmc.disturbance_observer_rad_s, 45.0);
  EXPECT_EQ(c.amsmc.disturbance_observer_limit, 3.0);
  EXPECT_EQ(c.amsmc.leakage_c, 1.5);
  EXPECT_EQ(c.amsmc.leakage_theta, 2.5);
  EXPECT_EQ(c.amsmc.theta_normalisation, 10.0);
  EXPECT_EQ(c.amsmc.c_normalisation, 0.5);
  EXPECT_EQ(c.amsmc.saturated_adaptation, SaturatedAdaptation::kConditional);
}

TEST(ControllerConfig, AFixedSurfaceLawMayHaveItsOwnSlopesOrTheCommonOnes) {
  const ControllerConfig reference = load_controller_config(kFixture);
  std::string path = with_line(R"((\[smc\]\n[^\[]*?)c = \[[^\]]*\])", "$1c = [100.0, 20.0]");
  ControllerConfig c = load_controller_config(path);
  EXPECT_EQ(c.smc.c, Eigen::Vector2d(100.0, 20.0));
  EXPECT_EQ(c.smc_boundary.smc.c, reference.smc_boundary.smc.c) << "the others keep theirs";
  // Without its own c, a law takes [surface].c.
  path = with_line(R"((\[smc\]\n[^\[]*?)c = \[[^\]]*\][^\n]*\n)", "$1");
  c = load_controller_config(path);
  EXPECT_EQ(c.smc.c, Eigen::Vector2d(1600.0, 80.0));
}

TEST(ControllerConfig, TheRobustCandidateLoadsWithItsOptionsOn) {
  const ControllerConfig c =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/config/candidates/amsmc_robust.toml");
  EXPECT_GT(c.amsmc.leakage_theta, 0.0);
  EXPECT_GT(c.amsmc.theta_normalisation, 0.0);
  EXPECT_STREQ(make_law(c, "amsmc")->name(), "amsmc");
  // Everything but [amsmc] is the file it was made from (the fixture: the reference before the tuner).
  const ControllerConfig reference = load_controller_config(kFixture);
  EXPECT_EQ(c.model.mass_kg, reference.model.mass_kg);
  EXPECT_EQ(c.super_twisting.alpha, reference.super_twisting.alpha);
}

TEST(ControllerConfig, AMissingFileIsAClearError) {
  EXPECT_THROW((void)load_controller_config("/nonexistent/amsmc.toml"), ConfigError);
}

TEST(TrajectoryFile, ThePaperLikeTrajectoryLoadsAndBadKnotsAreNamed) {
  const auto knots = load_trajectory_knots(std::string(AMSMC_SOURCE_DIR) + "/config/trajectories/paper_like.toml");
  ASSERT_EQ(knots.size(), 7u);
  EXPECT_EQ(knots[1].y_m, 0.125);
  EXPECT_EQ(knots.back().t_s, 9.0);

  const auto path = std::filesystem::temp_directory_path() / "amsmc_bad_knots.toml";
  std::ofstream(path) << "knots = [[0.0, 0.0, 0.0, 0.0, 0.0], [1.0, 0.1, 0.0]]\n";
  try {
    (void)load_trajectory_knots(path.string());
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("knots[1] must be [t_s, y_m, v_m_s, a_m_s2, j_m_s3]"), std::string::npos)
        << e.what();
  }
  std::ofstream(path) << "knots = [[0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.1, 0.0, 0.0, 0.0]]\n";
  EXPECT_THROW((void)load_trajectory_knots(path.string()), ConfigError);
}

}  // namespace
}  // namespace amsmc
