// Live gain changes, from the law up: a law retuned between two steps gives,
// from then on, exactly what a law built with the new gains gives from the same
// state (copy_state); a retune to another kind of law changes nothing. The
// configuration side checks a change exactly as the file is checked (only live
// keys, every cross-key condition) and a refused change leaves every value as
// it was; the loop takes an accepted change whole, at the start of its next
// step, and says so in its status.
#include <gtest/gtest.h>

#include <cmath>
#include <sstream>

#include "amsmc/config/live_config.hpp"
#include "amsmc/settings/schema.hpp"
#include "amsmc/loop/control_loop.hpp"

namespace amsmc {
namespace {

const std::string kReference = std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml";

// A step's inputs along the paper-like move: the model at a position a little off the
// reference, with pressures that move, so that every law's state (AMSMC's estimates,
// the S' filter, the observer, super-twisting's integral) evolves.
struct Drive {
  PneumaticControlModel model;
  explicit Drive(const PneumaticParameters& p) : model(p) {}
  ControlOutput step(ControlLaw<3>& law, int k) const {
    const double t = 1e-3 * k;
    PneumaticControlModel::State x;
    x << 0.05 * std::sin(2.0 * t) + 1e-3 * std::sin(40.0 * t), 0.1 * std::cos(2.0 * t), 4.0e5 + 2e4 * std::sin(3.0 * t),
        4.3e5 - 1e4 * std::cos(5.0 * t);
    Reference<3> r;
    r << 0.05 * std::sin(2.0 * t), 0.1 * std::cos(2.0 * t), -0.2 * std::sin(2.0 * t), -0.4 * std::cos(2.0 * t);
    return law.compute(model.evaluate(x), r, 1e-3);
  }
};

// Every live gain of a law scaled, so that a change is visible in the command.
ControllerConfig retuned(ControllerConfig c) {
  c.smc.eta *= 1.3;
  c.smc.c *= 1.1;
  c.smc_boundary.smc.eta *= 1.3;
  c.smc_boundary.boundary_width *= 0.7;
  c.super_twisting.lambda *= 1.2;
  c.super_twisting.alpha *= 0.8;
  c.amsmc.gamma_theta *= 2.0;
  c.amsmc.gamma_c *= 0.5;
  c.amsmc.leakage_c *= 0.5;
  c.amsmc.leakage_theta *= 3.0;
  c.amsmc.disturbance_observer_limit *= 0.8;
  c.amsmc_paper.gamma_k *= 2.0;
  c.amsmc_paper.gamma_c *= 0.5;
  c.backstepping.k *= 1.2;
  c.backstepping.rho *= 0.5;
  c.passivity.k_s *= 1.3;
  c.passivity.gamma *= 0.7;
  return c;
}

class EveryLaw : public ::testing::TestWithParam<std::string> {};

TEST_P(EveryLaw, ARetunedLawGivesWhatTheNewGainsGiveFromTheSameState) {
  const ControllerConfig old_config = load_controller_config(kReference);
  const ControllerConfig new_config = retuned(old_config);
  const Drive drive(old_config.model);
  constexpr int kChange = 400, kAfter = 400;
  // A: the old gains, retuned at kChange. B: the old gains throughout (A's twin up to kChange).
  // C: the new gains from the start, given B's state at kChange.
  auto a = make_law(old_config, GetParam());
  auto b = make_law(old_config, GetParam());
  auto c = make_law(new_config, GetParam());
  for (int k = 0; k < kChange; ++k) {
    const double ua = drive.step(*a, k).u, ub = drive.step(*b, k).u;
    ASSERT_EQ(ua, ub) << k;
    (void)drive.step(*c, k);
  }
  const auto prepared = make_law(new_config, GetParam());
  ASSERT_TRUE(a->retune(*prepared));
  ASSERT_TRUE(c->copy_state(*b));
  int differs = 0;
  for (int k = kChange; k < kChange + kAfter; ++k) {
    const ControlOutput oa = drive.step(*a, k), ob = drive.step(*b, k), oc = drive.step(*c, k);
    ASSERT_EQ(oa.u, oc.u) << "step " << k << ": the retuned law is not the new gains from the same state";
    ASSERT_EQ(oa.s, oc.s) << k;
    differs += oa.u_unsaturated != ob.u_unsaturated ? 1 : 0;  // before saturation: the rails hide a gain
  }
  EXPECT_GT(differs, kAfter / 2) << "the change made a difference (so the comparison can fail)";
  EXPECT_EQ(a->surface_slopes(), c->surface_slopes());
  const Eigen::Vector2d ga = a->adaptive_gains(), gc = c->adaptive_gains();
  EXPECT_TRUE((ga.array() == gc.array()).all() || (ga.array().isNaN().all() && gc.array().isNaN().all()));
}

TEST_P(EveryLaw, ARetuneOrAStateCopyFromAnotherKindOfLawChangesNothing) {
  const ControllerConfig config = load_controller_config(kReference);
  const Drive drive(config.model);
  const std::string other = GetParam() == "amsmc" ? "smc" : "amsmc";
  auto a = make_law(config, GetParam());
  auto b = make_law(config, GetParam());
  const auto intruder = make_law(retuned(config), other);
  for (int k = 0; k < 100; ++k) (void)drive.step(*a, k), (void)drive.step(*b, k);
  EXPECT_FALSE(a->retune(*intruder));
  EXPECT_FALSE(a->copy_state(*intruder));
  for (int k = 100; k < 300; ++k) ASSERT_EQ(drive.step(*a, k).u, drive.step(*b, k).u) << k;
}

std::string test_name(const ::testing::TestParamInfo<std::string>& law) {
  std::string name = law.param;
  for (char& c : name) c = c == '-' ? '_' : c;
  return name;
}

INSTANTIATE_TEST_SUITE_P(Laws, EveryLaw, ::testing::ValuesIn(law_names()), test_name);

TEST(LiveAmsmc, AnObserverSwitchedOnStartsAfreshAndTheEstimatesAreKept) {
  ControllerConfig off = load_controller_config(kReference);
  off.amsmc.disturbance_observer_rad_s = 0.0;
  ControllerConfig on = off;
  on.amsmc.disturbance_observer_rad_s = 120.0;
  const Drive drive(off.model);
  AdaptiveMovingSmc<3> law(off.amsmc), fresh(on.amsmc);
  for (int k = 0; k < 300; ++k) (void)drive.step(law, k);
  const auto c_hat = law.c_hat();
  const auto theta_hat = law.theta_hat();
  EXPECT_TRUE(std::isnan(law.disturbance_estimate()));
  ASSERT_TRUE(law.retune(fresh));
  EXPECT_EQ(law.c_hat(), c_hat);
  EXPECT_EQ(law.theta_hat(), theta_hat);
  (void)drive.step(law, 300);  // the observer's first step initialises it, as after reset()
  EXPECT_TRUE(std::isfinite(law.disturbance_estimate()));
  EXPECT_EQ(law.parameters().disturbance_observer_rad_s, 120.0);
}

// -- the configuration side ---------------------------------------------------------------

std::string line_of(const std::string& text, const std::string& key) {
  const std::string table = "[" + key.substr(0, key.rfind('.')) + "]", leaf = key.substr(key.rfind('.') + 1) + " = ";
  std::istringstream in(text);
  std::string line, current;
  while (std::getline(in, line)) {
    if (!line.empty() && line.front() == '[') current = line;
    if (current == table && line.rfind(leaf, 0) == 0) return line;
  }
  return "";
}

TEST(LiveConfig, EveryLiveKeyMayBeSetAndEveryOtherIsRefusedNamingIt) {
  const ProcessConfig config = load_process_config(kReference);
  const LiveConfig live(config);
  const Schema<ProcessConfig>& schema = controller_schema();
  int live_keys = 0;
  for (const Key<ProcessConfig>& k : schema.keys()) {
    if (!schema.present(k, config.provenance[static_cast<std::size_t>(schema.index(k.name))])) continue;
    // The key at its current value: only whether it may change decides.
    const std::string assignment = std::string(k.name) + " = " + schema.value_text(k, config) + "\n";
    const LiveConfig::Proposal p = live.propose(assignment, "change");
    if (k.change == Change::kLive) {
      EXPECT_TRUE(p.accepted) << k.name << ": " << p.reason;
      EXPECT_EQ(p.sha256, live.sha256()) << k.name << ": the same values, the same configuration";
      ++live_keys;
    } else {
      EXPECT_FALSE(p.accepted) << k.name;
      EXPECT_EQ(p.reason.rfind("change:1:", 0), 0u) << p.reason;
      EXPECT_NE(p.reason.find(std::string(k.name) + " cannot change while the controller runs"), std::string::npos)
          << p.reason;
    }
  }
  EXPECT_EQ(live_keys, 31);
}

struct BadChange {
  const char* assignments;
  const char* reason;
};
class LiveConfigRefuses : public ::testing::TestWithParam<BadChange> {};

TEST_P(LiveConfigRefuses, SayingWhyAndLeavingEveryValueAsItWas) {
  LiveConfig live(load_process_config(kReference));
  const std::string text = live.text(), sha = live.sha256();
  const LiveConfig::Proposal p = live.propose(GetParam().assignments, "change");
  EXPECT_FALSE(p.accepted);
  EXPECT_NE(p.reason.find(GetParam().reason), std::string::npos) << p.reason;
  EXPECT_EQ(live.text(), text);
  EXPECT_EQ(live.sha256(), sha);
  EXPECT_EQ(effective_text(live.config()), text) << "every gain as it was";
}

INSTANTIATE_TEST_SUITE_P(
    Table, LiveConfigRefuses,
    ::testing::Values(
        BadChange{"amsmc.leakage_c = 0.02\nmodel.mass_kg = 20.0\n",
                  "change:2:17: model.mass_kg cannot change while the controller runs"},
        BadChange{"amsmc.leakage_c = 0.02\namsmc.gamma_theta = [1.0, -1.0]\n",
                  "change:2:27: amsmc.gamma_theta[1] must be >= 0, got -1.0"},
        BadChange{"amsmc.leakge_c = 0.02\n", "unknown key amsmc.leakge_c = 0.02 in the controller file; did you mean "
                                             "`amsmc.leakage_c`?"},
        BadChange{"amsmc.dead_zone = 0.02\n", "unknown key amsmc.dead_zone = 0.02 in the controller file"},
        BadChange{"amsmc.c_initial = [1.0, 1.0]\n", "change:1:19: amsmc.c_initial[0] must be in ["},
        BadChange{"smc.c = [nan, 1.0]\n", "smc.c[0] must be > 0 1/s^2, got nan"},
        BadChange{"amsmc.saturated_adaptation = \"always\"\n", "must be \"freeze\", \"leak\" or \"conditional\""},
        BadChange{"loop.period_s = 0.002\n", "loop.period_s cannot change while the controller runs"},
        BadChange{"controller.law = \"smc\"\n", "controller.law cannot change while the controller runs"},
        BadChange{"amsmc.leakage_c = \n", "change:1:"},
        BadChange{"", "change: no key to set"}));

TEST(LiveConfig, AnAcceptedChangeIsTheFileWithThoseValuesAndSurfacesFollowTheirDefault) {
  LiveConfig live(load_process_config(kReference));
  const std::string before = live.text();
  LiveConfig::Proposal p = live.propose("amsmc.leakage_c = 0.02\namsmc.gamma_theta = [900.0, 2e-6]\n", "change");
  ASSERT_TRUE(p.accepted) << p.reason;
  EXPECT_EQ(line_of(p.text, "amsmc.leakage_c"), "leakage_c = 0.02");
  EXPECT_EQ(line_of(p.text, "amsmc.gamma_theta"), "gamma_theta = [900.0, 2e-06]");
  EXPECT_EQ(p.sha256, sha256_hex(p.text));
  EXPECT_NE(p.sha256, live.sha256());
  EXPECT_STREQ(p.law->name(), "amsmc");
  // Every other line as it was.
  std::istringstream a(before), b(p.text);
  std::string la, lb;
  int changed = 0;
  while (std::getline(a, la) && std::getline(b, lb)) changed += la != lb ? 1 : 0;
  EXPECT_EQ(changed, 2);
  live.commit(std::move(p), "amsmc.leakage_c = 0.02");
  EXPECT_EQ(live.accepted(), 1);
  EXPECT_EQ(live.last_change(), "amsmc.leakage_c = 0.02");
  EXPECT_EQ(live.config().controller.amsmc.leakage_c, 0.02);

  // A fixed-surface law without a c of its own follows [surface].c, as at load.
  ProcessConfig without_own_c = load_process_config(kReference);
  const int smc_c = controller_schema().index("smc.c");
  without_own_c.provenance[static_cast<std::size_t>(smc_c)] = {};  // as if the file left it out
  LiveConfig follows(without_own_c);
  const LiveConfig::Proposal q = follows.propose("surface.c = [900.0, 60.0]\n", "change");
  ASSERT_TRUE(q.accepted) << q.reason;
  EXPECT_EQ(q.config.controller.smc.c, Eigen::Vector2d(900.0, 60.0));
  EXPECT_EQ(q.config.controller.smc_boundary.smc.c, without_own_c.controller.smc_boundary.smc.c) << "its own c stays";
}

// -- the loop ------------------------------------------------------------------------------

SensorSample sample_at(int64_t seq) {
  SensorSample s;
  s.seq = seq;
  s.utime_us = 1000000 + 1000 * seq;
  const double k = static_cast<double>(seq);
  s.position_m = 0.01 * std::sin(0.01 * k);
  s.velocity_m_s = std::nan("");
  s.pressure_p_pa = 4.0e5 + 1e3 * std::sin(0.02 * k);
  s.pressure_n_pa = 4.3e5;
  return s;
}

TEST(LiveLoop, AChangeIsTakenWholeAtTheNextStepAndCounted) {
  const ProcessConfig config = load_process_config(kReference);
  ControlLoop changed(config.controller, config.loop), unchanged(config.controller, config.loop);
  LiveConfig live(config);
  changed.set_config_hash(live.sha256());
  auto feed = [](ControlLoop& loop, int64_t k) { return loop.on_sensor(sample_at(k), 5000000 + 1000 * k).u_v; };
  for (int64_t k = 1; k <= 20; ++k) feed(changed, k), feed(unchanged, k);
  changed.on_request({0, 0, static_cast<int8_t>(RequestAction::kEnable)});
  unchanged.on_request({0, 0, static_cast<int8_t>(RequestAction::kEnable)});
  for (int64_t k = 21; k <= 200; ++k) ASSERT_EQ(feed(changed, k), feed(unchanged, k)) << k;

  LiveConfig::Proposal p = live.propose("amsmc.gamma_theta = [5000.0, 1e-5]\namsmc.leakage_c = 0.5\n", "change");
  ASSERT_TRUE(p.accepted) << p.reason;
  ASSERT_TRUE(changed.offer_change(*p.law, p.sha256));
  EXPECT_FALSE(changed.offer_change(*p.law, p.sha256)) << "one change at a time, until a step takes it";
  EXPECT_EQ(changed.changes_taken(), 0);
  EXPECT_NE(std::string(changed.status().config_sha256.data()), p.sha256) << "nothing before the next step";
  feed(changed, 201);
  feed(unchanged, 201);
  EXPECT_EQ(changed.changes_taken(), 1);
  EXPECT_EQ(changed.status().counters.config_changes, 1);
  EXPECT_EQ(std::string(changed.status().config_sha256.data()), p.sha256);
  int differs = 0;
  for (int64_t k = 202; k <= 400; ++k) {
    feed(changed, k), feed(unchanged, k);
    differs += changed.status().u_unsaturated_v != unchanged.status().u_unsaturated_v ? 1 : 0;
  }
  EXPECT_GT(differs, 100) << "the new gains act";
  // The next change may come now; a refused one is counted at the next step.
  EXPECT_TRUE(changed.offer_change(*p.law, p.sha256));
  changed.count_refused_change();
  feed(changed, 401);
  EXPECT_EQ(changed.status().counters.config_changes, 2);
  EXPECT_EQ(changed.status().counters.refused_config_changes, 1);
  EXPECT_EQ(unchanged.status().counters.config_changes, 0);
}

}  // namespace
}  // namespace amsmc
