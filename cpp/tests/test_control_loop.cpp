// ControlLoop, driven by scripted sequences of samples, requests and
// trajectories: the expected commands, states, counters and reasons. No
// transport and no clock: every time is given.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <thread>
#include <vector>

#include "amsmc/loop/control_loop.hpp"

namespace amsmc {
namespace {

const std::string kConfig = std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml";

// A plausible sample at rest at y, 1 kHz, with the pressures that hold it.
SensorSample sample_at(int64_t seq, double y = 0.0) {
  SensorSample s;
  s.seq = seq;
  s.utime_us = 1000000 + 1000 * seq;
  s.position_m = y;
  s.velocity_m_s = std::nan("");
  s.pressure_p_pa = 4.0e5;
  s.pressure_n_pa = (5.027e-3 * 4.0e5 - (5.027e-3 - 4.536e-3) * 1e5) / 4.536e-3;
  return s;
}

class ControlLoopTest : public ::testing::Test {
 protected:
  ControlLoopTest() : config_(load_process_config(kConfig)), loop_(config_.controller, config_.loop) {}

  SensorSample sample(int64_t seq, double y = 0.0) const { return sample_at(seq, y); }
  // The monotonic receipt time that goes with a sample: on time.
  static int64_t now(int64_t seq) { return 5000000 + 1000 * seq; }

  const Command& feed(int64_t seq, double y = 0.0) { return loop_.on_sensor(sample(seq, y), now(seq)); }
  void request(RequestAction a) { loop_.on_request({0, 0, static_cast<int8_t>(a)}); }
  std::string reason() const { return loop_.status().reason.data(); }

  TrajectoryRequest move(int64_t seq, double from, double to, double duration = 1.5) const {
    TrajectoryRequest t;
    t.seq = seq;
    t.num_knots = 2;
    t.knots[0] = {0.0, from, 0, 0, 0};
    t.knots[1] = {duration, to, 0, 0, 0};
    return t;
  }

  ProcessConfig config_;
  ControlLoop loop_;
};

// status_t.disturbance_m_s2 is the estimate of AMSMC's disturbance observer (on in the
// shipped file), and NaN for every law that has none.
TEST(ControlLoopLaws, OnlyAnObservingAmsmcReportsADisturbanceEstimate) {
  const ProcessConfig config = load_process_config(kConfig);
  ASSERT_GT(config.controller.amsmc.disturbance_observer_rad_s, 0.0);
  for (const std::string& law : law_names()) {
    ControllerConfig c = config.controller;
    c.law = law;
    ControlLoop loop(c, config.loop);
    (void)loop.on_sensor(sample_at(1), 5001000);
    loop.on_request({0, 0, static_cast<int8_t>(RequestAction::kEnable)});
    for (int64_t k = 2; k <= 5; ++k) (void)loop.on_sensor(sample_at(k), 5000000 + 1000 * k);
    ASSERT_EQ(loop.state(), LoopState::kRunning) << law;
    EXPECT_EQ(std::isfinite(loop.status().disturbance_m_s2), law == "amsmc") << law;
  }
}

TEST_F(ControlLoopTest, IdleAnswersEverySampleWithTheSafeCommandEchoingItsSeq) {
  for (int64_t k = 1; k <= 5; ++k) {
    const Command& c = feed(k);
    EXPECT_EQ(c.sensor_seq, k);
    EXPECT_EQ(c.seq, k);
    EXPECT_EQ(c.u_v, config_.controller.safe_command_v);
    EXPECT_EQ(c.state, LoopState::kIdle);
    EXPECT_EQ(c.utime_us, sample(k).utime_us);  // controller time is the sensor's
    EXPECT_EQ(loop_.status().seq, c.seq) << "status_t.seq matches the command of the same step";
  }
  EXPECT_TRUE(std::isnan(loop_.status().sliding_surface));
}

TEST_F(ControlLoopTest, EnableHoldsThePositionItHadAndDisableReturnsToSafe) {
  request(RequestAction::kEnable);
  EXPECT_EQ(loop_.state(), LoopState::kIdle) << "no sample yet: enable is refused";
  EXPECT_NE(reason().find("no valid sensor sample yet"), std::string::npos);
  feed(1, 0.010);
  request(RequestAction::kEnable);
  EXPECT_EQ(loop_.state(), LoopState::kRunning);
  const Command& c = feed(2, 0.010);
  EXPECT_EQ(c.state, LoopState::kRunning);
  EXPECT_DOUBLE_EQ(loop_.status().reference[0], 0.010);
  EXPECT_EQ(loop_.status().trajectory_seq, -1);
  EXPECT_TRUE(std::isfinite(loop_.status().sliding_surface));
  EXPECT_EQ(loop_.status().theta_hat[0], config_.controller.amsmc.theta_initial(0));
  request(RequestAction::kDisable);
  EXPECT_EQ(feed(3, 0.010).u_v, config_.controller.safe_command_v);
  EXPECT_EQ(loop_.state(), LoopState::kIdle);
}

TEST_F(ControlLoopTest, AcceptsAValidTrajectoryAndTracksItOnSensorTime) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  TrajectoryRequest t = move(7, 0.0, 0.1);
  loop_.on_trajectory(t);
  EXPECT_EQ(loop_.status().trajectory_seq, 7);
  EXPECT_EQ(loop_.status().counters.rejected_trajectories, 0);
  // Started on receipt: t = 0 at the last sample (seq 2); 0.75 s later is half way.
  // Every sample in between is fed, or the watchdog would rightly trip.
  for (int64_t k = 3; k <= 2 + 750; ++k) feed(k);
  EXPECT_NEAR(loop_.status().reference[0], 0.05, 1e-12);
  EXPECT_DOUBLE_EQ(loop_.status().trajectory_time_s, 0.75) << "the time it evaluated, in its status";
  request(RequestAction::kDisable);
  feed(753);
  EXPECT_TRUE(std::isnan(loop_.status().trajectory_time_s)) << "none when no trajectory plays";
}

TEST_F(ControlLoopTest, AnAbsoluteStartTimeHoldsTheFirstKnotUntilThen) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  TrajectoryRequest t = move(8, 0.0, 0.1);
  t.start_utime_us = sample(100).utime_us;
  loop_.on_trajectory(t);
  for (int64_t k = 3; k <= 50; ++k) feed(k);
  EXPECT_EQ(loop_.status().reference[0], 0.0);
  EXPECT_DOUBLE_EQ(loop_.status().trajectory_time_s, -0.05) << "50 samples before its start";
  for (int64_t k = 51; k <= 100 + 750; ++k) feed(k);
  EXPECT_NEAR(loop_.status().reference[0], 0.05, 1e-12);
}

struct BadTrajectory {
  const char* name;
  const char* expected;
  void (*mutate)(TrajectoryRequest&);
};

class ControlLoopRefusesTrajectory : public ControlLoopTest, public ::testing::WithParamInterface<BadTrajectory> {};

TEST_P(ControlLoopRefusesTrajectory, KeepsTheOldOneAndSaysWhy) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  loop_.on_trajectory(move(1, 0.0, 0.05));
  ASSERT_EQ(loop_.status().trajectory_seq, 1);
  TrajectoryRequest bad = move(2, 0.0, 0.1);
  GetParam().mutate(bad);
  loop_.on_trajectory(bad);
  EXPECT_EQ(loop_.status().trajectory_seq, 1) << "the old trajectory stays active";
  EXPECT_EQ(loop_.status().counters.rejected_trajectories, 1);
  EXPECT_EQ(loop_.state(), LoopState::kRunning) << "a refused trajectory does not fault";
  EXPECT_NE(reason().find("trajectory 2 refused: "), std::string::npos) << reason();
  EXPECT_NE(reason().find(GetParam().expected), std::string::npos) << reason();
}

INSTANTIATE_TEST_SUITE_P(
    Table, ControlLoopRefusesTrajectory,
    ::testing::Values(
        BadTrajectory{"times", "does not increase", [](auto& k) { k.knots[1].t_s = 0.0; }},
        BadTrajectory{"stroke", "beyond the soft stroke limit 0.24 m", [](auto& k) { k.knots[1].y_m = 0.245; }},
        // 200 mm in 0.3 s: peak v = 35/16 D/T = 1.46 m/s > 1, peak a ~ 7.5 D/T^2 = 16.7 < 20 m/s^2.
        BadTrajectory{"velocity", "|velocity|", [](auto& k) { k.knots[1] = {0.3, 0.2, 0, 0, 0}; }},
        // 35 mm in 0.1 s: peak v = 0.77 m/s < 1, peak a ~ 26 m/s^2 > 20.
        BadTrajectory{"acceleration", "|acceleration|", [](auto& k) { k.knots[1] = {0.1, 0.035, 0, 0, 0}; }},
        BadTrajectory{"far", "first knot is 0.05 m from the current position",
                      [](auto& k) { k.knots[0].y_m = 0.05; }},
        BadTrajectory{"too many", "num_knots = 300 is outside [1, 256]", [](auto& k) { k.num_knots = 300; }},
        BadTrajectory{"none", "num_knots = 0 is outside [1, 256]", [](auto& k) { k.num_knots = 0; }},
        BadTrajectory{"nan", "non-finite", [](auto& k) { k.knots[1].v_m_s = std::nan(""); }}),
    [](const auto& test_param) {
      std::string n = test_param.param.name;
      for (char& c : n) c = c == ' ' ? '_' : c;
      return n;
    });

TEST_F(ControlLoopTest, AnAppendedSegmentPlaysAfterTheActiveOneAndTheStatusShowsTheQueue) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  // 0 -> 50 mm in 1 s ending at 0.05 m/s, then 50 -> 100 mm in 1 s from 0.05 m/s to rest;
  // the second segment's own times start at 0, so the queue shifts them by 1 s.
  TrajectoryRequest first = move(1, 0.0, 0.05, 1.0);
  first.knots[1].v_m_s = 0.05;
  TrajectoryRequest second = move(2, 0.05, 0.1, 1.0);
  second.knots[0].v_m_s = 0.05;
  second.mode = TrajectoryMode::kAppend;
  ASSERT_TRUE(loop_.on_trajectory(first)) << reason();
  ASSERT_TRUE(loop_.on_trajectory(second)) << reason();
  EXPECT_EQ(loop_.status().trajectory_queue_depth, 2);
  EXPECT_EQ(loop_.status().trajectory_tail_seq, 2);
  EXPECT_EQ(loop_.status().trajectory_seq, 1);
  for (int64_t k = 3; k <= 2 + 500; ++k) feed(k);
  EXPECT_DOUBLE_EQ(loop_.status().trajectory_queued_s, 1.5) << "2 s queued, 0.5 s played";
  for (int64_t k = 503; k <= 2 + 1500; ++k) feed(k);
  EXPECT_EQ(loop_.status().trajectory_seq, 2) << "the second segment plays";
  EXPECT_EQ(loop_.status().trajectory_queue_depth, 1);
  SepticHermiteTrajectory reference;
  reference.assign(second.knots.data(), 2);
  EXPECT_NEAR(loop_.status().reference[0], reference.evaluate(0.5)(0), 1e-12);
  for (int64_t k = 1503; k <= 2 + 2500; ++k) feed(k);
  EXPECT_DOUBLE_EQ(loop_.status().reference[0], 0.1);
  EXPECT_EQ(loop_.status().counters.trajectory_underruns, 0) << "it ends at rest";
  EXPECT_EQ(loop_.status().counters.rejected_trajectories, 0);
  request(RequestAction::kDisable);
  feed(2503);
  EXPECT_EQ(loop_.status().trajectory_queue_depth, 0) << "a stop empties the queue";
}

TEST_F(ControlLoopTest, AQueueThatRunsDryMidMoveStopsSmoothlyCountsAndSaysWhy) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  TrajectoryRequest first = move(4, 0.0, 0.05, 1.0);
  first.knots[1].v_m_s = 0.05;  // ends moving: more was meant to follow
  ASSERT_TRUE(loop_.on_trajectory(first)) << reason();
  for (int64_t k = 3; k <= 2 + 1400; ++k) feed(k);
  EXPECT_EQ(loop_.status().counters.trajectory_underruns, 1);
  EXPECT_NE(reason().find("trajectory 4: the queue ran dry at t = 1.001 s while moving; stopping at 0.052500 m"),
            std::string::npos)
      << reason();
  EXPECT_DOUBLE_EQ(loop_.status().reference[0], 0.0525) << "at rest 0.05 m/s x 0.1 s / 2 further on";
  EXPECT_EQ(loop_.status().reference[1], 0.0);
  TrajectoryRequest late = move(5, 0.05, 0.1, 1.0);
  late.knots[0].v_m_s = 0.05;
  late.mode = TrajectoryMode::kAppend;
  EXPECT_FALSE(loop_.on_trajectory(late));
  EXPECT_NE(reason().find("trajectory 5 refused: append with no segment to follow"), std::string::npos) << reason();
  EXPECT_EQ(loop_.state(), LoopState::kRunning) << "an underrun does not fault";
}

TEST_F(ControlLoopTest, AnUnknownTrajectoryModeIsRefusedByItsValue) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  TrajectoryRequest t = move(6, 0.0, 0.05);
  t.mode = static_cast<TrajectoryMode>(7);
  EXPECT_FALSE(loop_.on_trajectory(t));
  EXPECT_NE(reason().find("trajectory 6 refused: unknown mode 7 (0 replace, 1 append)"), std::string::npos) << reason();
  EXPECT_EQ(loop_.status().counters.rejected_trajectories, 1);
}

TEST_F(ControlLoopTest, RefusesATrajectoryWhenNotRunning) {
  feed(1);
  loop_.on_trajectory(move(3, 0.0, 0.1));
  EXPECT_EQ(loop_.status().counters.rejected_trajectories, 1);
  EXPECT_NE(reason().find("controller is IDLE; enable first"), std::string::npos);
}

TEST_F(ControlLoopTest, NonFiniteAndOutOfRangeSamplesAreRejectedAndFaultWhileRunning) {
  feed(1);
  SensorSample s = sample(2);
  s.pressure_n_pa = std::nan("");
  EXPECT_EQ(loop_.on_sensor(s, now(2)).u_v, config_.controller.safe_command_v);
  EXPECT_EQ(loop_.state(), LoopState::kIdle) << "in IDLE a bad sample is only rejected";
  EXPECT_EQ(loop_.status().counters.rejected_samples, 1);
  EXPECT_NE(reason().find("pressure_n_pa = nan"), std::string::npos) << reason();

  feed(3);
  request(RequestAction::kEnable);
  feed(4);
  s = sample(5);
  s.position_m = 0.3;  // beyond the sensor's range
  const Command& c = loop_.on_sensor(s, now(5));
  EXPECT_EQ(c.u_v, config_.controller.safe_command_v);
  EXPECT_EQ(c.sensor_seq, 5) << "the bad sample is still answered";
  EXPECT_EQ(loop_.state(), LoopState::kFault);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kSensorInvalid);
  EXPECT_NE(reason().find("position_m = 0.3"), std::string::npos) << reason();
  // Latched: good samples do not clear it, enable is refused, reset does.
  feed(6);
  request(RequestAction::kEnable);
  EXPECT_EQ(loop_.state(), LoopState::kFault);
  request(RequestAction::kReset);
  EXPECT_EQ(loop_.state(), LoopState::kIdle);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kNone);
}

TEST_F(ControlLoopTest, RepeatedAndOutOfOrderSamplesAreRejectedWithoutAStep) {
  feed(1);
  request(RequestAction::kEnable);
  const double u = feed(2).u_v;
  const int64_t status_seq = loop_.status().seq;
  const Command& repeated = feed(2);
  EXPECT_EQ(repeated.sensor_seq, 2);
  EXPECT_EQ(repeated.u_v, u) << "answered with the command already applied";
  EXPECT_EQ(loop_.status().seq, status_seq + 1) << "but still answered";
  feed(1);
  EXPECT_EQ(loop_.status().counters.rejected_samples, 2);
  EXPECT_NE(reason().find("sample seq 1 refused: out of order or repeated (last seq 2)"), std::string::npos);
  EXPECT_EQ(loop_.state(), LoopState::kRunning);
}

TEST_F(ControlLoopTest, SequenceGapsAreCountedAndTheSampleIsUsed) {
  feed(1);
  feed(2);
  feed(10);  // 7 missing
  feed(11);
  EXPECT_EQ(loop_.status().counters.sequence_gaps, 7);
  EXPECT_EQ(loop_.status().counters.rejected_samples, 0);
  EXPECT_DOUBLE_EQ(loop_.status().period_us, 1000.0);
}

TEST_F(ControlLoopTest, TheWatchdogFaultsARunningLoopWithoutSamples) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  const int64_t timeout_us = static_cast<int64_t>(config_.loop.watchdog_timeout_s * 1e6);
  EXPECT_FALSE(loop_.check_watchdog(now(2) + timeout_us));  // exactly at the limit: still fine
  EXPECT_TRUE(loop_.check_watchdog(now(2) + timeout_us + 1000));
  EXPECT_EQ(loop_.state(), LoopState::kFault);
  EXPECT_EQ(loop_.status().state, LoopState::kFault) << "the status published on a trip says FAULT";
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kSensorTimeout);
  EXPECT_EQ(loop_.status().counters.watchdog_trips, 1);
  EXPECT_EQ(loop_.last_command().u_v, config_.controller.safe_command_v);
  EXPECT_NE(reason().find("watchdog 50.0 ms"), std::string::npos) << reason();
}

TEST_F(ControlLoopTest, BeyondTheSoftStrokeFaults) {
  feed(1, 0.2);
  request(RequestAction::kEnable);
  feed(2, 0.245);
  EXPECT_EQ(loop_.state(), LoopState::kFault);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kBeyondSoftStroke);
  EXPECT_EQ(loop_.last_command().u_v, config_.controller.safe_command_v);
}

TEST_F(ControlLoopTest, EstopFaultsAtOnceFromAnyState) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  request(RequestAction::kEstop);
  EXPECT_EQ(loop_.state(), LoopState::kFault);
  EXPECT_EQ(loop_.last_command().u_v, config_.controller.safe_command_v);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kEstop);
  loop_.on_request({0, 9, 42});
  EXPECT_NE(reason().find("unknown action 42"), std::string::npos);
}

TEST_F(ControlLoopTest, AStopHoldsUntilTheNextAnsweredSampleWhateverArrivesWithIt) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  // A stuck client: resets and enables around the e-stop, all before the next sample.
  request(RequestAction::kReset);
  request(RequestAction::kEstop);
  request(RequestAction::kReset);
  EXPECT_NE(reason().find("reset refused: an e-stop (request seq 0) came after the last answered sample"),
            std::string::npos) << reason();
  request(RequestAction::kEnable);
  EXPECT_EQ(loop_.state(), LoopState::kFault);
  const Command& c = feed(3);
  EXPECT_EQ(c.state, LoopState::kFault);
  EXPECT_EQ(c.u_v, config_.controller.safe_command_v);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kEstop);
  EXPECT_EQ(loop_.status().counters.requests_received, 5);
  // Answered in FAULT: from now on a reset is the operator's again.
  request(RequestAction::kReset);
  EXPECT_EQ(loop_.state(), LoopState::kIdle);
  request(RequestAction::kEnable);
  EXPECT_EQ(loop_.state(), LoopState::kRunning);
}

TEST_F(ControlLoopTest, ADisableHoldsUntilTheNextAnsweredSampleToo) {
  feed(1);
  request(RequestAction::kEnable);
  feed(2);
  loop_.on_request({0, 7, static_cast<int8_t>(RequestAction::kDisable)});
  request(RequestAction::kEnable);
  EXPECT_EQ(loop_.state(), LoopState::kIdle);
  EXPECT_NE(reason().find("enable refused: a disable (request seq 7)"), std::string::npos) << reason();
  EXPECT_EQ(feed(3).u_v, config_.controller.safe_command_v);
  request(RequestAction::kEnable);
  EXPECT_EQ(loop_.state(), LoopState::kRunning);
}

TEST_F(ControlLoopTest, ALatchedStopIsHonouredAtTheNextTickWithoutANewSample) {
  loop_.on_sample(sample(1), now(1));
  loop_.on_tick(now(1), 0);
  loop_.on_queued_request({0, 1, static_cast<int8_t>(RequestAction::kEnable)});
  loop_.on_sample(sample(2), now(2));
  EXPECT_EQ(loop_.on_tick(now(2), 0).state, LoopState::kRunning);
  // The receive thread's part: the stop is latched, not applied, and never queued.
  EXPECT_TRUE(loop_.latch_request({0, 9, static_cast<int8_t>(RequestAction::kEstop)}));
  EXPECT_FALSE(loop_.latch_request({0, 10, static_cast<int8_t>(RequestAction::kReset)}));
  EXPECT_EQ(loop_.state(), LoopState::kRunning) << "honoured by the loop's next step, not by the receiver";
  // The next tick has no new sample: the stop does not wait for one.
  const Command& c = loop_.on_tick(now(3), 0);
  EXPECT_EQ(loop_.status().counters.stale_samples, 1);
  EXPECT_EQ(c.state, LoopState::kFault);
  EXPECT_EQ(c.u_v, config_.controller.safe_command_v);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kEstop);
  EXPECT_NE(reason().find("e-stop requested (request seq 9)"), std::string::npos) << reason();
  // The reset the receiver queued after it: refused, no sample was answered since.
  loop_.on_queued_request({0, 10, static_cast<int8_t>(RequestAction::kReset)});
  EXPECT_EQ(loop_.state(), LoopState::kFault);
  EXPECT_EQ(loop_.status().counters.requests_received, 2) << "the two latch_request calls; ENABLE came queued";
  loop_.on_dropped_request();
  EXPECT_EQ(loop_.status().counters.dropped_requests, 1);
}

TEST_F(ControlLoopTest, AStopLatchedFromAnotherThreadIsHonouredAtTheNextStep) {
  feed(1);
  request(RequestAction::kEnable);
  int64_t seq = 2;
  feed(seq);
  const int64_t before = loop_.status().counters.requests_received;  // the ENABLE
  std::thread receiver([this] {
    for (int i = 0; i < 1000; ++i) (void)loop_.latch_request({0, i, static_cast<int8_t>(RequestAction::kReset)});
    (void)loop_.latch_request({0, 1000, static_cast<int8_t>(RequestAction::kEstop)});
  });
  // Steps run meanwhile; each sees the count it read, and once the count includes
  // the e-stop (the receiver's 1001st) that step has honoured it. A step reads the
  // count before the stops, so it may also honour a stop latched in between, with a
  // count that does not hold it yet: faulted then, and the next step's count holds it.
  // The resets never stop the loop.
  bool faulted = false;
  for (int k = 0; k < 100000 && !faulted; ++k) {
    const Command& c = feed(++seq);
    const int64_t received = loop_.status().counters.requests_received;
    if (received == before + 1001) {
      EXPECT_EQ(c.state, LoopState::kFault) << "the count came with the stop";
      faulted = true;
    } else {
      EXPECT_NE(c.state, LoopState::kIdle) << received;
      faulted = c.state == LoopState::kFault;
    }
  }
  receiver.join();
  if (loop_.status().counters.requests_received != before + 1001) feed(++seq);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kEstop);
  EXPECT_EQ(loop_.status().counters.requests_received, before + 1001);
}

// Two loops on one script: `jumped` sees the utime step `jump_us` ahead at sample
// `at` (and every sample after it keeps that offset), `nominal` sees 1 ms steps.
// The carriage moves slowly with a velocity channel and constant pressures, so
// that a re-seeded filter and a running one agree, and nothing but the law's dt
// and the trajectory's clock could tell the two apart.
struct TwinRun {
  std::vector<double> jumped_u, nominal_u;
  StatusReport jumped_status, nominal_status;
};

TwinRun run_twins(const ProcessConfig& config, int64_t jump_us, int at = 100, int n = 300) {
  ControlLoop jumped(config.controller, config.loop), nominal(config.controller, config.loop);
  TwinRun out;
  for (int k = 1; k <= n; ++k) {
    SensorSample s = sample_at(k, 0.002 * std::sin(0.01 * k));
    s.velocity_m_s = 0.002 * 0.01 * 1e3 * std::cos(0.01 * k);
    SensorSample j = s;
    if (k >= at) j.utime_us += jump_us;
    const int64_t now = 5000000 + 1000 * k;
    if (k == 20) {
      for (ControlLoop* loop : {&jumped, &nominal}) loop->on_request({0, 1, static_cast<int8_t>(RequestAction::kEnable)});
    }
    if (k == 30) {
      TrajectoryRequest t;
      t.seq = 1;
      t.num_knots = 2;
      t.knots[0] = {0.0, s.position_m, 0, 0, 0};
      t.knots[1] = {1.0, s.position_m + 0.01, 0, 0, 0};
      for (ControlLoop* loop : {&jumped, &nominal}) EXPECT_TRUE(loop->on_trajectory(t)) << loop->status().reason.data();
    }
    out.jumped_u.push_back(jumped.on_sensor(j, now).u_v);
    out.nominal_u.push_back(nominal.on_sensor(s, now).u_v);
  }
  out.jumped_status = jumped.status();
  out.nominal_status = nominal.status();
  return out;
}

TEST_F(ControlLoopTest, AUtimeGapIntegratesOneNominalPeriodAndIsCounted) {
  // 30 ms ahead: beyond 10 periods, within the 50 ms watchdog.
  const TwinRun run = run_twins(config_, 30000);
  EXPECT_EQ(run.jumped_status.counters.time_gaps, 1);
  EXPECT_EQ(run.nominal_status.counters.time_gaps, 0);
  EXPECT_EQ(run.jumped_status.state, LoopState::kRunning);
  EXPECT_EQ(run.jumped_status.trajectory_seq, 1);
  // The trajectory's clock took one period over the gap: it reports the nominal run's time,
  // 30 ms behind the jumped samples' utime.
  EXPECT_EQ(run.jumped_status.trajectory_time_s, run.nominal_status.trajectory_time_s);
  EXPECT_DOUBLE_EQ(run.nominal_status.trajectory_time_s, 0.271);  // from sample 29 (taken on receipt) to 300
  // No command beyond what the nominal period gives: the same commands, sample by
  // sample, the gap's answer included (the laws, the filters' seeds and the
  // trajectory's clock all took one period).
  for (std::size_t k = 0; k < run.jumped_u.size(); ++k) {
    ASSERT_EQ(run.jumped_u[k], run.nominal_u[k]) << "sample " << k + 1;
  }
  // And the law was at work: commands that move, inside the rails.
  int inside = 0;
  for (std::size_t k = 20; k < run.nominal_u.size(); ++k) {
    inside += std::abs(run.nominal_u[k]) > 1e-3 && std::abs(run.nominal_u[k]) < config_.controller.u_max_v;
  }
  EXPECT_GT(inside, 200);
  // The same script without the bound (1000 periods) integrates the 31 ms: the test can fail.
  ProcessConfig unbounded = config_;
  unbounded.loop.max_dt_periods = 1000.0;
  unbounded.loop.watchdog_timeout_s = 2.0;
  const TwinRun raw = run_twins(unbounded, 30000);
  EXPECT_EQ(raw.jumped_status.counters.time_gaps, 0);
  EXPECT_NE(raw.jumped_u[99], raw.nominal_u[99]);
}

TEST_F(ControlLoopTest, AOneSecondGapWithALongWatchdogStillGivesTheNominalCommand) {
  ProcessConfig config = config_;
  config.loop.watchdog_timeout_s = 2.0;
  const TwinRun run = run_twins(config, 1000000);
  EXPECT_EQ(run.jumped_status.counters.time_gaps, 1);
  for (std::size_t k = 0; k < run.jumped_u.size(); ++k) ASSERT_EQ(run.jumped_u[k], run.nominal_u[k]) << k + 1;
}

TEST_F(ControlLoopTest, AUtimeJumpBeyondTheWatchdogFaultsWithItsOwnCodeAndSaysHowFar) {
  for (const int64_t jump_us : {int64_t{1000000}, int64_t{3600} * 1000000, int64_t{1} << 62}) {
    ControlLoop loop(config_.controller, config_.loop);
    loop.on_sensor(sample(1), now(1));
    loop.on_request({0, 1, static_cast<int8_t>(RequestAction::kEnable)});
    loop.on_sensor(sample(2), now(2));
    SensorSample s = sample(3);
    s.utime_us = sample(2).utime_us + jump_us;
    const Command& c = loop.on_sensor(s, now(3));
    EXPECT_EQ(c.u_v, config_.controller.safe_command_v) << jump_us;
    EXPECT_EQ(c.sensor_seq, 3);
    EXPECT_EQ(loop.status().fault_code, FaultCode::kSampleClockJump) << jump_us;
    EXPECT_EQ(loop.status().counters.time_gaps, 1);
    const std::string reason = loop.status().reason.data();
    EXPECT_NE(reason.find("utime jumped " + std::to_string(jump_us) + " us"), std::string::npos) << reason;
    EXPECT_NE(reason.find("beyond the watchdog's 50.0 ms"), std::string::npos) << reason;
  }
  // While IDLE the same jump is a gap, no fault: the watchdog does not run there either.
  feed(1);
  SensorSample s = sample(2);
  s.utime_us += 1000000;
  loop_.on_sensor(s, now(2));
  EXPECT_EQ(loop_.state(), LoopState::kIdle);
  EXPECT_EQ(loop_.status().counters.time_gaps, 1);
}

TEST_F(ControlLoopTest, UtimeThatGoesBackOrRepeatsIsRefusedAsBefore) {
  feed(1);
  request(RequestAction::kEnable);
  const double u = feed(2).u_v;
  for (const int64_t utime : {sample(2).utime_us, sample(2).utime_us - 500, std::numeric_limits<int64_t>::min()}) {
    SensorSample s = sample(3);  // a new seq
    s.utime_us = utime;
    const Command& c = loop_.on_sensor(s, now(3));
    EXPECT_EQ(c.u_v, u) << "answered with the previous command";
    EXPECT_NE(reason().find("does not increase"), std::string::npos) << reason();
  }
  EXPECT_EQ(loop_.status().counters.rejected_samples, 3);
  EXPECT_EQ(loop_.status().counters.time_gaps, 0);
  EXPECT_EQ(loop_.state(), LoopState::kRunning);
}

TEST_F(ControlLoopTest, HugeSeqGapsSaturateInsteadOfOverflowing) {
  SensorSample s = sample(1);
  s.seq = std::numeric_limits<int64_t>::min();
  loop_.on_sensor(s, now(1));
  s = sample(2);
  s.seq = std::numeric_limits<int64_t>::max();
  loop_.on_sensor(s, now(2));
  EXPECT_EQ(loop_.status().counters.sequence_gaps, std::numeric_limits<int64_t>::max());
  EXPECT_EQ(loop_.status().counters.rejected_samples, 0);
}

TEST_F(ControlLoopTest, AfterTheWatchdogsSilenceANewStreamIsTakenAsItComes) {
  for (int64_t k = 1; k <= 10; ++k) feed(k);
  // Seq and utime back to the start without a pause: out of order, refused.
  loop_.on_sensor(sample(1), now(11));
  EXPECT_EQ(loop_.status().counters.rejected_samples, 1);
  // The source restarts after more than the watchdog's silence: a new stream.
  const int64_t later = now(11) + 60000;
  const Command& c = loop_.on_sensor(sample(1), later);
  EXPECT_EQ(c.sensor_seq, 1);
  EXPECT_EQ(loop_.status().counters.rejected_samples, 1) << "taken, not refused";
  EXPECT_EQ(loop_.status().counters.time_gaps, 1);
  loop_.on_sensor(sample(2), later + 1000);
  EXPECT_EQ(loop_.status().counters.rejected_samples, 1);
  request(RequestAction::kEnable);
  EXPECT_EQ(loop_.state(), LoopState::kRunning);
  // While RUNNING the same silence is first the watchdog's fault.
  loop_.on_sensor(sample(3), later + 1000 + 60000);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kSensorTimeout);
  EXPECT_EQ(loop_.status().counters.time_gaps, 2);
}

TEST_F(ControlLoopTest, InternalClockStepsOnTheNewestSampleAndCountsStaleOnes) {
  loop_.on_sample(sample(1), now(1));
  loop_.on_sample(sample(2), now(2));  // newer: replaces sample 1
  EXPECT_EQ(loop_.on_tick(now(2), 0).sensor_seq, 2);
  loop_.on_tick(now(3), 0);  // nothing new
  EXPECT_EQ(loop_.status().counters.stale_samples, 1);
  request(RequestAction::kEnable);
  for (int k = 0; k < 10; ++k) loop_.on_tick(now(4 + k), 1);  // late every time
  EXPECT_EQ(loop_.status().counters.missed_deadlines, 10);
  EXPECT_EQ(loop_.state(), LoopState::kFault);
  EXPECT_EQ(loop_.status().fault_code, FaultCode::kOverrunStreak);
}

TEST_F(ControlLoopTest, ADegenerateModelFaultsInsteadOfDividing) {
  ProcessConfig p = config_;
  p.controller.amsmc.common.g_min = 1e12;  // every g is now "degenerate"
  ControlLoop loop(p.controller, p.loop);
  loop.on_sensor(sample(1), now(1));
  loop.on_request({0, 0, static_cast<int8_t>(RequestAction::kEnable)});
  EXPECT_EQ(loop.on_sensor(sample(2), now(2)).u_v, p.controller.safe_command_v);
  EXPECT_EQ(loop.status().fault_code, FaultCode::kControlInvalid);
  EXPECT_NE(std::string(loop.status().reason.data()).find("degenerate g"), std::string::npos);
}

}  // namespace
}  // namespace amsmc

namespace amsmc {
namespace {

TEST_F(ControlLoopTest, AnotherControllerOnTheChannelsFaultsItInAnyStateAndKeepsBeingCounted) {
  const ProcessConfig config = load_process_config(kConfig);
  ControlLoop loop(config.controller, config.loop, 0x1122334455667788);
  loop.on_sensor(sample(1), now(1));
  EXPECT_EQ(loop.last_command().instance_id, 0x1122334455667788) << "every command carries the instance id";
  EXPECT_EQ(loop.status().instance_id, 0x1122334455667788);
  // IDLE: a stale controller answering the same samples is a fault too.
  loop.on_foreign_source(0x0abc);
  EXPECT_EQ(loop.state(), LoopState::kFault);
  EXPECT_EQ(loop.status().fault_code, FaultCode::kForeignController);
  EXPECT_STREQ(loop.status().reason.data(),
               "another controller (instance 0000000000000abc) publishes on this controller's channels");
  EXPECT_EQ(loop.on_sensor(sample(2), now(2)).u_v, config.controller.safe_command_v);
  loop.on_foreign_source(0x0abc);
  EXPECT_EQ(loop.status().counters.foreign_messages, 2);
  EXPECT_EQ(loop.status().foreign_instance_id, 0x0abc);
  // RESET while the other is still there: the next of its messages faults again.
  loop.on_request({0, 0, static_cast<int8_t>(RequestAction::kReset)});
  EXPECT_EQ(loop.state(), LoopState::kIdle);
  loop.on_request({0, 0, static_cast<int8_t>(RequestAction::kEnable)});
  EXPECT_EQ(loop.state(), LoopState::kRunning);
  loop.on_foreign_source(0);
  EXPECT_EQ(loop.state(), LoopState::kFault);
  EXPECT_NE(std::string(loop.status().reason.data()).find("does not decode"), std::string::npos);
  EXPECT_EQ(loop.last_command().u_v, config.controller.safe_command_v);
}


// A scripted rail-to-rail oscillation: the loop holds 0 and the position jumps
// between +-5 mm every 30 samples at sample_at's pressures (S changes sign,
// and U with it, at the rails).
// It counts how often the command went from one rail to the other; the
// scripted positions do not answer the command.
class Ringer {
 public:
  explicit Ringer(const ProcessConfig& config) : loop_(config.controller, config.loop) {
    loop_.on_sensor(sample_at(1), 5001000);
    loop_.on_request({0, 0, static_cast<int8_t>(RequestAction::kEnable)});
  }
  /// `steps` more running samples (or until the ratio changes, with `until_change`).
  void run(int64_t steps, bool until_change = false) {
    const double ratio = loop_.status().inertia_ratio;
    for (int64_t k = 0; k < steps; ++k, ++seq_) {
      // The phase is the running sample's: seq 2 is the first (seq 1 came before enable).
      const double y = ((seq_ - 2) / 30) % 2 == 0 ? 0.005 : -0.005;
      const Command& c = loop_.on_sensor(sample_at(seq_, y), 5000000 + 1000 * seq_);
      if (std::abs(loop_.status().u_unsaturated_v) > std::abs(c.u_v)) {
        const int rail = c.u_v > 0.0 ? 1 : -1;
        reversals_ += (rail_ != 0 && rail != rail_) ? 1 : 0;
        rail_ = rail;
      }
      if (until_change && loop_.status().inertia_ratio != ratio) {
        ++seq_;
        return;
      }
    }
  }
  [[nodiscard]] double ratio() const { return loop_.status().inertia_ratio; }
  [[nodiscard]] std::string reason() const { return loop_.status().reason.data(); }
  [[nodiscard]] int reversals() const { return reversals_; }
  ControlLoop& loop() { return loop_; }

 private:
  ControlLoop loop_;
  int64_t seq_ = 2;
  int rail_ = 0;
  int reversals_ = 0;
};

TEST_F(ControlLoopTest, ARailToRailOscillationBoundsTheModelsMassAndSaysWhy) {
  ProcessConfig config = config_;
  config.controller.backoff.enabled = true;
  config.controller.backoff.floor = 0.5;
  config.controller.inertia.enabled = false;  // the scripted jumps would excite it
  config.controller.dead_time.enabled = false;  // nor does it wait for a dead time (next tests)
  Ringer r(config);
  ASSERT_EQ(r.loop().state(), LoopState::kRunning);
  // Reversals 30 ms apart: the leaky count (1 - q^k) / (1 - q), q = e^-0.06, is
  // 5.89 at k = 7 and 6.55 at k = 8. The first detection is at the 8th reversal.
  r.run(1000, true);
  EXPECT_EQ(r.reversals(), 8);
  EXPECT_DOUBLE_EQ(r.ratio(), 0.8);
  EXPECT_NE(r.reason().find("saturating oscillation"), std::string::npos) << r.reason();
  EXPECT_NE(r.reason().find("bounded to 0.80 of model.mass_kg"), std::string::npos) << r.reason();
  // It keeps ringing: 0.64, then the floor; disable and enable keep the bound.
  r.run(3000);
  EXPECT_DOUBLE_EQ(r.ratio(), 0.5);
  r.loop().on_request({0, 0, static_cast<int8_t>(RequestAction::kDisable)});
  r.run(1);  // a disable holds until the loop has answered a sample
  r.loop().on_request({0, 0, static_cast<int8_t>(RequestAction::kEnable)});
  r.run(1);
  EXPECT_DOUBLE_EQ(r.ratio(), 0.5) << "a rig that rang once rings again at the gain that made it";
  EXPECT_EQ(r.loop().state(), LoopState::kRunning);
}

TEST_F(ControlLoopTest, WithoutTheBackoffTheSameOscillationLeavesTheMass) {
  ProcessConfig config = config_;
  config.controller.backoff.enabled = false;
  config.controller.inertia.enabled = false;
  Ringer r(config);
  r.run(2000);
  EXPECT_DOUBLE_EQ(r.ratio(), 1.0);
  EXPECT_EQ(r.reason().find("saturating oscillation"), std::string::npos);
  EXPECT_GE(r.reversals(), 60) << "the script rings the valve from rail to rail";
}

TEST_F(ControlLoopTest, WithTheDeadTimeEstimatorTheBackoffWaitsForItsDeadTime) {
  // The scripted pressures never move, so the estimator never applies a dead time
  // (its gain stays below min_gain): the backoff waits for one, and counts nothing.
  ProcessConfig config = config_;
  config.controller.backoff.enabled = true;
  config.controller.inertia.enabled = false;
  config.controller.dead_time.enabled = true;
  Ringer r(config);
  r.run(3000);
  EXPECT_EQ(r.loop().status().dead_time_s, 0.0);
  EXPECT_GE(r.reversals(), 90);
  EXPECT_DOUBLE_EQ(r.ratio(), 1.0);
  EXPECT_EQ(r.reason().find("saturating oscillation"), std::string::npos);
}

TEST_F(ControlLoopTest, TheBackoffBoundsTheInertiaEstimatorsRatioItDoesNotMultiplyIt) {
  ProcessConfig config = config_;
  config.controller.backoff.enabled = true;
  config.controller.inertia.enabled = true;
  config.controller.inertia.ratio_initial = 0.7;
  config.controller.inertia.min_updates = 1000000000;  // it stays at 0.7
  config.controller.dead_time.enabled = false;
  Ringer r(config);
  EXPECT_DOUBLE_EQ(r.ratio(), 0.7);
  // The first detection (0.8 > 0.7) changes nothing the model sees; the second does.
  while (r.reason().find("bounded to 0.80") == std::string::npos && r.reversals() < 100) r.run(1);
  EXPECT_DOUBLE_EQ(r.ratio(), 0.7);
  r.run(5000, true);
  EXPECT_NE(r.reason().find("bounded to 0.64"), std::string::npos) << r.reason();
  EXPECT_DOUBLE_EQ(r.ratio(), 0.64) << "min(0.7, 0.8^2)";
}

TEST_F(ControlLoopTest, ThePapersLawRunsOnTheIdentifiedModelNoMassEstimateNoBackoff) {
  // The same ringing and the same estimator settings as above: with amsmc the model's
  // mass is 0.7 of model.mass_kg from the start and the backoff bounds it further.
  ProcessConfig config = config_;
  config.controller.law = "amsmc-paper";
  config.controller.backoff.enabled = true;
  config.controller.inertia.enabled = true;
  config.controller.inertia.ratio_initial = 0.7;
  config.controller.inertia.min_updates = 1000000000;
  config.controller.dead_time.enabled = false;
  Ringer r(config);
  EXPECT_EQ(std::string(r.loop().status().law), "amsmc-paper");
  EXPECT_DOUBLE_EQ(r.ratio(), 1.0);
  r.run(3000);
  EXPECT_GE(r.reversals(), 8) << "it rings enough for the backoff to have fired";
  EXPECT_DOUBLE_EQ(r.ratio(), 1.0);
  EXPECT_EQ(r.reason().find("saturating oscillation"), std::string::npos) << r.reason();
}

}  // namespace
}  // namespace amsmc
