// A control step allocates nothing: every law of law_names() (backstepping and
// passivity among them) and the generic ones on the n = 2 plant, the model, the
// reference and the differentiator, with the global allocator instrumented.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <new>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/core/mass_spring_damper.hpp"

namespace {
std::atomic<long> g_allocations{0};
std::atomic<bool> g_counting{false};
}  // namespace

void* operator new(std::size_t size) {
  if (g_counting.load(std::memory_order_relaxed)) g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(size == 0 ? 1 : size)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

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
      load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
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

}  // namespace
}  // namespace amsmc
