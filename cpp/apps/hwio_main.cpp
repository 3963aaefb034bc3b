// amsmc-hwio: connects a real rig (a Modbus/TCP remote I/O module) to the
// controller over LCM. Wiring only: HwioLoop has the logic, ModbusTcpBackend
// the I/O. One thread: it sleeps to each absolute sample deadline in ppoll()
// on the LCM socket, so a command_t is written to the valve on receipt, and at
// each deadline it reads the inputs once and publishes sensor_t (in lockstep,
// once the last sample's command is written too: see HwioLoop, item 7).

#include <poll.h>
#include <signal.h>
#include <time.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include <lcm/lcm-cpp.hpp>

#include "amsmc/bridge/channels.hpp"
#include "amsmc/bridge/message_auth.hpp"
#include "config_command_line.hpp"
#include "amsmc/hwio/hwio_loop.hpp"
#include "amsmc/hwio/modbus_backend.hpp"
#include "amsmc/command_t.hpp"
#include "amsmc/hwio_status_t.hpp"
#include "amsmc/base/instance_id.hpp"
#include "amsmc/settings/realtime.hpp"

// The driver is built on the settings and the messages alone (cpp/CMakeLists.txt): no header
// of the control core, the controller's configuration or its loop is on its include path.
#if __has_include("amsmc/core/control_law.hpp") || __has_include("amsmc/config/controller_config.hpp") || \
    __has_include("amsmc/loop/control_loop.hpp")
#error "amsmc-hwio is built without the control core, the controller's configuration and its loop"
#endif

namespace {

using namespace amsmc;

// Messages handled at most when a tick is due: the commands of many late periods,
// few enough to keep the next read on time.
constexpr int kMaxMessagesPerTick = 64;
// LCM's queue for command_t (its default is 30).
constexpr int kCommandQueueCapacity = 4096;

constexpr const char* kUsage = R"(usage: amsmc-hwio --config FILE [options]

Hardware I/O driver: publishes sensor_t from a Modbus/TCP remote I/O module
every sample period and writes each command_t to its valve output on receipt.
Every option also exists in the TOML config (key in brackets).

  --config FILE           driver TOML: [modbus], [inputs], [output], [sampling], [watchdog], [lcm], [realtime]
  --host H / --port N     Modbus/TCP server   [modbus.host, modbus.port]
  --lcm-url URL           LCM provider URL   [lcm.url]
  --channel-prefix P      prefix for AMSMC_SENSOR, AMSMC_COMMAND, ...   [lcm.channel_prefix]
  --key-file PATH         shared key (mode 0600, `python -m pybench keygen PATH`): sign every message,
                          drop every command not signed with it   [lcm.key_file]; required when
                          lcm.url leaves this host (ttl > 0)
  --period S              sample period in seconds   [sampling.period_s]
  --clock C               wall: read at each deadline of the monotonic clock; lockstep: for a module
                          that samples per read, wait for each sample's command too   [sampling.clock]
  --rt-priority N         SCHED_FIFO priority, 0 = do not change   [realtime.priority]
  --cpu K                 pin to CPU K, -1 = none   [realtime.cpu]
  --no-mlock              do not mlockall   [realtime.mlock = false]
  --require-rt            exit if a real-time set-up fails   [realtime.require]
  --bench-transactions N  benchmark: time N Modbus read and write transactions, then exit
  --bench-rates S         benchmark: run the sample loop S seconds at each of 250 Hz..8 kHz, then exit
  --check-config FILE     check FILE (and the options given with it) as --config would, print every
                          key's effective value and where it came from, and exit: 0 valid, 2 not
  --print-schema FORMAT   every key of the file (markdown: the reference page, or json), then exit
  --help                  this text

Exit codes: 0 after SIGINT/SIGTERM (the safe voltage is written first),
2 on a bad command line or config, 3 when --require-rt fails, 4 when LCM cannot start.
)";

const CommandLine kCli("amsmc-hwio", kUsage);

double percentile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v.empty() ? std::nan("") : v[std::min(v.size() - 1, static_cast<std::size_t>(q * static_cast<double>(v.size())))];
}

int64_t now_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<int64_t>(ts.tv_sec) * 1000000000 + ts.tv_nsec;
}

int bench_transactions(const HwioConfig& config, int n) {
  ModbusTcpBackend backend(config);
  if (!backend.connect()) {
    std::cerr << "amsmc-hwio: cannot connect to " << config.host << ":" << config.port << ": " << backend.last_error()
              << "\n";
    return 1;
  }
  RigInputs in;
  std::vector<double> reads, writes;
  for (int i = 0; i < n + 50; ++i) {
    const int64_t t0 = now_ns();
    if (!backend.read_inputs(in)) break;
    const int64_t t1 = now_ns();
    if (!backend.write_valve(config.safe_voltage_v)) break;
    const int64_t t2 = now_ns();
    if (i >= 50) {
      reads.push_back(1e-3 * static_cast<double>(t1 - t0));
      writes.push_back(1e-3 * static_cast<double>(t2 - t1));
    }
  }
  if (static_cast<int>(reads.size()) != n) {
    std::cerr << "amsmc-hwio: transaction failed: " << backend.last_error() << "\n";
    return 1;
  }
  std::printf("modbus: %d read (3 input registers) and %d write (1 holding register) transactions to %s:%d\n", n, n,
              config.host.c_str(), config.port);
  std::printf("bench: modbus_transaction_median %.1f us\n", percentile(reads, 0.5));
  std::printf("bench: modbus_transaction_p99 %.1f us\n", percentile(reads, 0.99));
  std::printf("bench: modbus_write_transaction_median %.1f us\n", percentile(writes, 0.5));
  return 0;
}

// The sample loop without LCM at rising rates: the highest one that keeps up.
int bench_rates(const HwioConfig& base, double seconds) {
  double best_hz = 0.0;
  for (double hz : {250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0}) {
    HwioConfig config = base;
    config.period_s = 1.0 / hz;
    config.command_timeout_periods = 1 << 30;  // no commands here: keep the watchdog quiet
    ModbusTcpBackend backend(config);
    HwioLoop loop(config, backend);
    const int64_t period_ns = static_cast<int64_t>(std::llround(1e9 / hz));
    const int64_t ticks = static_cast<int64_t>(seconds * hz);
    int64_t next = now_ns() + period_ns, missed = 0;
    SensorSample s;
    for (int64_t k = 0; k < ticks; ++k) {
      timespec ts{static_cast<time_t>(next / 1000000000), static_cast<long>(next % 1000000000)};
      clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
      const int64_t late = now_ns() - next;
      const int64_t skip = late > period_ns ? late / period_ns : 0;
      missed += skip;
      next += (skip + 1) * period_ns;
      (void)loop.on_tick(now_ns() / 1000, skip, s);
    }
    const double ratio = static_cast<double>(missed) / static_cast<double>(ticks);
    const bool kept_up = ratio < 0.01 && loop.counters().read_errors == 0 && loop.counters().samples > 0;
    std::printf("hwio: %6.0f Hz for %.1f s: %lld samples, %lld missed periods (%.2f %%), %lld read errors: %s\n", hz,
                seconds, static_cast<long long>(loop.counters().samples), static_cast<long long>(missed), 100 * ratio,
                static_cast<long long>(loop.counters().read_errors), kept_up ? "sustained" : "not sustained");
    if (!kept_up) break;
    best_hz = hz;
  }
  std::printf("bench: hwio_max_sustained_rate_hz %.0f Hz\n", best_hz);
  return 0;
}

// Handles what already waits on LCM's descriptor, without blocking: at most
// `limit` messages, so that a flood cannot hold the next read back for long.
// Returns how many it handled.
int handle_waiting(lcm::LCM& lcm, int fd, int limit) {
  int n = 0;
  for (; n < limit; ++n) {
    pollfd p{fd, POLLIN, 0};
    if (poll(&p, 1, 0) <= 0 || !(p.revents & POLLIN)) break;
    lcm.handle();
  }
  return n;
}

constexpr const char* kSchemaPreamble = R"(# The driver's file

<!-- Generated by `amsmc-hwio --print-schema markdown` from cpp/hwio/src/hwio_config.cpp;
tests/test_config_schema.py checks that this page is its output. Edit the table, then run
`build/cpp/amsmc-hwio --print-schema markdown > docs/reference/hwio_configuration.md`. -->

Every key of the file `amsmc-hwio --config FILE` reads (`config/hwio_virtual_rig.toml` is an
example). A key or table that is not here is refused, and so is a value of the wrong type or
outside its range: the driver exits with code 2 naming the file, the line, the key and the value
(for an unknown key, also the nearest valid one). No key changes while the driver runs.
`amsmc-hwio --check-config FILE` prints every key's effective value and where it came from.
)";

}  // namespace

int main(int argc, char** argv) {
  const ConfigProgram<HwioConfig> program{
      hwio_schema(),
      kSchemaPreamble,
      {{"--host", "modbus.host"},
       {"--port", "modbus.port"},
       {"--lcm-url", "lcm.url"},
       {"--channel-prefix", "lcm.channel_prefix"},
       {"--key-file", "lcm.key_file"},
       {"--period", "sampling.period_s"},
       {"--clock", "sampling.clock"},
       {"--rt-priority", "realtime.priority"},
       {"--cpu", "realtime.cpu"}},
      load_hwio_config,
      finish_hwio_config,
      [](const HwioConfig& c) { return annotated_text(c); }};
  int bench_n = 0;
  double bench_seconds = 0.0;
  const HwioConfig config =
      parse_config_command_line(kCli, program, argc, argv, [&](const std::string& a, auto&& value) {
        if (a == "--bench-transactions") bench_n = kCli.integer(a, value());
        else if (a == "--bench-rates") bench_seconds = kCli.number(a, value());
        else return false;
        return true;
      });
  if (bench_n > 0) return bench_transactions(config, bench_n);
  if (bench_seconds > 0) return bench_rates(config, bench_seconds);

  // The key before any socket opens (the configuration's check read it already).
  std::unique_ptr<MessageAuth> auth;
  try {
    auth = make_message_auth(config.lcm, draw_instance_id());
  } catch (const std::exception& e) {
    std::cerr << "amsmc-hwio: " << e.what() << "\n";
    return 2;
  }
  lcm::LCM lcm(config.lcm.url);
  if (!lcm.good()) {
    std::cerr << "amsmc-hwio: cannot start LCM on \"" << config.lcm.url << "\"\n";
    return 4;
  }
  const Channels channels = Channels::with_prefix(config.lcm.channel_prefix);
  const std::string status_channel = config.lcm.channel_prefix + "AMSMC_HWIO_STATUS";
  ModbusTcpBackend backend(config);
  HwioLoop loop(config, backend);

  // A command that is not validly signed (with a key) is dropped before it is decoded,
  // and counted by kind in hwio_status_t: it never reaches the valve nor the watchdog.
  struct CommandHandler {
    HwioLoop* loop;
    MessageAuth* auth;
    command_t msg;
    void on(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
      if (auth->check(channel, 0, rbuf->data, rbuf->data_size) != MessageAuth::Verdict::kValid) return;
      if (msg.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) >= 0) {
        loop->on_command(msg.u_v, msg.instance_id, msg.sensor_seq);
      } else {
        loop->on_undecodable_command();
      }
    }
  } handler{&loop, auth.get(), {}};
  // Every command is written or counted, a burst of them too (LCM's default queue is 30).
  lcm.subscribe(channels.command, &CommandHandler::on, &handler)->setQueueCapacity(kCommandQueueCapacity);

  install_stop_signals();
  std::atomic<bool>& stop = stop_requested();

  const RealtimeReport rt = apply_realtime(config.realtime);
  for (const std::string& w : rt.warnings) std::cerr << "amsmc-hwio: warning: " << w << "\n";
  if (config.realtime.require && !rt.warnings.empty()) {
    std::cerr << "amsmc-hwio: --require-rt: real-time set-up failed, not starting\n";
    return 3;
  }
  std::printf("amsmc-hwio: modbus %s:%d unit %d, %.0f Hz on the %s clock, command watchdog %d periods "
              "(safe %.3f V), lcm %s, signed: %s, rt: %s\n",
              config.host.c_str(), config.port, config.unit_id, 1.0 / config.period_s,
              config.clock == SampleClock::Lockstep ? "lockstep" : "wall", config.command_timeout_periods,
              config.safe_voltage_v, config.lcm.url.c_str(), auth->enabled() ? "yes" : "no", rt.summary().c_str());
  std::printf("amsmc-hwio: ready\n");
  std::fflush(stdout);

  sensor_t sensor_msg;
  SignedPublisher sensor_publisher(lcm, *auth, 256), status_publisher(lcm, *auth, 4096);
  hwio_status_t status{};
  status.last_error.reserve(256);
  auto publish_status = [&](int64_t now_us) {
    const HwioCounters& c = loop.counters();
    status.utime = now_us;
    ++status.seq;
    status.connected = loop.connected() ? 1 : 0;
    status.watchdog_active = loop.watchdog_active() ? 1 : 0;
    status.last_u_v = loop.last_written_v();
    status.samples = c.samples;
    status.missed_periods = c.missed_periods;
    status.read_errors = c.read_errors;
    status.write_errors = c.write_errors;
    status.reconnects = c.reconnects;
    status.watchdog_trips = c.watchdog_trips;
    status.commands_written = c.commands_written;
    status.latched_source_id = loop.latched_source_id();
    status.foreign_fault = loop.foreign_fault() ? 1 : 0;
    status.foreign_commands = c.foreign_commands;
    status.foreign_source_id = loop.foreign_source_id();
    status.last_error = loop.last_error();
    status.undecodable_commands = c.undecodable_commands;
    status.invalid_commands = c.invalid_commands;
    status.auth_unsigned = auth->unsigned_drops();
    status.auth_bad_mac = auth->bad_mac_drops();
    status.auth_replays = auth->replay_drops();
    status_publisher.publish(status_channel, status);
  };

  const int64_t period_ns = static_cast<int64_t>(std::llround(config.period_s * 1e9));
  const int64_t status_every = std::max<int64_t>(1, std::llround(0.1 / config.period_s));
  const int fd = lcm.getFileno();
  int64_t next = now_ns() + period_ns;
  bool was_connected = false;
  const bool lockstep = config.clock == SampleClock::Lockstep;
  // In lockstep the wait for an answer is wall time on a machine that may keep a live
  // source off the CPU for tens of ms: at least kLockstepMinAnswerWaitS, or a spurious
  // trip writes the safe voltage into the simulated rig (26 mm once, with 7 trips).
  const int64_t answer_timeout_ns =
      std::max<int64_t>(config.command_timeout_periods * period_ns, std::llround(kLockstepMinAnswerWaitS * 1e9));
  int64_t published_ns = 0;
  // The status carries the samples' clock, so that a log's watchdog edges and its samples
  // share one time base: on the wall clock that is the monotonic clock (each sample's utime
  // is its read time); in lockstep, simulation time, which the utime of the latest sample
  // gives (the monotonic clock there is hours or seconds off, by the load).
  int64_t sample_clock_us = -1;
  auto status_clock = [&](int64_t now_us) { return lockstep && sample_clock_us >= 0 ? sample_clock_us : now_us; };
  for (int64_t tick = 0; !stop.load(); ++tick) {
    // Until the deadline (and in lockstep until the last sample's answer, or the
    // watchdog's time): write every command as it comes.
    while (!stop.load()) {
      const int64_t t = now_ns();
      const bool awaiting = loop.awaits_answer();
      if (awaiting && t >= published_ns + answer_timeout_ns) {
        // Late, or was this thread kept off the CPU while the answer sat in the socket?
        // Read what is there before calling the source silent.
        if (handle_waiting(lcm, fd, 1) > 0) continue;
        loop.on_answer_timeout();
        continue;
      }
      if (!awaiting && t >= next) {
        // Due (or late: a read slower than the period, or this thread kept off the
        // CPU). The answers already here are taken first: otherwise a module that
        // answers in more than a period starves every command, and the watchdog
        // trips on a live source (it did, at 1.5 ms reads on a 1 ms period).
        handle_waiting(lcm, fd, kMaxMessagesPerTick);
        // One of them may have latched a source (the first command after start or after
        // a trip) that has not answered the last sample yet: in lockstep that answer
        // comes first, as every other.
        if (loop.awaits_answer()) continue;
        break;
      }
      const int64_t left = (awaiting ? std::max(next, published_ns + answer_timeout_ns) : next) - t;
      pollfd p{fd, POLLIN, 0};
      const timespec wait{static_cast<time_t>(left / 1000000000), static_cast<long>(left % 1000000000)};
      if (ppoll(&p, 1, &wait, nullptr) > 0 && (p.revents & POLLIN)) lcm.handle();
    }
    const int64_t now = now_ns();
    const int64_t late = now - next;
    // In lockstep a late read is no lost sample (the module samples per read): no catch-up.
    const int64_t missed = !lockstep && late > period_ns ? late / period_ns : 0;
    next = lockstep ? std::max(next, now) + period_ns : next + (missed + 1) * period_ns;
    SensorSample s;
    if (loop.on_tick(now / 1000, missed, s)) {
      to_lcm(s, sensor_msg);
      sensor_publisher.publish(channels.sensor, sensor_msg);
      published_ns = now_ns();
      sample_clock_us = s.utime_us;
    }
    if (loop.connected() != was_connected) {
      was_connected = loop.connected();
      std::fprintf(stderr, "amsmc-hwio: link %s%s%s\n", was_connected ? "up" : "down",
                   was_connected ? "" : ": ", was_connected ? "" : loop.last_error().c_str());
    }
    if (loop.take_state_change() || tick % status_every == 0) publish_status(status_clock(now / 1000));
  }
  loop.shutdown();
  publish_status(status_clock(now_ns() / 1000));
  const HwioCounters& c = loop.counters();
  std::printf(
      "amsmc-hwio: stopped, safe voltage %.3f V written: samples=%lld missed_periods=%lld read_errors=%lld "
      "write_errors=%lld reconnects=%lld watchdog_trips=%lld commands_written=%lld foreign_commands=%lld "
      "undecodable_commands=%lld invalid_commands=%lld\n",
      loop.last_written_v(), static_cast<long long>(c.samples), static_cast<long long>(c.missed_periods),
      static_cast<long long>(c.read_errors), static_cast<long long>(c.write_errors), static_cast<long long>(c.reconnects),
      static_cast<long long>(c.watchdog_trips), static_cast<long long>(c.commands_written),
      static_cast<long long>(c.foreign_commands), static_cast<long long>(c.undecodable_commands),
      static_cast<long long>(c.invalid_commands));
  return 0;
}
