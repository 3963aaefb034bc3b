// A control step allocates nothing: every law of law_names() (backstepping and
// passivity among them) and the generic ones on the n = 2 plant, the model, the
// reference and the differentiator, the loop taking live gain changes, and the
// loop's stop latch, request queue, time gaps and new streams, with the global
// allocator instrumented.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <memory>
#include <new>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/config/live_config.hpp"
#include "amsmc/config/process_config.hpp"
#include "amsmc/core/mass_spring_damper.hpp"
#include "amsmc/loop/control_loop.hpp"
#include "amsmc/loop/evicting_queue.hpp"

#include "counting_allocator.hpp"

namespace amsmc {
namespace {

class CountAllocations {
 public:
  CountAllocations() { g_allocations = 0; g_counting = true; }
  ~CountAllocations() { g_counting = false; }
  long count() const { return g_allocations.load(); }
};

TEST(NoAllocation, TheCounterSeesAnAllocationSoTheTestCanFail) {
  CountAllocations counter;
  // A volatile pointer keeps the compiler from eliding the pair.
  void* volatile p = ::operator new(16);
  ::operator delete(p);
  EXPECT_EQ(counter.count(), 1);
}

TEST(NoAllocation, AControlStepOfEveryLawAllocatesNothing) {
  const ControllerConfig config =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/cpp/tests/data/controller_fixture.toml");
  const auto knots = load_trajectory_knots(std::string(AMSMC_SOURCE_DIR) + "/config/trajectories/paper_like.toml");
  const PneumaticControlModel model(config.model);
  for (const std::string& name : law_names()) {
    auto law = make_law(config, name);
    SepticHermiteTrajectory trajectory;
    FilteredDifferentiator velocity(config.velocity.tau_s, config.velocity.order);
    PneumaticControlModel::State x;
    x << 0.0, 0.0, 4.0e5, 4.3e5;
    CountAllocations counter;
    // Assigning a trajectory is part of the loop too (trajectories arrive at run time).
    (void)trajectory.assign(knots.data(), static_cast<int>(knots.size()));
    double sum = 0.0;
    for (int k = 0; k < 9000; ++k) {
      const double t = k * 1e-3;
      const auto r = trajectory.evaluate(t);
      x(0) = r(0) + 1e-4 * std::sin(50 * t);
      x(1) = velocity.update(x(0), 1e-3);
      const ControlOutput out = law->compute(model.evaluate(x), r.head<4>(), 1e-3);
      sum += out.u;
    }
    (void)trajectory.check_limits(TrajectoryLimits{}, 0.0);
    EXPECT_EQ(counter.count(), 0) << name << " (sum " << sum << ")";
  }
}

// 5 s of a 50 mm, 3 rad/s swing about a reference held at 0: far enough off that the
// law saturates and its estimates meet their sets; `each` sees every step's output.
template <class Each>
void swing(ControlLaw<3>& law, const PneumaticControlModel& model, Each each) {
  PneumaticControlModel::State x;
  x << 0.0, 0.0, 4.0e5, 4.3e5;
  for (int k = 0; k < 5000; ++k) {
    const double t = k * 1e-3;
    x(0) = 0.05 * std::sin(3 * t);
    x(1) = 0.15 * std::cos(3 * t);
    each(law.compute(model.evaluate(x), Reference<3>::Zero(), 1e-3));
  }
}

TEST(NoAllocation, ThePapersAmsmcOnItsBoundsAllocatesNothing) {
  // Fast adaptation, so that the projection of eqs. 28-30 and the retraction run too.
  ControllerConfig config =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/cpp/tests/data/controller_fixture.toml");
  const PneumaticControlModel model(config.model);
  PaperAmsmcParameters<3> p = config.amsmc_paper;
  p.gamma_c *= 100.0;
  p.gamma_k *= 100.0;
  p.theta_bound = 200.0;
  PaperAmsmc<3> law(p);
  int saturated = 0, on_ball = 0, on_box = 0;
  CountAllocations counter;
  swing(law, model, [&](const ControlOutput& out) {
    saturated += out.saturated ? 1 : 0;
    on_ball += law.adaptive_gains().norm() > 0.999 * p.theta_bound ? 1 : 0;
    const Eigen::Vector2d c = law.surface_slopes();
    on_box += (c.array() == p.c_min.array() || c.array() == p.c_bound.array()).any() ? 1 : 0;
  });
  EXPECT_EQ(counter.count(), 0);
  EXPECT_GT(saturated, 0) << "the saturated branch ran";
  EXPECT_GT(on_ball, 0) << "theta_hat reached the ball of eq. 28";
  EXPECT_GT(on_box, 0) << "c_hat reached its box";
}

TEST(NoAllocation, AmsmcWithEveryRobustAdaptationOptionAllocatesNothing) {
  ControllerConfig config =
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/cpp/tests/data/controller_fixture.toml");
  const PneumaticControlModel model(config.model);
  for (auto mode : {SaturatedAdaptation::kLeak, SaturatedAdaptation::kConditional}) {
    AdaptiveMovingSmcParameters<3> p = config.amsmc;
    p.leakage_c = 1.0;
    p.leakage_theta = 1.0;
    p.theta_normalisation = 10.0;
    p.c_normalisation = 1.0;
    p.saturated_adaptation = mode;
    p.gamma_c *= 100.0;  // fast adaptation, so that c_hat meets its box
    AdaptiveMovingSmc<3> law(p);
    int saturated = 0;
    CountAllocations counter;
    swing(law, model, [&](const ControlOutput& out) { saturated += out.saturated ? 1 : 0; });
    EXPECT_EQ(counter.count(), 0) << static_cast<int>(mode);
    EXPECT_GT(saturated, 0) << "the saturated branch ran";
  }
}

TEST(NoAllocation, TheLoopTakingLiveChangesAllocatesNothing) {
  // The receiving side checks a change and builds its law (it allocates there); handing it
  // over (offer_change) and every step that takes one allocate nothing.
  const ProcessConfig config = load_process_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  ControlLoop loop(config.controller, config.loop);
  const LiveConfig live(config);
  const LiveConfig::Proposal changes[2] = {live.propose("amsmc.leakage_theta = 0.02\namsmc.gamma_theta = [900.0, 1e-6]", "a"),
                                           live.propose("amsmc.leakage_theta = 0.005\namsmc.leakage_c = 2.0", "b")};
  ASSERT_TRUE(changes[0].accepted && changes[1].accepted) << changes[0].reason << changes[1].reason;
  auto sample = [](int64_t k) {
    const double t = 1e-3 * static_cast<double>(k);
    return SensorSample{1000000 + 1000 * k, k, 0.01 * std::sin(3.0 * t), std::nan(""), 4.0e5 + 1e4 * std::sin(5.0 * t),
                        4.3e5};
  };
  for (int64_t k = 1; k <= 10; ++k) (void)loop.on_sensor(sample(k), 5000000 + 1000 * k);
  loop.on_request({0, 0, static_cast<int8_t>(RequestAction::kEnable)});
  int offered = 0;
  CountAllocations counter;
  for (int64_t k = 11; k <= 3000; ++k) {
    if (k % 100 == 0) {
      const LiveConfig::Proposal& c = changes[(k / 100) % 2];
      offered += loop.offer_change(*c.law, c.sha256) ? 1 : 0;
    }
    (void)loop.on_sensor(sample(k), 5000000 + 1000 * k);
  }
  EXPECT_EQ(counter.count(), 0);
  EXPECT_EQ(offered, 30);  // every 100th step of 11..3000
  EXPECT_EQ(loop.changes_taken(), 30);
  EXPECT_EQ(loop.state(), LoopState::kRunning);
}

TEST(NoAllocation, TheGenericLawOnTheSecondPlantAllocatesNothing) {
  const MassSpringDamper plant({});
  AdaptiveMovingSmcParameters<2> p;
  p.c_initial << 5.0;
  p.gamma_c << 1.0;
  p.c_min << 1.0;
  p.c_max << 50.0;
  p.c_bound << 100.0;
  AdaptiveMovingSmc<2> law(p);
  CountAllocations counter;
  for (int k = 0; k < 1000; ++k) {
    (void)law.compute(plant.evaluate(MassSpringDamper::State(0.01 * k, 0.0)), Reference<2>(0.0, 0.0, 0.0), 1e-3);
  }
  EXPECT_EQ(counter.count(), 0);
}

TEST(NoAllocation, BacksteppingAndPassivityOnTheSecondPlantAllocateNothing) {
  const MassSpringDamper plant({});
  BacksteppingParameters<2> b;
  b.k << 5.0, 5.0;
  b.rho = 1.0;  // the tanh term too
  Backstepping<2> backstepping(b);
  PassivityBasedControl<2> passivity(PassivityParameters{});
  CountAllocations counter;
  double sum = 0.0;
  for (int k = 0; k < 1000; ++k) {
    const auto terms = plant.evaluate(MassSpringDamper::State(0.01 * k, 0.0));
    sum += backstepping.compute(terms, Reference<2>(0.0, 0.0, 0.0), 1e-3).u;
    sum += passivity.compute(terms, Reference<2>(0.0, 0.0, 0.0), 1e-3).u;
  }
  EXPECT_EQ(counter.count(), 0) << "(sum " << sum << ")";
}

TEST(NoAllocation, TheLoopsStopLatchQueueGapsAndNewStreamsAllocateNothing) {
  const ProcessConfig config = load_process_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  ControlLoop loop(config.controller, config.loop);
  auto queue = std::make_unique<EvictingQueue<Request, 16>>();
  SensorSample s;
  s.velocity_m_s = 0.0 / 0.0;
  s.pressure_p_pa = 4.0e5;
  s.pressure_n_pa = 4.2e5;
  int64_t utime = 1000000, now = 5000000;
  CountAllocations counter;
  for (int64_t k = 1; k <= 3000; ++k) {
    s.seq = k;
    utime += k % 100 == 0 ? 30000 : (k % 1000 == 550 ? 2000000 : 1000);  // gaps, and jumps that fault
    now += k % 1000 == 730 ? 100000 : 1000;                              // silences: new streams
    s.utime_us = utime;
    s.position_m = 0.001 * std::sin(0.01 * static_cast<double>(k));
    if (k % 50 == 10) {
      for (int8_t a : {int8_t{4}, int8_t{1}, int8_t{99}, int8_t{1}}) {
        if (!loop.latch_request({0, k, a})) queue->push({0, k, a});
      }
    }
    if (k % 333 == 0) (void)loop.latch_request({0, k, static_cast<int8_t>(RequestAction::kEstop)});
    if (k % 250 == 0) loop.on_request({0, k, static_cast<int8_t>(RequestAction::kDisable)});
    loop.honour_stops();
    Request r;
    while (queue->try_pop(r)) loop.on_queued_request(r);
    loop.on_sample(s, now);
    (void)loop.on_tick(now, 0);
  }
  EXPECT_EQ(counter.count(), 0);
  EXPECT_EQ(loop.status().counters.time_gaps, 30 + 3 + 3) << "the gaps, the jumps and the new streams were taken";
  EXPECT_GT(loop.status().counters.requests_received, 200);
}

TEST(NoAllocation, TheTrajectoryQueueItsAppendsAndItsStopAllocateNothing) {
  const ProcessConfig config = load_process_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  ControlLoop loop(config.controller, config.loop);
  auto segment = std::make_unique<TrajectoryRequest>();
  SensorSample s;
  s.velocity_m_s = 0.0 / 0.0;
  s.pressure_p_pa = 4.0e5;
  s.pressure_n_pa = 4.2e5;
  s.position_m = 0.0;
  CountAllocations counter;
  for (int64_t k = 1; k <= 6000; ++k) {
    s.seq = k;
    s.utime_us = 1000000 + 1000 * k;
    (void)loop.on_sensor(s, s.utime_us);
    if (k == 2) loop.on_request({0, k, static_cast<int8_t>(RequestAction::kEnable)});
    // Segments of 0.5 s at 0.01 m/s, each continuing the last: replace, then appends
    // until the queue is full (a refusal), then none after 3 s: an underrun and its stop.
    if (k >= 3 && k <= 3000 && k % 100 == 3) {
      const double t0 = 0.0, y0 = 0.005 * static_cast<double>((k - 3) / 100);
      segment->seq = k;
      segment->mode = k == 3 ? TrajectoryMode::kReplace : TrajectoryMode::kAppend;
      segment->num_knots = 2;
      segment->knots[0] = {t0, y0, 0.01, 0, 0};
      segment->knots[1] = {t0 + 0.5, y0 + 0.005, 0.01, 0, 0};
      (void)loop.on_trajectory(*segment);
    }
  }
  EXPECT_EQ(counter.count(), 0);
  EXPECT_EQ(loop.status().counters.trajectory_underruns, 1) << "the queue ran dry and stopped";
  EXPECT_GT(loop.status().counters.rejected_trajectories, 0) << "the full queue refused";
}

}  // namespace
}  // namespace amsmc
