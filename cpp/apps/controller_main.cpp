// amsmc-controller: the real-time controller process.
//
// Wiring only: the control core computes, ControlLoop owns timing, watchdog,
// state machine and statistics, the LCM bridge translates messages. This file
// parses the command line, sets up real time, and runs one of the two timing
// modes:
//   sensor   each sensor_t triggers exactly one step and one command_t, in the
//            LCM thread; time is the sensor's utime;
//   internal absolute CLOCK_MONOTONIC deadlines (clock_nanosleep TIMER_ABSTIME)
//            in the real-time thread, on the newest sample; a receive thread
//            hands samples, requests and trajectories over lock-free queues.
// In both, a stop (ESTOP, DISABLE) bypasses every queue: the receiving thread
// latches it in the loop at once (ControlLoop::latch_request, lock-free), and
// the next step honours it, whether a new sample came or not. The ordinary
// requests' queue drops its oldest request when full, and counts it.
// Before it reports ready it publishes its effective configuration (config_t on
// AMSMC_CONFIG, the text and its SHA-256); every status_t carries the hash. Live
// gain changes (config_set_t) are checked and answered where LCM is handled,
// and the loop takes each between two steps (ConfigService, ControlLoop::offer_change).
// status_t goes through a queue to a publisher thread, so that publishing it
// never blocks the loop. The one-controller rule watches the command and status
// channels on the LCM that takes the inputs, so that a foreign message and the
// sample after it come in order; our own command and status, which multicast loops
// back for every sample, are dropped in the kernel before they reach LCM
// (drop_own_messages), so each sample wakes the thread that handles LCM once. On
// SIGINT or SIGTERM the process publishes the safe command, prints a one-line
// summary of its counters, and exits 0.

#include <signal.h>
#include <time.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "amsmc/bridge/lcm_bridge.hpp"
#include "config_command_line.hpp"
#include "amsmc/loop/control_loop.hpp"
#include "amsmc/loop/evicting_queue.hpp"
#include "amsmc/base/instance_id.hpp"
#include "amsmc/settings/realtime.hpp"
#include "amsmc/loop/spsc_queue.hpp"

namespace {

using namespace amsmc;

constexpr const char* kUsage = R"(usage: amsmc-controller --config FILE [options]

Runs the sliding-mode controller loop against a rig over LCM. Every option
below also exists in the TOML config (key in brackets); the command line wins.

  --config FILE          controller TOML: model, gains, [loop], [limits], [lcm], [realtime]
                         (every key: docs/reference/configuration.md, or --print-schema)
  --law NAME             smc | smc-boundary | super-twisting | amsmc | amsmc-paper |
                         backstepping | passivity   [controller.law]
  --lcm-url URL          LCM provider URL, e.g. udpm://239.255.76.67:7667?ttl=0   [lcm.url]
  --channel-prefix P     prefix for AMSMC_SENSOR, AMSMC_COMMAND, ...   [lcm.channel_prefix]
  --key-file PATH        shared key (mode 0600, `python -m pybench keygen PATH`): sign every message,
                         drop every input that is not signed with it   [lcm.key_file]; required
                         when lcm.url leaves this host (ttl > 0)
  --clock MODE           sensor: one step per sensor_t, time from its utime (default);
                         internal: own CLOCK_MONOTONIC deadlines, newest sample   [loop.clock]
  --period S             internal-clock period in seconds (default 0.001)   [loop.period_s]
  --watchdog-timeout S   FAULT when RUNNING and no valid sample for S seconds   [loop.watchdog_timeout_s]
  --max-dt-periods N     a sample whose utime advances more than N periods is a gap: the laws
                         integrate one period, the filters are re-seeded; beyond the watchdog's
                         time, FAULT (fault_code 8)   [loop.max_dt_periods, default 10]
  --startup-listen S     listen S seconds before ready; another controller heard: exit 5 (0 = off)
                         [lcm.startup_listen_s, default 0.2]
  --rt-priority N        SCHED_FIFO priority 1..99, 0 = do not change   [realtime.priority]
  --cpu K                pin the loop thread to CPU K, -1 = no pinning   [realtime.cpu]
  --no-mlock             do not mlockall   [realtime.mlock = false]
  --require-rt           exit if any real-time set-up fails (default: warn)   [realtime.require]
  --check-config FILE    check FILE (and the options given with it) as --config would, print every
                         key's effective value and where it came from, and exit: 0 valid, 2 not
  --print-schema FORMAT  every key of the file (markdown: the reference page, or json), then exit
  --help                 this text

Exit codes: 0 after SIGINT/SIGTERM, 2 on a bad command line or config,
3 when --require-rt and a real-time set-up failed, 4 when LCM cannot start,
5 when another controller already publishes on the same URL and channels.

A sample whose utime goes back or repeats is refused (the previous command
answers it); one that jumps ahead beyond --max-dt-periods periods is a gap, and
beyond --watchdog-timeout a FAULT while RUNNING (fault_code 8).

Every command_t and status_t carries this process's instance id (64 random
bits drawn at start). A command_t or status_t of another instance on these
channels, or one that does not decode, is a FAULT (fault_code 7).
)";

const CommandLine kCli("amsmc-controller", kUsage);

constexpr const char* kSchemaPreamble = R"(# The controller file

<!-- Generated by `amsmc-controller --print-schema markdown` from cpp/config/src/controller_schema.cpp;
tests/test_config_schema.py checks that this page is its output. Edit the table, then run
`build/cpp/amsmc-controller --print-schema markdown > docs/reference/configuration.md`. -->

Every key of the file `amsmc-controller --config FILE` reads (`config/reference_controller.toml`
is the shipped one). A key or table that is not here is refused, and so is a value of the wrong
type or outside its range: the process exits with code 2 naming the file, the line, the key and
the value (for an unknown key, also the nearest valid one). Conditions across keys are checked
after every key is read; each key's description names the ones it takes part in.

- **default**: the value when the file leaves the key out; `required` keys must be given;
  `= other.key` takes that key's value.
- **live**: `yes` keys may be changed while the controller runs (`python -m pybench ctl set
  KEY=VALUE ...`, checked exactly as at load); every other key takes a restart.
- `amsmc-controller --check-config FILE` prints every key's effective value and where it came from.
)";

std::string check_listing(const ProcessConfig& p) {
  return annotated_text(p) + "# sha256 of the effective configuration (the lines above without comments): " +
         config_sha256(p) + "\n";
}

ProcessConfig parse_command_line(int argc, char** argv) {
  const ConfigProgram<ProcessConfig> program{
      controller_schema(),
      kSchemaPreamble,
      {{"--law", "controller.law"},
       {"--lcm-url", "lcm.url"},
       {"--channel-prefix", "lcm.channel_prefix"},
       {"--key-file", "lcm.key_file"},
       {"--clock", "loop.clock"},
       {"--period", "loop.period_s"},
       {"--watchdog-timeout", "loop.watchdog_timeout_s"},
       {"--max-dt-periods", "loop.max_dt_periods"},
       {"--startup-listen", "lcm.startup_listen_s"},
       {"--rt-priority", "realtime.priority"},
       {"--cpu", "realtime.cpu"}},
      [](const std::string& path) { return load_process_config(path); },
      [](ProcessConfig& c, const std::string& source) { finish_process_config(c, source); },
      check_listing};
  return parse_config_command_line(kCli, program, argc, argv, [](const std::string&, auto&&) { return false; });
}

// Publishes status_t from its own thread: the loop only enqueues.
class StatusPublisher {
 public:
  StatusPublisher(lcm::LCM& lcm, std::string channel, MessageAuth& auth)
      : auth_(auth), publisher_(lcm, auth, 4096), channel_(std::move(channel)) {
    message_.law.reserve(32);
    message_.reason.reserve(256);
    message_.config_sha256.reserve(64);
    thread_ = std::thread([this] { run(); });
  }
  ~StatusPublisher() { stop(); }

  /// From the loop thread: never blocks; counts a drop when the queue is full.
  void post(StatusReport& report) {
    report.status_drops = drops_;
    if (!queue_.try_push(report)) ++drops_;
  }

  void stop() {
    if (!thread_.joinable()) return;
    stopping_.store(true);
    thread_.join();
  }

  [[nodiscard]] int64_t drops() const { return drops_; }

 private:
  void run() {
    StatusReport report;
    for (;;) {
      bool any = false;
      while (queue_.try_pop(report)) {
        to_lcm(report, message_);
        to_lcm(auth_, message_);
        publisher_.publish(channel_, message_);
        any = true;
      }
      if (!any) {
        if (stopping_.load()) return;
        std::this_thread::sleep_for(std::chrono::microseconds(200));
      }
    }
  }

  MessageAuth& auth_;
  SignedPublisher publisher_;
  std::string channel_;
  status_t message_;
  SpscQueue<StatusReport, 1024> queue_;
  std::atomic<bool> stopping_{false};
  int64_t drops_ = 0;
  std::thread thread_;
};

// Wake-up latency of the internal clock: 1 us bins up to 20 ms, preallocated,
// so percentiles are exact to 1 us and recording allocates nothing.
class WakeupHistogram {
 public:
  static constexpr int kBins = 20000;
  WakeupHistogram() : bins_(kBins + 1, 0) {}
  void add(double us) {
    const int bin = us >= kBins ? kBins : static_cast<int>(us);
    ++bins_[static_cast<std::size_t>(bin)];
    ++total_;
    max_us_ = std::max(max_us_, us);
  }
  [[nodiscard]] double percentile(double q) const {
    const auto target = static_cast<int64_t>(std::ceil(q * static_cast<double>(total_)));
    int64_t seen = 0;
    for (int b = 0; b <= kBins; ++b) {
      seen += bins_[static_cast<std::size_t>(b)];
      if (seen >= target && seen > 0) return b + 1.0;  // upper edge of the bin
    }
    return 0.0;
  }
  void print(std::FILE* out) const {
    std::fprintf(out, "amsmc-controller: wake-up latency over %lld wake-ups: p50 %.0f us, p99 %.0f us, p99.9 %.0f us, max %.1f us\n",
                 static_cast<long long>(total_), percentile(0.5), percentile(0.99), percentile(0.999), max_us_);
    std::fprintf(out, "amsmc-controller: wake-up latency histogram (us):");
    const int edges[] = {5, 10, 20, 50, 100, 200, 500, 1000, 2000, kBins};
    int from = 0;
    for (int edge : edges) {
      int64_t n = 0;
      for (int b = from; b < edge; ++b) n += bins_[static_cast<std::size_t>(b)];
      std::fprintf(out, " [%d,%d):%lld", from, edge, static_cast<long long>(n));
      from = edge;
    }
    std::fprintf(out, " >=%d:%lld\n", kBins, static_cast<long long>(bins_[kBins]));
  }

 private:
  std::vector<int64_t> bins_;
  int64_t total_ = 0;
  double max_us_ = 0.0;
};

// Before ready: another controller already publishing on our channels is heard
// within the window (it publishes a status every step, and a command when it has
// samples). Returns its instance id (0: a message of another build), or nothing.
std::optional<int64_t> listen_for_another_controller(lcm::LCM& lcm, const Channels& channels, int64_t own_id,
                                                     double window_s) {
  std::optional<int64_t> heard;
  if (window_s <= 0.0) return heard;
  ForeignSourceWatch watch(lcm, channels, own_id, [&](int64_t id) {
    if (!heard) heard = id;
  });
  const int64_t deadline = monotonic_us() + static_cast<int64_t>(window_s * 1e6);
  for (int64_t now = monotonic_us(); now < deadline && !heard; now = monotonic_us()) {
    lcm.handleTimeout(static_cast<int>(std::max<int64_t>(1, (deadline - now + 999) / 1000)));
  }
  return heard;
}

void print_summary(const ControlLoop& loop, int64_t steps, int64_t drops, int64_t loop_thread_messages) {
  const LoopCounters& c = loop.status().counters;
  std::printf(
      "amsmc-controller: stopped in %s after %lld steps: missed_deadlines=%lld stale_samples=%lld "
      "rejected_samples=%lld decode_failures=%lld sequence_gaps=%lld watchdog_trips=%lld "
      "rejected_trajectories=%lld foreign_messages=%lld requests_received=%lld dropped_requests=%lld "
      "status_drops=%lld loop_thread_messages=%lld\n",
      to_string(loop.state()), static_cast<long long>(steps), static_cast<long long>(c.missed_deadlines),
      static_cast<long long>(c.stale_samples), static_cast<long long>(c.rejected_samples),
      static_cast<long long>(c.decode_failures), static_cast<long long>(c.sequence_gaps),
      static_cast<long long>(c.watchdog_trips), static_cast<long long>(c.rejected_trajectories),
      static_cast<long long>(c.foreign_messages), static_cast<long long>(c.requests_received),
      static_cast<long long>(c.dropped_requests), static_cast<long long>(drops),
      static_cast<long long>(loop_thread_messages));
  std::fflush(stdout);
}

}  // namespace

int main(int argc, char** argv) {
  const ProcessConfig config = parse_command_line(argc, argv);
  const int64_t instance_id = draw_instance_id();
  std::unique_ptr<ControlLoop> loop;
  try {
    loop = std::make_unique<ControlLoop>(config.controller, config.loop, instance_id);
  } catch (const std::exception& e) {
    std::cerr << "amsmc-controller: " << e.what() << "\n";
    return 2;
  }

  // The key before any socket opens (the configuration's check read it already).
  std::unique_ptr<MessageAuth> auth;
  try {
    auth = make_message_auth(config.lcm, instance_id);
  } catch (const std::exception& e) {
    std::cerr << "amsmc-controller: " << e.what() << "\n";
    return 2;
  }
  lcm::LCM lcm(config.lcm.url);
  if (!lcm.good()) {
    std::cerr << "amsmc-controller: cannot start LCM on \"" << config.lcm.url << "\"\n";
    return 4;
  }
  const Channels channels = Channels::with_prefix(config.lcm.channel_prefix);
  // Before anything subscribes: the filter goes on the receive socket LCM then opens.
  if (const std::string why_not = drop_own_messages(lcm, config.lcm.url, channels, instance_id);
      !why_not.empty() && config.lcm.url.rfind("udpm://", 0) == 0) {
    std::cerr << "amsmc-controller: warning: our own command and status reach LCM (the watch ignores them): "
              << why_not << "\n";
  }
  const std::string prefix = config.lcm.channel_prefix.empty() ? "AMSMC_" : config.lcm.channel_prefix + "AMSMC_";
  if (const auto other = listen_for_another_controller(lcm, channels, instance_id, config.lcm.startup_listen_s)) {
    if (*other != 0) {
      std::fprintf(stderr, "amsmc-controller: another controller (instance %016llx) publishes on %s channels %s*: "
                           "refusing to start (one controller per valve)\n",
                   static_cast<unsigned long long>(*other), config.lcm.url.c_str(), prefix.c_str());
    } else {
      std::fprintf(stderr, "amsmc-controller: a command_t or status_t that does not decode (an older build?) is "
                           "published on %s channels %s*: refusing to start (one controller per valve)\n",
                   config.lcm.url.c_str(), prefix.c_str());
    }
    return 5;
  }
  // What runs: the effective configuration, once now on AMSMC_CONFIG and by its hash in every
  // status_t; live changes come in on AMSMC_CONFIG_SET (handled with the other LCM input).
  ConfigService config_service(lcm, channels, *loop, config, instance_id, *auth);
  config_service.publish();

  install_stop_signals();
  std::atomic<bool>& stop = stop_requested();

  // Real time for the thread that runs the loop (this one); helper threads
  // start first so that they do not inherit SCHED_FIFO.
  StatusPublisher publisher(lcm, channels.status, *auth);
  const RealtimeReport rt = apply_realtime(config.realtime);
  for (const std::string& w : rt.warnings) std::cerr << "amsmc-controller: warning: " << w << "\n";
  if (config.realtime.require && !rt.warnings.empty()) {
    std::cerr << "amsmc-controller: --require-rt: real-time set-up failed, not starting\n";
    return 3;
  }
  loop->status().rt_memory_locked = rt.memory_locked ? 1 : 0;
  loop->status().rt_priority = static_cast<int16_t>(rt.priority);
  loop->status().rt_cpu = static_cast<int16_t>(rt.cpu);
  const bool internal = config.loop.clock == ClockMode::kInternal;
  std::printf("amsmc-controller: instance %016llx, config %s, law %s, clock %s%s, lcm %s, channels %s*, watchdog %.0f ms, "
              "signed: %s, rt: %s\n",
              static_cast<unsigned long long>(instance_id), config_service.config().sha256().c_str(),
              config.controller.law.c_str(),
              internal ? "internal" : "sensor",
              internal ? (" (" + std::to_string(static_cast<int>(std::lround(config.loop.period_s * 1e6))) + " us)").c_str()
                       : "",
              config.lcm.url.c_str(), prefix.c_str(),
              config.loop.watchdog_timeout_s * 1e3, auth->enabled() ? "yes" : "no", rt.summary().c_str());
  std::fflush(stdout);

  command_t command_msg;
  SignedPublisher command_publisher(lcm, *auth, 256);
  int64_t steps = 0;
  auto publish_step = [&](const Command& command, int64_t receipt_us, int64_t started_us, int64_t computed_us) {
    to_lcm(command, command_msg);
    command_publisher.publish(channels.command, command_msg);
    StatusReport& status = loop->status();
    status.compute_time_us = static_cast<double>(computed_us - started_us);
    status.latency_us = static_cast<double>(monotonic_us() - receipt_us);
    publisher.post(status);
    ++steps;
  };

  WakeupHistogram histogram;
  int64_t loop_thread_messages = 0;  // LCM messages the loop thread handled (sensor-paced mode)
  if (!internal) {
    ControllerInputs inputs(
        lcm, channels,
        {[&](const SensorSample& s) {
           const int64_t receipt = monotonic_us();
           const Command& c = loop->on_sensor(s, receipt);
           publish_step(c, receipt, receipt, monotonic_us());
         },
         [&](const Request& r) { loop->on_request(r); },
         [&](const TrajectoryRequest& t) { loop->on_trajectory(t); },
         [&](const std::string&) { loop->on_decode_failure(); }},
        *auth, config.lcm.unsigned_estop);
    ForeignSourceWatch watch(lcm, channels, instance_id, [&](int64_t id) {
      const bool was_faulted = loop->state() == LoopState::kFault;
      loop->on_foreign_source(id);
      if (!was_faulted) publisher.post(loop->status());  // say so at once, even with no sample coming
    });
    std::printf("amsmc-controller: ready\n");
    std::fflush(stdout);
    while (!stop.load()) {
      const int rc = lcm.handleTimeout(10);
      if (rc < 0 && !stop.load()) {
        std::cerr << "amsmc-controller: LCM receive failed\n";
        break;
      }
      if (rc > 0) ++loop_thread_messages;
      if (rc == 0 && loop->check_watchdog(monotonic_us())) publisher.post(loop->status());
    }
  } else {
    // The receive thread only hands over; the loop thread owns the ControlLoop.
    struct Stamped {
      SensorSample sample;
      int64_t receipt_us;
    };
    auto samples = std::make_unique<SpscQueue<Stamped, 64>>();
    auto requests = std::make_unique<EvictingQueue<Request, 16>>();
    auto trajectories = std::make_unique<SpscQueue<TrajectoryRequest, 8>>();  // a queue's worth of segments
    std::atomic<int64_t> decode_failures{0}, dropped_inputs{0};
    std::thread receiver;
    ControllerInputs inputs(
        lcm, channels,
        {[&](const SensorSample& s) {
           if (!samples->try_push({s, monotonic_us()})) dropped_inputs.fetch_add(1);
         },
         [&](const Request& r) {
           if (!loop->latch_request(r)) requests->push(r);  // a stop is latched, never queued
         },
         [&](const TrajectoryRequest& t) {
           if (!trajectories->try_push(t)) dropped_inputs.fetch_add(1);
         },
         [&](const std::string&) { decode_failures.fetch_add(1); }},
        *auth, config.lcm.unsigned_estop);
    std::atomic<int64_t> foreign_messages{0}, foreign_id{0};
    ForeignSourceWatch watch(lcm, channels, instance_id, [&](int64_t id) {
      foreign_id.store(id);
      foreign_messages.fetch_add(1);
    });
    std::printf("amsmc-controller: ready\n");
    std::fflush(stdout);
    // The receive thread must not run at the loop's SCHED_FIFO priority.
    receiver = std::thread([&] {
      sched_param normal{};
      pthread_setschedparam(pthread_self(), SCHED_OTHER, &normal);
      while (!stop.load()) lcm.handleTimeout(10);
    });

    const int64_t period_ns = static_cast<int64_t>(std::llround(config.loop.period_s * 1e9));
    timespec next{};
    clock_gettime(CLOCK_MONOTONIC, &next);
    auto add_ns = [](timespec& t, int64_t ns) {
      const int64_t total = static_cast<int64_t>(t.tv_nsec) + ns;
      t.tv_sec += static_cast<time_t>(total / 1000000000);
      t.tv_nsec = static_cast<long>(total % 1000000000);
    };
    add_ns(next, period_ns);
    int64_t seen_decode_failures = 0;
    int64_t seen_foreign = 0;
    int64_t seen_dropped_requests = 0;
    Stamped stamped{};
    Request request{};
    auto trajectory = std::make_unique<TrajectoryRequest>();
    while (!stop.load()) {
      clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, nullptr);
      timespec now_ts{};
      clock_gettime(CLOCK_MONOTONIC, &now_ts);
      const int64_t late_ns = (static_cast<int64_t>(now_ts.tv_sec) - next.tv_sec) * 1000000000 +
                              (now_ts.tv_nsec - next.tv_nsec);
      histogram.add(1e-3 * static_cast<double>(std::max<int64_t>(late_ns, 0)));
      // A wake-up later than a whole period missed that many deadlines; skip them.
      const int64_t missed = late_ns > period_ns ? late_ns / period_ns : 0;
      add_ns(next, (missed + 1) * period_ns);

      const int64_t started = monotonic_us();
      loop->honour_stops();  // first: nothing queued is applied before a stop that came with it
      for (const int64_t dropped = requests->evictions(); seen_dropped_requests < dropped; ++seen_dropped_requests) {
        loop->on_dropped_request();
      }
      while (requests->try_pop(request)) loop->on_queued_request(request);
      while (trajectories->try_pop(*trajectory)) loop->on_trajectory(*trajectory);
      for (const int64_t failures = decode_failures.load(); seen_decode_failures < failures; ++seen_decode_failures) {
        loop->on_decode_failure();
      }
      for (const int64_t foreign = foreign_messages.load(); seen_foreign < foreign; ++seen_foreign) {
        loop->on_foreign_source(foreign_id.load());
      }
      bool fresh = false;
      while (samples->try_pop(stamped)) fresh = true;
      if (fresh) loop->on_sample(stamped.sample, stamped.receipt_us);
      const Command& c = loop->on_tick(started, missed);
      publish_step(c, fresh ? stamped.receipt_us : started, started, monotonic_us());
    }
    receiver.join();
  }

  // Leave the valve in its safe position, whatever state the loop was in.
  Command safe = loop->last_command();
  safe.u_v = loop->safe_command();
  safe.seq += 1;
  to_lcm(safe, command_msg);
  command_publisher.publish(channels.command, command_msg);
  publisher.stop();
  if (internal) histogram.print(stdout);
  print_summary(*loop, steps, publisher.drops(), loop_thread_messages);
  return 0;
}
