// The schemas of the controller's and the driver's files against their
// loaders: every key of each schema is tried with NaN, inf, a negative, zero
// and a wrong type, and each is refused (naming the file, the line and the
// key) unless the schema declares it valid; a declared-valid value loads, or is
// refused only by a cross-key condition the key declares. Unknown keys and
// tables are refused with the nearest valid name.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "amsmc/config/process_config.hpp"
#include "amsmc/settings/schema.hpp"
#include "amsmc/hwio/hwio_config.hpp"

namespace amsmc {
namespace {

const std::string kSource = AMSMC_SOURCE_DIR;

std::string write_temp(const std::string& name, const std::string& text) {
  // ctest runs the tests of this binary as parallel processes: one file name per process.
  const auto path = std::filesystem::temp_directory_path() /
                    ("amsmc_schema_" + name + "_" + std::to_string(::getpid()) + ".toml");
  std::ofstream(path) << text;
  return path.string();
}

struct Probe {
  const char* label;
  const char* number_literal;  ///< what a number key gets
  double value;                ///< its value (NaN for NaN)
  bool is_integer;             ///< the literal is a TOML integer
};

// The wrong type of each kind: a string for numbers, a float for integers, numbers for the rest.
std::string wrong_type(KeyKind kind) {
  switch (kind) {
    case KeyKind::kNumber:
    case KeyKind::kNumbers: return "\"x\"";
    case KeyKind::kInteger: return "1.5";
    case KeyKind::kBoolean:
    case KeyKind::kString:
    case KeyKind::kChoice: return "1";
  }
  return "";
}

const Probe kProbes[] = {{"nan", "nan", std::numeric_limits<double>::quiet_NaN(), false},
                         {"inf", "inf", std::numeric_limits<double>::infinity(), false},
                         {"negative", "-1", -1.0, true},
                         {"zero", "0", 0.0, true}};

template <class Root>
bool declared_valid(const Key<Root>& k, const Probe& p) {
  switch (k.kind) {
    case KeyKind::kNumber:
    case KeyKind::kNumbers: return k.range.contains(p.value);
    case KeyKind::kInteger: return p.is_integer && k.range.contains(p.value);
    default: return false;  // a number where a boolean or a string belongs
  }
}

// `canonical` (an effective text: "[table]" headers, one "leaf = value" line per key)
// with the key's value replaced by `literal`; `line` gets its line number.
template <class Root>
std::string with_value(const std::string& canonical, const Key<Root>& k, const std::string& literal, int& line) {
  const std::string table = Schema<Root>::table_of(k.name);
  const std::string leaf = std::string(k.name).substr(table.size() + 1);
  std::istringstream in(canonical);
  std::string out, text, current;
  line = 0;
  for (int n = 1; std::getline(in, text); ++n) {
    if (!text.empty() && text.front() == '[') current = text.substr(1, text.size() - 2);
    if (current == table && text.rfind(leaf + " = ", 0) == 0) {
      std::string value = literal;
      if (k.kind == KeyKind::kNumbers && literal.front() != '"') {
        value = "[";
        for (int j = 0; j < k.count; ++j) value += (j ? ", " : "") + literal;
        value += "]";
      }
      text = leaf + " = " + value;
      line = n;
    }
    out += text + "\n";
  }
  return out;
}

template <class Root, class Load>
void every_key_every_probe(const Schema<Root>& schema, const std::string& canonical, Load load, int conditions) {
  int refused = 0, loaded = 0, refused_by_a_condition = 0;
  for (const Key<Root>& k : schema.keys()) {
    std::vector<std::pair<std::string, bool>> cases;
    for (const Probe& p : kProbes) cases.emplace_back(p.number_literal, declared_valid(k, p));
    cases.emplace_back(wrong_type(k.kind), false);
    for (const auto& [literal, valid] : cases) {
      int line = 0;
      const std::string path = write_temp("probe", with_value(canonical, k, literal, line));
      ASSERT_GT(line, 0) << k.name << " is not in the effective text";
      try {
        load(path);
        EXPECT_TRUE(valid) << k.name << " = " << literal << " was accepted, but the schema says "
                           << schema.type_text(k);
        ++loaded;
      } catch (const ConfigError& e) {
        const std::string what = e.what();
        if (valid) {
          // Valid for the key alone: only a condition across keys, which the key names, may refuse it.
          EXPECT_STRNE(k.conditions, "") << k.name << " = " << literal << " is declared valid but refused: " << what;
          ++refused_by_a_condition;
        } else {
          EXPECT_NE(what.find(path + ":" + std::to_string(line) + ":"), std::string::npos)
              << k.name << " = " << literal << ": the file and line are not named: " << what;
          EXPECT_NE(what.find(k.name), std::string::npos) << k.name << " = " << literal << ": " << what;
          ++refused;
        }
      }
    }
  }
  // The probes did exercise both sides (the test could fail either way).
  EXPECT_GT(refused, 3 * static_cast<int>(schema.keys().size()));
  EXPECT_GT(loaded, 10);
  EXPECT_GE(refused_by_a_condition, conditions);
}

TEST(ConfigSchema, EveryControllerKeyRefusesNanInfNegativeZeroAndAWrongTypeUnlessDeclaredValid) {
  const ProcessConfig reference = load_process_config(kSource + "/config/reference_controller.toml");
  every_key_every_probe(controller_schema(), effective_text(reference),
                        [](const std::string& path) { (void)load_process_config(path); }, 5);
}

TEST(ConfigSchema, EveryDriverKeyRefusesNanInfNegativeZeroAndAWrongTypeUnlessDeclaredValid) {
  const HwioConfig reference = load_hwio_config(kSource + "/config/hwio_virtual_rig.toml");
  // The driver has no canonical text of its own; its annotated one is TOML too (comments aside).
  every_key_every_probe(hwio_schema(), hwio_schema().effective_toml(reference, reference.provenance, false),
                        [](const std::string& path) { (void)load_hwio_config(path); }, 1);
}

template <class Root>
void expect_consistent(const Schema<Root>& schema) {
  const Root defaults{};
  std::set<std::string> names;
  for (const Key<Root>& k : schema.keys()) {
    EXPECT_TRUE(names.insert(k.name).second) << k.name << " twice";
    EXPECT_STRNE(k.description, "") << k.name;
    if (k.default_from != nullptr) {
      const int i = schema.index(k.default_from);
      ASSERT_GE(i, 0) << k.name << " defaults to an unknown key";
      EXPECT_EQ(schema.keys()[static_cast<std::size_t>(i)].count, k.count) << k.name;
    }
    // A default that is not required must itself be valid.
    if (k.required || k.default_from != nullptr || k.may_be_absent) continue;
    Root r = defaults;
    if (k.kind == KeyKind::kNumber || k.kind == KeyKind::kNumbers) {
      for (int j = 0; j < k.count; ++j) EXPECT_TRUE(k.range.contains(*k.number(r, j))) << k.name;
    } else if (k.kind == KeyKind::kInteger) {
      EXPECT_TRUE(k.range.contains(*k.integer(r))) << k.name;
    } else if (k.kind == KeyKind::kString && k.check_text != nullptr) {
      EXPECT_EQ(k.check_text(*k.text(r)), "") << k.name;
    }
  }
}

TEST(ConfigSchema, NamesAreUniqueDescribedAndEveryDefaultIsValid) {
  expect_consistent(controller_schema());
  expect_consistent(hwio_schema());
  EXPECT_GT(controller_schema().keys().size(), 110u);
}

struct Slip {
  const char* from;
  const char* to;
  const char* expected;
};

class ControllerFileSlips : public ::testing::TestWithParam<Slip> {};

TEST_P(ControllerFileSlips, AreRefusedAtTheirLineWithTheNearestValidName) {
  std::ifstream in(kSource + "/config/reference_controller.toml");
  std::string text((std::istreambuf_iterator<char>(in)), {});
  const std::size_t at = text.find(GetParam().from);
  ASSERT_NE(at, std::string::npos) << GetParam().from;
  const int line = 1 + static_cast<int>(std::count(text.begin(), text.begin() + static_cast<long>(at), '\n'));
  text.replace(at, std::string(GetParam().from).size(), GetParam().to);
  const std::string path = write_temp("slip", text);
  try {
    (void)load_process_config(path);
    FAIL() << "accepted " << GetParam().to;
  } catch (const ConfigError& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.rfind(path + ":" + std::to_string(line) + ":", 0), 0u) << what;
    EXPECT_NE(what.find(GetParam().expected), std::string::npos) << what;
  }
}

INSTANTIATE_TEST_SUITE_P(
    Table, ControllerFileSlips,
    ::testing::Values(
        Slip{"pressure_filter_tau_s =", "pressure_filtr_tau_s =",
             "unknown key estimator.pressure_filtr_tau_s = 0.003 in the controller file; did you mean "
             "`estimator.pressure_filter_tau_s`?"},
        Slip{"u_max_v = 10.0", "umax_v = 10.0", "did you mean `controller.u_max_v`?"},
        Slip{"watchdog_timeout_s = 0.05", "watchdog_timeout = 0.05", "did you mean `loop.watchdog_timeout_s`?"},
        Slip{"max_dt_periods = 10.0", "max_dt_period = 10.0", "did you mean `loop.max_dt_periods`?"},
        Slip{"max_dt_periods = 10.0", "max_dt_periods = 0.5", "loop.max_dt_periods must be >= 1 periods, got 0.5"},
        Slip{"soft_stroke_m =", "soft_stroke =", "did you mean `limits.soft_stroke_m`?"},
        Slip{"[estimator]", "[estimators]", "unknown table [estimators] in the controller file; did you mean [estimator]?"},
        Slip{"[passivity]", "[pasivity]", "did you mean [passivity]?"},
        Slip{"[amsmc_paper]", "[amsmc_papr]", "did you mean [amsmc_paper]?"},
        Slip{"gamma_k = ", "gama_k = ", "unknown key amsmc_paper.gama_k = 1.0155829007768168e-06 in the controller file; "
                                       "did you mean `amsmc_paper.gamma_k`?"},
        Slip{"gamma_k = 1.0155829007768168e-06", "gamma_k = 0.0", "amsmc_paper.gamma_k must be > 0, got 0.0"},
        Slip{"gamma_k = 1.0155829007768168e-06", "gamma_k = \"fast\"",
             "amsmc_paper.gamma_k must be a number, got \"fast\""},
        Slip{"u_max_v = 10.0", "u_max_v = \"10\"", "controller.u_max_v must be a number (V), got \"10\""},
        Slip{"safe_command_v = 0.0", "safe_command_v = nan", "controller.safe_command_v must be finite V, got nan"},
        Slip{"u_max_v = 10.0", "favourite_colour = \"blue\"",
             "unknown key controller.favourite_colour = \"blue\" in the controller file (`amsmc-controller "
             "--print-schema markdown` lists every key)"},
        Slip{"url = \"udpm://239.255.76.67:7667?ttl=0\"", "url = \"udp://239.255.76.67:7667\"",
             "lcm.url must be an LCM URL"},
        Slip{"channel_prefix = \"\"", "channel_prefix = \"a b\"", "lcm.channel_prefix must be at most 64 letters"}));

TEST(ConfigSchema, ACrossKeyConditionNamesTheLineOfTheKeyItStartsWith) {
  std::ifstream in(kSource + "/config/reference_controller.toml");
  std::string text((std::istreambuf_iterator<char>(in)), {});
  const std::string from = "watchdog_timeout_s = 0.05", to = "watchdog_timeout_s = 0.0005";
  const std::size_t at = text.find(from);
  ASSERT_NE(at, std::string::npos);
  const int line = 1 + static_cast<int>(std::count(text.begin(), text.begin() + static_cast<long>(at), '\n'));
  text.replace(at, from.size(), to);
  const std::string path = write_temp("cross", text);
  try {
    (void)load_process_config(path);
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_EQ(std::string(e.what()), path + ":" + std::to_string(line) +
                                         ":22: loop.watchdog_timeout_s must be > loop.period_s = 0.001, got 0.0005");
  }
}

TEST(ConfigSchema, CommandLineValuesAreCheckedAsTheFilesAre) {
  ProcessConfig p = load_process_config(kSource + "/config/reference_controller.toml");
  override_setting(p, "loop.period_s", "0.002");
  override_setting(p, "controller.law", "smc");
  override_setting(p, "lcm.channel_prefix", "T_");
  finish_process_config(p, "command line");
  EXPECT_EQ(p.loop.period_s, 0.002);
  EXPECT_EQ(p.controller.law, "smc");
  EXPECT_EQ(p.lcm.channel_prefix, "T_");
  EXPECT_THROW(override_setting(p, "loop.period_s", "fast"), ConfigError);
  EXPECT_THROW(override_setting(p, "loop.period_s", "nan"), ConfigError);
  EXPECT_THROW(override_setting(p, "controller.law", "pid"), ConfigError);
  EXPECT_THROW(override_setting(p, "realtime.priority", "100"), ConfigError);
  try {
    override_setting(p, "lcm.url", "tcp://nowhere");
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_EQ(std::string(e.what()).rfind("command line: lcm.url must be an LCM URL", 0), 0u) << e.what();
  }
  // A command-line value that breaks a condition across keys is refused when the whole is checked.
  override_setting(p, "loop.watchdog_timeout_s", "0.001");
  EXPECT_THROW(finish_process_config(p, "command line"), ConfigError);
}

TEST(ConfigSchema, TheDriversFileRefusesUnknownKeysToo) {
  std::ifstream in(kSource + "/config/hwio_virtual_rig.toml");
  std::string text((std::istreambuf_iterator<char>(in)), {});
  const std::size_t at = text.find("response_timeout_s");
  ASSERT_NE(at, std::string::npos);
  text.replace(at, std::string("response_timeout_s").size(), "responce_timeout_s");
  const std::string path = write_temp("hwio_slip", text);
  try {
    (void)load_hwio_config(path);
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("unknown key modbus.responce_timeout_s = 0.02 in the driver's file; did you "
                                         "mean `modbus.response_timeout_s`?"),
              std::string::npos)
        << e.what();
  }
}

TEST(ConfigSchema, TheNearestNameIsOnlySuggestedWhenItIsNear) {
  const std::vector<std::string> names = {"estimator.pressure_filter_tau_s", "loop.period_s"};
  EXPECT_EQ(nearest("estimator.pressure_filtr_tau_s", names), "estimator.pressure_filter_tau_s");
  EXPECT_EQ(nearest("loop.periodd_s", names), "loop.period_s");
  EXPECT_EQ(nearest("favourite_colour", names), "");
  EXPECT_EQ(edit_distance("kitten", "sitting"), 3);
}

TEST(ConfigSchema, RangesDescribeThemselvesAndExcludeNan) {
  EXPECT_EQ(positive().describe(), "> 0");
  EXPECT_EQ(non_negative().describe(), ">= 0");
  EXPECT_EQ(finite().describe(), "finite");
  EXPECT_EQ(closed(0, 99).describe(), "in [0, 99]");
  EXPECT_EQ(open_closed(0, 1).describe(), "in (0, 1]");
  EXPECT_FALSE(finite().contains(std::numeric_limits<double>::infinity()));
  EXPECT_FALSE(positive().contains(std::numeric_limits<double>::quiet_NaN()));
  const Range up_to_inf{0.0, std::numeric_limits<double>::infinity(), true, false};
  EXPECT_TRUE(up_to_inf.contains(std::numeric_limits<double>::infinity()));
  EXPECT_FALSE(up_to_inf.contains(0.0));
}

}  // namespace
}  // namespace amsmc
