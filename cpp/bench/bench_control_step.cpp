// make bench: one control step per law on the pneumatic model (n = 3), i.e.
// what the loop does per sample besides I/O: velocity estimate, reference
// evaluation, f and g from the model, and the law with its adaptation. The two
// estimators the shipped controller adds per sample (inertia, dead time) are
// measured on their own beside them, so that their share of a step is a ratio
// of medians of one run.
//
// The loop's own step (ControlLoop::on_sensor: the stop latch polled, a live
// change checked for and the dt bound checked on every sample, with the
// filters, the estimators and the status around AMSMC's step) runs in the same
// binary: amsmc_loop on 1 ms samples, amsmc_loop_gap on samples 20 ms apart
// (every one a gap: re-seeded, one nominal period), amsmc_loop_live_changes on
// 1 ms samples with a live gain change taken every 100 steps, and the latch on
// its own (stop_latch_poll: nothing latched; stop_latch_honour: a DISABLE
// latched and honoured each time). amsmc_loop_sine and amsmc_loop_streamed
// track one sine, as one 256-knot trajectory and as four queued segments: their
// ratio is the trajectory queue's cost per step. Loading the controller file, once at start,
// is measured too (config_load, config_unknown_key_check).
//
// Besides Google Benchmark's table it prints one line per benchmark,
//   bench: <name>_step_median <value> us   (config_*: <name>_median)
// the median over repetitions, the loop's steps over AMSMC's law step of the
// same run, and the step with live changes over the one without.

#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "amsmc/config/controller_config.hpp"
#include "amsmc/config/live_config.hpp"
#include "amsmc/config/process_config.hpp"
#include "amsmc/settings/schema.hpp"
#include "amsmc/settings/toml_reader.hpp"
#include "amsmc/core/dead_time_estimator.hpp"
#include "amsmc/core/inertia_estimator.hpp"
#include "amsmc/core/mass_spring_damper.hpp"
#include "amsmc/loop/control_loop.hpp"

#ifndef AMSMC_SOURCE_DIR
#error "AMSMC_SOURCE_DIR must point at the repository"
#endif

namespace {

const amsmc::ControllerConfig& reference_config() {
  static const amsmc::ControllerConfig config =
      amsmc::load_controller_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  return config;
}

const amsmc::SepticHermiteTrajectory& paper_trajectory() {
  static const amsmc::SepticHermiteTrajectory trajectory = [] {
    const auto knots =
        amsmc::load_trajectory_knots(std::string(AMSMC_SOURCE_DIR) + "/config/trajectories/paper_like.toml");
    amsmc::SepticHermiteTrajectory t;
    (void)t.assign(knots.data(), static_cast<int>(knots.size()));
    return t;
  }();
  return trajectory;
}

void pneumatic_step(benchmark::State& state, const std::string& law_name) {
  const amsmc::ControllerConfig& config = reference_config();
  const amsmc::PneumaticControlModel model(config.model);
  auto law = amsmc::make_law(config, law_name);
  amsmc::FilteredDifferentiator velocity(config.velocity.tau_s, config.velocity.order);
  const amsmc::SepticHermiteTrajectory& trajectory = paper_trajectory();
  const double dt = 1.0e-3;
  double t = 0.0;
  amsmc::PneumaticControlModel::State x;
  x << 0.0, 0.0, 4.0e5, 4.3e5;
  for (auto _ : state) {
    // Move through the trajectory so that branches and segments vary.
    t += dt;
    if (t > 9.0) t = 0.0;
    const auto r = trajectory.evaluate(t);
    x(0) = r(0) + 1.0e-4;
    x(1) = velocity.update(x(0), dt);
    const auto terms = model.evaluate(x);
    const amsmc::ControlOutput out = law->compute(terms, r.head<4>(), dt);
    benchmark::DoNotOptimize(out);
  }
}

void msd_amsmc_step(benchmark::State& state) {
  const amsmc::MassSpringDamper model({});
  amsmc::AdaptiveMovingSmcParameters<2> p;
  p.c_initial << 20.0;
  p.gamma_c << 1.0;
  p.c_min << 1.0;
  p.c_max << 100.0;
  p.c_bound << 200.0;
  amsmc::AdaptiveMovingSmc<2> law(p);
  double t = 0.0;
  for (auto _ : state) {
    t += 1.0e-3;
    amsmc::MassSpringDamper::State x(std::sin(t), std::cos(t));
    amsmc::Reference<2> r(0.0, 0.0, 0.0);
    benchmark::DoNotOptimize(law.compute(model.evaluate(x), r, 1.0e-3));
  }
}

// One update each, on signals that keep them fitting (excited, no gate closed).
void dead_time_update(benchmark::State& state) {
  amsmc::DeadTimeEstimator est(reference_config().dead_time);
  double t = 0.0, w_late = 0.0;
  for (auto _ : state) {
    t += 1.0e-3;
    // The 170 Hz part keeps the command's steps above min_excitation, so every update fits.
    const double w = 300.0 * std::sin(2.0 * M_PI * 3.0 * t) + 100.0 * std::sin(2.0 * M_PI * 170.0 * t);
    benchmark::DoNotOptimize(est.update(w_late, w, 1.0e-3));
    w_late = w;
  }
  state.counters["fits_per_update"] = static_cast<double>(est.updates()) / static_cast<double>(state.iterations());
}

void inertia_update(benchmark::State& state) {
  const amsmc::ControllerConfig& config = reference_config();
  amsmc::InertiaEstimator est(config.inertia, config.model.mass_kg, config.model.viscous_friction_n_s_per_m);
  double t = 0.0;
  for (auto _ : state) {
    t += 1.0e-3;
    const double y = 0.1 * std::sin(2.0 * M_PI * 0.8 * t), v = 0.1 * 2.0 * M_PI * 0.8 * std::cos(2.0 * M_PI * 0.8 * t);
    benchmark::DoNotOptimize(est.update(-17.0 * 25.3 * y + 100.0 * v, y, v, 1.0e-3));
  }
}

// A sample for the loop's benchmarks: constant pressures, no velocity channel (the loop estimates it).
amsmc::SensorSample loop_sample() {
  amsmc::SensorSample s;
  s.velocity_m_s = std::numeric_limits<double>::quiet_NaN();
  s.pressure_p_pa = 4.0e5;
  s.pressure_n_pa = 4.3e5;
  return s;
}

// The loop on the paper-like trajectory, RUNNING, a sample every `sample_dt_us`
// (the carriage 0.1 mm off the reference, constant pressures); the trajectory is
// sent again, untimed, before its end. With `with_changes`, a live gain change is
// offered every 100 steps (from here, between two steps, as the receiving thread
// does) and taken by the next step.
void loop_step(benchmark::State& state, int64_t sample_dt_us, bool with_changes) {
  const amsmc::ProcessConfig config =
      amsmc::load_process_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  amsmc::ControlLoop loop(config.controller, config.loop);
  const amsmc::LiveConfig live(config);
  const amsmc::LiveConfig::Proposal changes[2] = {live.propose("amsmc.leakage_c = 0.02", "a"),
                                                  live.propose("amsmc.leakage_c = 0.005", "b")};
  const auto knots =
      amsmc::load_trajectory_knots(std::string(AMSMC_SOURCE_DIR) + "/config/trajectories/paper_like.toml");
  const amsmc::SepticHermiteTrajectory& reference = paper_trajectory();
  auto request = std::make_unique<amsmc::TrajectoryRequest>();
  request->num_knots = static_cast<int32_t>(knots.size());
  std::copy(knots.begin(), knots.end(), request->knots.begin());
  amsmc::SensorSample s = loop_sample();
  int64_t k = 0, since_start = 0;
  auto next = [&] {
    ++k;
    s.seq = k;
    s.utime_us = 1000000 + sample_dt_us * k;
    s.position_m = reference.evaluate(1e-3 * static_cast<double>(since_start++))(0) + 1.0e-4;
    return loop.on_sensor(s, s.utime_us);
  };
  next();
  loop.on_request({0, 1, static_cast<int8_t>(amsmc::RequestAction::kEnable)});
  next();
  auto restart = [&] {
    request->seq = k;
    since_start = 0;
    if (!loop.on_trajectory(*request)) state.SkipWithError(loop.status().reason.data());
  };
  restart();
  for (auto _ : state) {
    if (since_start >= 9000) {
      state.PauseTiming();
      restart();
      state.ResumeTiming();
    }
    if (with_changes && k % 100 == 0) {
      const amsmc::LiveConfig::Proposal& c = changes[(k / 100) % 2];
      (void)loop.offer_change(*c.law, c.sha256);
    }
    benchmark::DoNotOptimize(next().u_v);
  }
  if (loop.state() != amsmc::LoopState::kRunning) state.SkipWithError(loop.status().reason.data());
  state.counters["time_gaps_per_step"] =
      static_cast<double>(loop.status().counters.time_gaps) / static_cast<double>(state.iterations());
  state.counters["changes_per_step"] =
      static_cast<double>(loop.changes_taken()) / static_cast<double>(state.iterations());
}

// The loop tracking a 10 s, 50 mm, 0.5 Hz sine (the carriage 0.1 mm off it), sent as one
// trajectory of `knots` knots (at most 256), or with `knots` above 256 as the segments of
// 256 a streaming sender makes (sharing their boundary knots): the first replacing, each
// next appended (untimed) while fewer than 3 are queued. The same reference either way,
// so the ratio of the two is what the queue's segments add to a step: the switch from
// one segment to the next and the programme's offsets.
void loop_sine(benchmark::State& state, int knots) {
  const amsmc::ProcessConfig config =
      amsmc::load_process_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  amsmc::ControlLoop loop(config.controller, config.loop);
  constexpr double kDuration = 10.0, kAmplitude = 0.05, kOmega = 2.0 * M_PI * 0.5;
  std::vector<amsmc::TrajectoryKnot> sine;
  for (int i = 0; i < knots; ++i) {
    const double t = kDuration * i / (knots - 1);
    // It starts at y = 0 with the sine's own velocity: the loop checks the start's position only.
    sine.push_back({t, kAmplitude * std::sin(kOmega * t), kAmplitude * kOmega * std::cos(kOmega * t),
                    -kAmplitude * kOmega * kOmega * std::sin(kOmega * t),
                    -kAmplitude * kOmega * kOmega * kOmega * std::cos(kOmega * t)});
  }
  std::vector<std::vector<amsmc::TrajectoryKnot>> pieces;
  for (std::size_t first = 0; first + 1 < sine.size(); first += amsmc::SepticHermiteTrajectory::kMaxKnots - 1) {
    const std::size_t last = std::min(sine.size() - 1, first + amsmc::SepticHermiteTrajectory::kMaxKnots - 1);
    pieces.emplace_back(sine.begin() + static_cast<long>(first), sine.begin() + static_cast<long>(last) + 1);
  }
  auto request = std::make_unique<amsmc::TrajectoryRequest>();
  auto send = [&](std::size_t piece) {
    request->seq = static_cast<int64_t>(piece) + 1;
    request->mode = piece == 0 ? amsmc::TrajectoryMode::kReplace : amsmc::TrajectoryMode::kAppend;
    request->num_knots = static_cast<int32_t>(pieces[piece].size());
    std::copy(pieces[piece].begin(), pieces[piece].end(), request->knots.begin());
    if (!loop.on_trajectory(*request)) state.SkipWithError(loop.status().reason.data());
  };
  amsmc::SensorSample s = loop_sample();
  int64_t k = 0, since_start = 0;
  auto next = [&] {
    ++k;
    s.seq = k;
    s.utime_us = 1000000 + 1000 * k;
    s.position_m = kAmplitude * std::sin(kOmega * 1e-3 * static_cast<double>(since_start++)) + 1.0e-4;
    return loop.on_sensor(s, s.utime_us);
  };
  next();
  loop.on_request({0, 1, static_cast<int8_t>(amsmc::RequestAction::kEnable)});
  next();
  std::size_t sent = 0;
  auto restart = [&] {
    since_start = 0;
    sent = 0;
    send(sent++);
  };
  restart();
  for (auto _ : state) {
    if (since_start >= 9990 || (sent < pieces.size() && loop.status().trajectory_queue_depth < 3)) {
      state.PauseTiming();
      if (since_start >= 9990) restart();  // five whole periods: back where it started
      while (sent < pieces.size() && loop.status().trajectory_queue_depth < 3) send(sent++);
      state.ResumeTiming();
    }
    benchmark::DoNotOptimize(next().u_v);
  }
  if (loop.state() != amsmc::LoopState::kRunning) state.SkipWithError(loop.status().reason.data());
  state.counters["underruns"] = static_cast<double>(loop.status().counters.trajectory_underruns);
}

void stop_latch_poll(benchmark::State& state) {
  const amsmc::ProcessConfig config =
      amsmc::load_process_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  amsmc::ControlLoop loop(config.controller, config.loop);
  for (auto _ : state) loop.honour_stops();
}

void stop_latch_honour(benchmark::State& state) {
  const amsmc::ProcessConfig config =
      amsmc::load_process_config(std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml");
  amsmc::ControlLoop loop(config.controller, config.loop);
  const amsmc::Request disable{0, 1, static_cast<int8_t>(amsmc::RequestAction::kDisable)};
  for (auto _ : state) {
    benchmark::DoNotOptimize(loop.latch_request(disable));
    loop.honour_stops();
  }
}

// Loading the controller file, once at start: the whole load (parse, the unknown-key
// check, every key read and checked, every law constructed) and the unknown-key check
// alone on the parsed file, so that the check's share is a ratio of one run. Neither
// runs in the loop.
void config_load(benchmark::State& state) {
  const std::string path = std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml";
  for (auto _ : state) benchmark::DoNotOptimize(amsmc::load_process_config(path));
}

void config_unknown_key_check(benchmark::State& state) {
  const std::string path = std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml";
  const toml::table root = amsmc::parse_toml_file(path);
  for (auto _ : state) amsmc::controller_schema().reject_unknown(root, path);
}

class BenchLineReporter : public benchmark::ConsoleReporter {
 public:
  BenchLineReporter() : ConsoleReporter(OO_Tabular) {}
  void ReportRuns(const std::vector<Run>& runs) override {
    ConsoleReporter::ReportRuns(runs);
    for (const Run& run : runs) {
      if (run.aggregate_name != "median") continue;
      std::string name = run.run_name.function_name;
      for (char& c : name) c = (c == '-' || c == '/') ? '_' : c;
      // GetAdjustedRealTime is in run.time_unit; the multiplier converts seconds to it.
      const double us = run.GetAdjustedRealTime() / benchmark::GetTimeUnitMultiplier(run.time_unit) * 1e6;
      char line[160];
      // A step is <name>_step_median; the configuration's load is <name>_median.
      const bool load = name.rfind("config_", 0) == 0;
      std::snprintf(line, sizeof line, "bench: %s%s_median %.4f us", name.c_str(), load ? "" : "_step", us);
      lines_.emplace_back(line);
      medians_us_[name] = us;
    }
  }
  void Finalize() override {
    ConsoleReporter::Finalize();
    for (const std::string& line : lines_) std::printf("%s\n", line.c_str());
    for (const char* loop_name : {"amsmc_loop", "amsmc_loop_gap"}) {
      if (medians_us_.count(loop_name) != 0 && medians_us_.count("amsmc") != 0) {
        std::printf("bench: %s_over_amsmc_step_ratio %.2f x\n", loop_name, medians_us_[loop_name] / medians_us_["amsmc"]);
      }
    }
    if (medians_us_.count("amsmc_loop_streamed") != 0 && medians_us_.count("amsmc_loop_sine") != 0) {
      std::printf("bench: trajectory_queue_streamed_over_single_step_ratio %.3f x\n",
                  medians_us_["amsmc_loop_streamed"] / medians_us_["amsmc_loop_sine"]);
    }
    if (medians_us_.count("amsmc_loop_live_changes") != 0 && medians_us_.count("amsmc_loop") != 0) {
      std::printf("bench: amsmc_loop_live_changes_over_amsmc_loop_ratio %.2f x\n",
                  medians_us_["amsmc_loop_live_changes"] / medians_us_["amsmc_loop"]);
    }
  }

 private:
  std::vector<std::string> lines_;
  std::map<std::string, double> medians_us_;
};

}  // namespace

int main(int argc, char** argv) {
  for (const std::string& law : amsmc::law_names()) {
    benchmark::RegisterBenchmark(law.c_str(), pneumatic_step, law)
        ->Repetitions(15)
        ->ReportAggregatesOnly(true);
  }
  benchmark::RegisterBenchmark("amsmc_msd", msd_amsmc_step)->Repetitions(15)->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("dead_time_estimator", dead_time_update)->Repetitions(15)->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("inertia_estimator", inertia_update)->Repetitions(15)->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("amsmc_loop", loop_step, int64_t{1000}, false)
      ->Repetitions(15)
      ->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("amsmc_loop_gap", loop_step, int64_t{20000}, false)
      ->Repetitions(15)
      ->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("amsmc_loop_live_changes", loop_step, int64_t{1000}, true)
      ->Repetitions(15)
      ->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("amsmc_loop_sine", loop_sine, 256)->Repetitions(15)->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("amsmc_loop_streamed", loop_sine, 1021)->Repetitions(15)->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("stop_latch_poll", stop_latch_poll)->Repetitions(15)->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("stop_latch_honour", stop_latch_honour)->Repetitions(15)->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("config_load", config_load)->Repetitions(15)->ReportAggregatesOnly(true);
  benchmark::RegisterBenchmark("config_unknown_key_check", config_unknown_key_check)
      ->Repetitions(15)
      ->ReportAggregatesOnly(true);
  benchmark::Initialize(&argc, argv);
  BenchLineReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();
  return 0;
}
