// The hardware I/O driver's logic (HwioLoop) with a scripted fake backend,
// and its configuration: scaling, watchdog, link loss and reconnection.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <regex>
#include <vector>

#include "amsmc/hwio/hwio_loop.hpp"

namespace amsmc {
namespace {

const std::string kConfig = std::string(AMSMC_SOURCE_DIR) + "/config/hwio_virtual_rig.toml";

class FakeBackend final : public IoBackend {
 public:
  bool connect() override {
    ++connect_calls;
    if (!server_up) {
      error = "connect: Connection refused";
      return false;
    }
    up = true;
    return true;
  }
  void disconnect() override { up = false; }
  [[nodiscard]] bool connected() const override { return up; }
  bool read_inputs(RigInputs& out) override {
    if (!up || !server_up) {
      up = false;
      error = "read input registers: Connection reset by peer";
      return false;
    }
    out = inputs;
    return true;
  }
  bool write_valve(double u) override {
    if (!up || !server_up) {
      up = false;
      return false;
    }
    writes.push_back(u);
    return true;
  }
  [[nodiscard]] const std::string& last_error() const override { return error; }

  bool server_up = true;
  bool up = false;
  int connect_calls = 0;
  RigInputs inputs{0.0125, 4.0e5, 3.5e5};
  std::vector<double> writes;
  std::string error;
};

class HwioLoopTest : public ::testing::Test {
 protected:
  explicit HwioLoopTest(SampleClock clock = SampleClock::Wall) : config_(with_clock(clock)), loop_(config_, fake_) {}
  static HwioConfig with_clock(SampleClock clock) {
    HwioConfig c = load_hwio_config(kConfig);
    c.clock = clock;
    return c;
  }
  // Tick k at its nominal time.
  bool tick(int64_t k, SensorSample& s) { return loop_.on_tick(1000 * k, 0, s); }

  HwioConfig config_;
  FakeBackend fake_;
  HwioLoop loop_;
};

constexpr int64_t kSource = 0x1234abcd5678ef01;
constexpr int64_t kIntruder = 0x0badc0ffee000042;

TEST(ChannelScaling, CountsAndValuesRoundTripToHalfACount) {
  const HwioConfig c = load_hwio_config(kConfig);
  EXPECT_EQ(c.valve.to_count(0.0), 32768) << "0 V is exactly representable";
  EXPECT_EQ(c.valve.to_value(32768), 0.0);
  EXPECT_EQ(c.valve.to_count(-10.0), 0);
  EXPECT_EQ(c.valve.to_count(-11.0), 0) << "clamped";
  EXPECT_EQ(c.valve.to_count(12.0), 65535) << "clamped";
  EXPECT_EQ(c.valve.to_count(std::nan("")), 0) << "NaN never becomes garbage";
  for (double y = -0.25; y < 0.25; y += 0.0123) {
    EXPECT_NEAR(c.position.to_value(c.position.to_count(y)), y, 0.5 * c.position.scale + 1e-15);
  }
  EXPECT_DOUBLE_EQ(c.pressure_p.to_value(65535), 65535 * 7e5 / 65536);
}

TEST_F(HwioLoopTest, PublishesOneSamplePerTickWithIncreasingSeq) {
  SensorSample s;
  ASSERT_TRUE(tick(1, s));
  EXPECT_EQ(fake_.writes, std::vector<double>{0.0}) << "on connection the valve starts from the safe voltage";
  EXPECT_EQ(s.seq, 1);
  EXPECT_EQ(s.utime_us, 1000);
  EXPECT_EQ(s.position_m, 0.0125);
  EXPECT_TRUE(std::isnan(s.velocity_m_s));
  ASSERT_TRUE(tick(2, s));
  EXPECT_EQ(s.seq, 2);
  EXPECT_EQ(loop_.counters().samples, 2);
}

TEST_F(HwioLoopTest, WritesEachCommandOnReceipt) {
  SensorSample s;
  tick(1, s);
  loop_.on_command(2.5, kSource);
  loop_.on_command(-1.25, kSource);
  EXPECT_EQ(fake_.writes, (std::vector<double>{0.0, 2.5, -1.25}));
  EXPECT_EQ(loop_.counters().commands_written, 2);
  loop_.on_command(std::nan(""), kSource);
  EXPECT_EQ(fake_.writes.back(), 0.0) << "a non-finite command writes the safe voltage";
}

TEST_F(HwioLoopTest, TheCommandWatchdogWritesTheSafeVoltageOnceAndACommandEndsIt) {
  SensorSample s;
  tick(1, s);
  loop_.on_command(3.0, kSource);
  const int n = config_.command_timeout_periods;
  for (int k = 2; k < 2 + n - 1; ++k) tick(k, s);
  EXPECT_FALSE(loop_.watchdog_active()) << "one period short of the timeout";
  EXPECT_EQ(fake_.writes.back(), 3.0);
  tick(2 + n, s);
  EXPECT_TRUE(loop_.watchdog_active());
  EXPECT_EQ(fake_.writes.back(), 0.0);
  EXPECT_EQ(loop_.counters().watchdog_trips, 1);
  const std::size_t writes = fake_.writes.size();
  for (int k = 0; k < 50; ++k) tick(3 + n + k, s);
  EXPECT_EQ(fake_.writes.size(), writes) << "written once, not every period";
  loop_.on_command(1.0, kSource);
  EXPECT_FALSE(loop_.watchdog_active());
  EXPECT_EQ(fake_.writes.back(), 1.0);
}

TEST_F(HwioLoopTest, OnTheWallClockNothingIsAwaitedAndSamplesCarryTheDriversTime) {
  SensorSample s;
  tick(1, s);
  loop_.on_command(3.0, kSource, 1);
  ASSERT_TRUE(loop_.on_tick(7777, 0, s));
  EXPECT_EQ(s.utime_us, 7777);
  EXPECT_FALSE(loop_.awaits_answer()) << "wall: the read never waits for a command";
}

class HwioLockstepTest : public HwioLoopTest {
 protected:
  HwioLockstepTest() : HwioLoopTest(SampleClock::Lockstep) {}
};

TEST_F(HwioLockstepTest, SamplesAreStampedOnTheSampleClockWhateverTheReadTime) {
  SensorSample s;
  const int64_t read_times_us[] = {5000, 5900, 9000, 9100, 30000};  // jittered, late, stalled reads
  for (int k = 0; k < 5; ++k) {
    ASSERT_TRUE(loop_.on_tick(read_times_us[k], 0, s));
    EXPECT_EQ(s.seq, k + 1);
    EXPECT_EQ(s.utime_us, kLockstepEpochUs + 1000 * k) << "the epoch + (seq - 1) * period_s";
  }
}

TEST_F(HwioLockstepTest, TheNextReadAwaitsTheLatchedSourcesAnswerToTheLastSample) {
  SensorSample s;
  tick(1, s);
  EXPECT_FALSE(loop_.awaits_answer()) << "no source latched yet: nobody to wait for";
  loop_.on_command(1.0, kSource, 1);
  EXPECT_FALSE(loop_.awaits_answer()) << "sample 1 is answered";
  tick(2, s);
  EXPECT_TRUE(loop_.awaits_answer());
  loop_.on_command(1.5, kSource, 1);
  EXPECT_TRUE(loop_.awaits_answer()) << "a late answer to sample 1 does not answer sample 2";
  loop_.on_command(7.0, kIntruder, 2);
  EXPECT_FALSE(loop_.awaits_answer()) << "a second source is a fault: the valve is held safe, nothing awaited";
  EXPECT_EQ(fake_.writes.back(), 0.0);
}

TEST_F(HwioLockstepTest, AnAnswerToASampleNotYetPublishedAnswersNothing) {
  SensorSample s;
  tick(1, s);
  loop_.on_command(1.0, kSource, 1);
  tick(2, s);
  ASSERT_TRUE(loop_.awaits_answer());
  // A corrupt or hostile sensor_seq: once it stopped every later wait, and the chain ran
  // on without its controller.
  loop_.on_command(2.0, kSource, int64_t{1} << 62);
  EXPECT_TRUE(loop_.awaits_answer()) << "still waiting for sample 2's answer";
  EXPECT_EQ(fake_.writes.back(), 2.0) << "written all the same: the latched source sent it";
  loop_.on_command(3.0, kSource, 2);
  EXPECT_FALSE(loop_.awaits_answer());
  tick(3, s);
  EXPECT_TRUE(loop_.awaits_answer()) << "and the next one is awaited again";
}

TEST_F(HwioLoopTest, NonFiniteCommandsAreCountedAndHugeOnesWrittenAsTheSpansEnd) {
  SensorSample s;
  tick(1, s);
  loop_.on_command(std::nan(""), kSource);
  loop_.on_command(-INFINITY, kSource);
  EXPECT_EQ(loop_.counters().invalid_commands, 2);
  EXPECT_EQ(loop_.counters().commands_written, 2);
  EXPECT_EQ(loop_.last_written_v(), config_.safe_voltage_v);
  loop_.on_command(1e308, kSource);
  EXPECT_EQ(loop_.last_written_v(), config_.valve.to_value(65535)) << "the register holds its top count";
  loop_.on_command(-1e308, kSource);
  EXPECT_EQ(loop_.last_written_v(), config_.valve.to_value(0));
  EXPECT_EQ(loop_.counters().invalid_commands, 2);
  loop_.on_command(2.5, kSource);
  EXPECT_EQ(loop_.last_written_v(), config_.valve.to_value(config_.valve.to_count(2.5)));
  loop_.on_undecodable_command();
  EXPECT_EQ(loop_.counters().undecodable_commands, 1);
  EXPECT_EQ(loop_.counters().commands_written, 5);
}

TEST_F(HwioLockstepTest, NoAnswerWithinTheWatchdogsTimeTripsItAndStopsTheWait) {
  SensorSample s;
  tick(1, s);
  loop_.on_command(2.0, kSource, 1);
  tick(2, s);
  ASSERT_TRUE(loop_.awaits_answer());
  loop_.on_answer_timeout();
  EXPECT_TRUE(loop_.watchdog_active());
  EXPECT_EQ(loop_.counters().watchdog_trips, 1);
  EXPECT_EQ(fake_.writes.back(), 0.0) << "the safe voltage, as the watchdog writes it";
  EXPECT_FALSE(loop_.awaits_answer()) << "tripped: samples flow on the deadlines alone";
  tick(3, s);
  loop_.on_command(0.5, kSource, 3);  // the source is back: latched again, the watchdog ends
  EXPECT_FALSE(loop_.watchdog_active());
  tick(4, s);
  EXPECT_TRUE(loop_.awaits_answer()) << "and the lockstep resumes";
}

TEST_F(HwioLoopTest, ALostLinkStopsSamplesAndReconnectsAtTheConfiguredInterval) {
  SensorSample s;
  ASSERT_TRUE(tick(1, s));
  fake_.server_up = false;
  EXPECT_FALSE(tick(2, s)) << "no sample while the link is down";
  EXPECT_EQ(loop_.counters().read_errors, 1);
  EXPECT_FALSE(loop_.connected());
  EXPECT_NE(loop_.last_error().find("Connection reset"), std::string::npos);
  const int calls = fake_.connect_calls;
  // 0.2 s between attempts, counted from the last one (tick 1, at 1 ms): none
  // before 201 ms, even with the server back.
  fake_.server_up = true;
  for (int k = 3; k <= 200; ++k) EXPECT_FALSE(tick(k, s)) << k;
  EXPECT_EQ(fake_.connect_calls, calls);
  EXPECT_TRUE(tick(201, s));
  EXPECT_EQ(fake_.connect_calls, calls + 1);
  EXPECT_TRUE(loop_.connected());
  EXPECT_EQ(loop_.counters().reconnects, 1);
  EXPECT_EQ(fake_.writes.back(), 0.0) << "after reconnecting the valve starts from the safe voltage";
  EXPECT_EQ(s.seq, 2) << "seq counts published samples: no gap is invented";
}

TEST_F(HwioLoopTest, ASecondCommandSourceHoldsTheSafeVoltageUntilTheLatchedOneIsGone) {
  SensorSample s;
  tick(1, s);
  loop_.on_command(2.0, kSource);
  EXPECT_EQ(loop_.latched_source_id(), kSource) << "the first source after start is latched";
  loop_.on_command(7.0, kIntruder);
  EXPECT_EQ(fake_.writes.back(), 0.0) << "the intruder's command is never written; the safe voltage is";
  EXPECT_TRUE(loop_.foreign_fault());
  EXPECT_EQ(loop_.counters().foreign_commands, 1);
  EXPECT_EQ(loop_.foreign_source_id(), kIntruder);
  // Held whatever the latched source sends, while both are there.
  const int n = config_.command_timeout_periods;
  for (int k = 2; k < 2 + 3 * n; ++k) {
    loop_.on_command(3.0, kSource);
    loop_.on_command(-3.0, kIntruder);
    tick(k, s);
  }
  EXPECT_EQ(fake_.writes.back(), 0.0);
  EXPECT_EQ(loop_.counters().foreign_commands, 1 + 3 * n);
  EXPECT_EQ(loop_.counters().commands_written, 1) << "only the first, before the intruder came";
  EXPECT_FALSE(loop_.watchdog_active()) << "the latched source is alive";
  // The latched source goes: its watchdog trips, the driver unlatches, and the
  // one source left is latched by its next command.
  int k = 2 + 3 * n;
  int periods = 0;
  while (!loop_.watchdog_active() && periods < 2 * n) {
    loop_.on_command(-3.0, kIntruder);
    tick(k++, s);
    ++periods;
  }
  EXPECT_TRUE(loop_.watchdog_active());
  EXPECT_EQ(periods, n - 1) << "the latched source's last command was one period before";
  EXPECT_EQ(loop_.latched_source_id(), 0);
  EXPECT_FALSE(loop_.foreign_fault());
  loop_.on_command(-1.5, kIntruder);
  EXPECT_EQ(loop_.latched_source_id(), kIntruder);
  EXPECT_EQ(fake_.writes.back(), -1.5);
}

TEST_F(HwioLoopTest, ShutdownWritesTheSafeVoltage) {
  SensorSample s;
  tick(1, s);
  loop_.on_command(4.0, kSource);
  loop_.shutdown();
  EXPECT_EQ(fake_.writes.back(), config_.safe_voltage_v);
  EXPECT_EQ(loop_.last_written_v(), config_.safe_voltage_v);
}

std::string edited(const std::string& pattern, const std::string& replacement) {
  std::ifstream in(kConfig);
  const std::string text((std::istreambuf_iterator<char>(in)), {});
  const std::string out = std::regex_replace(text, std::regex(pattern), replacement,
                                             std::regex_constants::format_first_only);
  EXPECT_TRUE(out != text) << pattern;
  const auto path = std::filesystem::temp_directory_path() /
                    ("amsmc_hwio_" + std::to_string(std::hash<std::string>{}(pattern + replacement)) + ".toml");
  std::ofstream(path) << out;
  return path.string();
}

struct BadHwio {
  const char* pattern;
  const char* replacement;
  const char* expected;
};
class HwioConfigRefuses : public ::testing::TestWithParam<BadHwio> {};

TEST_P(HwioConfigRefuses, NamingTheKeyAndTheValue) {
  try {
    (void)load_hwio_config(edited(GetParam().pattern, GetParam().replacement));
    FAIL() << "accepted";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find(GetParam().expected), std::string::npos) << e.what();
  }
}

INSTANTIATE_TEST_SUITE_P(
    Table, HwioConfigRefuses,
    ::testing::Values(BadHwio{"port = 1502", "port = 70000", "modbus.port must be in [1, 65535], got 70000"},
                      BadHwio{"scale = 7.62939453125e-06", "scale = -1.0", ":18:36: inputs.position.scale must be > 0 m, got -1.0"},
                      BadHwio{"pressure_n = \\{ register = 2", "pressure_n = { register = 1",
                              "three different registers"},
                      BadHwio{"pressure_n = \\{ register = 2", "pressure_n = { register = 9",
                              "inputs.pressure_n.register must lie in inputs.first_register .. first_register + 2 (one read), got 9"},
                      BadHwio{"safe_voltage_v = 0.0", "safe_voltage_v = 12.0",
                              "watchdog.safe_voltage_v must be within the valve's range"},
                      BadHwio{"command_timeout_periods = 20", "command_timeout_periods = 0",
                              "watchdog.command_timeout_periods must be >= 1, got 0"},
                      BadHwio{"period_s = 0.001", "period_s = 0.0", "sampling.period_s must be in [0.0001, 1] s, got 0.0"},
                      BadHwio{"clock = \"wall\"", "clock = \"sometimes\"",
                              "sampling.clock must be \"wall\" or \"lockstep\", got \"sometimes\""}));

}  // namespace
}  // namespace amsmc
