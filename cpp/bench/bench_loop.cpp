// amsmc-bench-loop: the controller process's benchmarks (make bench).
//
// 1. Lockstep round trip plant -> controller -> plant over udpm loopback,
//    beside a bare LCM echo of the same message (this binary in --echo mode:
//    sensor_t in, command_t out, no control), measured in the same run: every
//    sample goes to both, in alternating order, each exchange timed on
//    CLOCK_MONOTONIC. The plant is the control model (RK4), so the controller
//    really tracks the paper-like trajectory while it is measured. The
//    controller's own receipt-to-publish latency comes from its status_t.
// 2. Internal-clock mode at 1 kHz for --internal-seconds under SCHED_FIFO,
//    with a plant publishing at 1 kHz on its own absolute clock: the
//    controller's wake-up latency histogram and missed deadlines.
//
// 3. Signed messages: the time to verify (and to sign) one signed sensor_t and
//    one signed status_t, the median of 9 batches (auth_verify_us, auth_sign_us).
//
// Prints human lines and `bench: <name> <value> <unit>` lines.

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "amsmc/bridge/lcm_bridge.hpp"
#include "amsmc/config/controller_config.hpp"
#include "amsmc/settings/realtime.hpp"

#ifndef AMSMC_SOURCE_DIR
#error "AMSMC_SOURCE_DIR must point at the repository"
#endif

extern char** environ;

namespace {

using namespace amsmc;

std::atomic<bool> g_stop{false};

struct Child {
  pid_t pid = -1;
  int out_fd = -1;
  std::string output;

  // Reads stdout until a line contains `text`; false on time-out or exit.
  bool wait_for(const std::string& text, double timeout_s) {
    const int64_t deadline = monotonic_us() + static_cast<int64_t>(timeout_s * 1e6);
    while (output.find(text) == std::string::npos) {
      const int64_t left_ms = (deadline - monotonic_us()) / 1000;
      if (left_ms <= 0) return false;
      pollfd p{out_fd, POLLIN, 0};
      if (poll(&p, 1, static_cast<int>(left_ms)) <= 0) continue;
      char buf[4096];
      const ssize_t n = read(out_fd, buf, sizeof buf);
      if (n <= 0) return false;
      output.append(buf, static_cast<std::size_t>(n));
    }
    return true;
  }

  int stop() {
    if (pid <= 0) return 0;
    kill(pid, SIGTERM);
    int status = 0;
    for (int i = 0; i < 500; ++i) {
      char buf[4096];
      pollfd p{out_fd, POLLIN, 0};
      while (poll(&p, 1, 0) > 0) {
        const ssize_t n = read(out_fd, buf, sizeof buf);
        if (n <= 0) break;
        output.append(buf, static_cast<std::size_t>(n));
      }
      if (waitpid(pid, &status, WNOHANG) == pid) {
        char rest[4096];
        ssize_t n;
        while ((n = read(out_fd, rest, sizeof rest)) > 0) output.append(rest, static_cast<std::size_t>(n));
        close(out_fd);
        pid = -1;
        return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      }
      usleep(10000);
    }
    kill(pid, SIGKILL);
    waitpid(pid, &status, 0);
    pid = -1;
    return 137;
  }
};

Child spawn(const std::vector<std::string>& args) {
  int fds[2];
  if (pipe(fds) != 0) throw std::runtime_error("pipe failed");
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, fds[1], STDOUT_FILENO);
  posix_spawn_file_actions_addclose(&actions, fds[0]);
  std::vector<char*> argv;
  for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  Child c;
  if (posix_spawn(&c.pid, argv[0], &actions, nullptr, argv.data(), environ) != 0) {
    throw std::runtime_error("cannot start " + args[0]);
  }
  posix_spawn_file_actions_destroy(&actions);
  close(fds[1]);
  c.out_fd = fds[0];
  return c;
}

std::string free_url() {
  std::random_device rd;
  return "udpm://239.255.76.67:" + std::to_string(20000 + rd() % 20000) + "?ttl=0";
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const auto i = static_cast<std::size_t>(std::min<double>(static_cast<double>(v.size() - 1), std::ceil(q * static_cast<double>(v.size())) - 1));
  return v[i];
}

void bench_line(const char* name, double value, const char* unit) {
  std::printf("bench: %s %.3f %s\n", name, value, unit);
}

// The cost of signed messages: sign and verify a sensor_t (the 1 kHz input) and a
// status_t (the largest per-step message), each a fresh counter, timed in batches.
void run_auth() {
  LcmKey key{};
  for (std::size_t i = 0; i < key.size(); ++i) key[i] = static_cast<uint8_t>(i * 37 + 11);
  MessageAuth sender(key, 1), receiver(key, 2);
  sensor_t sensor{};
  status_t status{};
  status.law = "amsmc";
  status.reason = "";
  status.config_sha256 = std::string(64, '0');
  constexpr int kBatch = 20000, kBatches = 9;
  for (const auto& [name, size] : {std::pair<const char*, int>{"sensor_t", sensor.getEncodedSize()},
                                   std::pair<const char*, int>{"status_t", status.getEncodedSize()}}) {
    std::vector<uint8_t> buf(static_cast<std::size_t>(size));
    if (std::string(name) == "sensor_t") sensor.encode(buf.data(), 0, size);
    else status.encode(buf.data(), 0, size);
    std::vector<std::vector<uint8_t>> signed_msgs(kBatch, buf);
    std::vector<double> sign_us, verify_us;
    int valid = 0;
    for (int b = 0; b < kBatches; ++b) {
      int64_t t0 = monotonic_us();
      for (auto& m : signed_msgs) sender.sign("AMSMC_SENSOR", m.data(), m.size());
      int64_t t1 = monotonic_us();
      for (auto& m : signed_msgs) {
        valid += receiver.verify("AMSMC_SENSOR", 0, m.data(), m.size(), MessageAuth::wall_clock_us()) ==
                 MessageAuth::Verdict::kValid;
      }
      int64_t t2 = monotonic_us();
      sign_us.push_back(static_cast<double>(t1 - t0) / kBatch);
      verify_us.push_back(static_cast<double>(t2 - t1) / kBatch);
    }
    std::printf("auth: %s (%d bytes): sign median %.3f us, verify median %.3f us (%d batches of %d, %d valid)\n",
                name, size, percentile(sign_us, 0.5), percentile(verify_us, 0.5), kBatches, kBatch, valid);
    if (std::string(name) == "sensor_t") {
      bench_line("auth_verify_us", percentile(verify_us, 0.5), "us");
      bench_line("auth_sign_us", percentile(sign_us, 0.5), "us");
    } else {
      bench_line("auth_verify_status_us", percentile(verify_us, 0.5), "us");
    }
  }
  std::fflush(stdout);
}

// --echo: the physical floor. sensor_t in, command_t out, nothing else.
int run_echo(const std::string& url, int priority) {
  RealtimeSettings rt;
  rt.priority = priority;
  (void)apply_realtime(rt);
  lcm::LCM lcm(url);
  if (!lcm.good()) return 4;
  const Channels ch = Channels::with_prefix("");
  sensor_t sensor;
  command_t command;
  struct Echo {
    lcm::LCM* lcm;
    const Channels* ch;
    sensor_t* sensor;
    command_t* command;
    void on(const lcm::ReceiveBuffer* rbuf, const std::string&) {
      if (sensor->decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) return;
      command->utime = sensor->utime;
      ++command->seq;
      command->sensor_seq = sensor->seq;
      command->sensor_utime = sensor->utime;
      command->u_v = 0.0;
      lcm->publish(ch->command, command);
    }
  } echo{&lcm, &ch, &sensor, &command};
  lcm.subscribe(ch.sensor, &Echo::on, &echo);
  signal(SIGTERM, [](int) { g_stop = true; });
  std::printf("amsmc-bench-loop echo: ready\n");
  std::fflush(stdout);
  while (!g_stop) lcm.handleTimeout(50);
  return 0;
}

// The plant: the control model itself, integrated by RK4 between samples.
struct Plant {
  explicit Plant(const ControllerConfig& c) : model(c.model) {
    const auto& m = c.model;
    const double pp = 4e5;
    x << 0.0, 0.0, pp, (m.piston_area_p_m2 * pp - (m.piston_area_p_m2 - m.piston_area_n_m2) * m.exhaust_pressure_pa) / m.piston_area_n_m2;
  }
  void advance(double u, double T) {
    const double h = T / 10;
    for (int i = 0; i < 10; ++i) {
      const auto k1 = model.state_derivative(x, u);
      const auto k2 = model.state_derivative(x + 0.5 * h * k1, u);
      const auto k3 = model.state_derivative(x + 0.5 * h * k2, u);
      const auto k4 = model.state_derivative(x + h * k3, u);
      x += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
  }
  void fill(sensor_t& s, int64_t seq) const {
    s.seq = seq;
    s.utime = 1000000 + 1000 * seq;
    s.position_m = x(0);
    s.velocity_m_s = std::nan("");
    s.pressure_p_pa = x(2);
    s.pressure_n_pa = x(3);
  }
  PneumaticControlModel model;
  PneumaticControlModel::State x;
};

// Waits for the command answering `seq` on `lcm`; false on time-out.
struct CommandWaiter {
  int64_t want = -1;
  bool got = false;
  double u = 0.0;
  command_t msg;
  void on(const lcm::ReceiveBuffer* rbuf, const std::string&) {
    if (msg.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) return;
    if (msg.sensor_seq == want) {
      got = true;
      u = msg.u_v;
    }
  }
  bool wait(lcm::LCM& lcm, int64_t seq) {
    want = seq;
    got = false;
    const int64_t deadline = monotonic_us() + 2000000;
    while (!got) {
      if (monotonic_us() > deadline) return false;
      lcm.handleTimeout(100);
    }
    return true;
  }
};

struct StatusCollector {
  std::vector<double> latency_us, compute_us;
  int64_t faults_seen = 0;
  status_t msg;
  void on(const lcm::ReceiveBuffer* rbuf, const std::string&) {
    if (msg.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) return;
    if (msg.state == status_t::RUNNING) {
      latency_us.push_back(msg.latency_us);
      compute_us.push_back(msg.compute_time_us);
    }
    if (msg.state == status_t::FAULT) ++faults_seen;
  }
};

void send_request(lcm::LCM& lcm, int8_t action) {
  request_t r{};
  r.action = action;
  lcm.publish("AMSMC_REQUEST", &r);
}

void send_paper_trajectory(lcm::LCM& lcm) {
  const auto knots = load_trajectory_knots(std::string(AMSMC_SOURCE_DIR) + "/config/trajectories/paper_like.toml");
  auto t = std::make_unique<trajectory_t>();
  t->seq = 1;
  t->num_knots = static_cast<int32_t>(knots.size());
  for (std::size_t i = 0; i < knots.size(); ++i) {
    t->t_s[i] = knots[i].t_s;
    t->y_m[i] = knots[i].y_m;
    t->v_m_s[i] = knots[i].v_m_s;
    t->a_m_s2[i] = knots[i].a_m_s2;
    t->j_m_s3[i] = knots[i].j_m_s3;
  }
  lcm.publish("AMSMC_TRAJECTORY", t.get());
}

int run_lockstep(const std::string& self, const std::string& controller, const std::string& config, int samples,
                 int priority) {
  const ControllerConfig cc = load_controller_config(config);
  const std::string url_c = free_url(), url_e = free_url();
  const std::string prio = std::to_string(priority);
  Child ctl = spawn({controller, "--config", config, "--lcm-url", url_c, "--rt-priority", prio, "--watchdog-timeout", "10"});
  Child echo = spawn({self, "--echo", url_e, "--rt-priority", prio});
  if (!ctl.wait_for("ready", 10) || !echo.wait_for("ready", 10)) {
    std::cerr << "amsmc-bench-loop: the controller or the echo did not start:\n" << ctl.output << echo.output;
    ctl.stop();
    echo.stop();
    return 1;
  }
  {
    RealtimeSettings rt;
    rt.priority = priority > 1 ? priority - 1 : 0;
    (void)apply_realtime(rt);
  }
  lcm::LCM lc_c(url_c), lc_e(url_e);
  CommandWaiter wait_c, wait_e;
  StatusCollector statuses;
  lc_c.subscribe("AMSMC_COMMAND", &CommandWaiter::on, &wait_c);
  lc_c.subscribe("AMSMC_STATUS", &StatusCollector::on, &statuses);
  lc_e.subscribe("AMSMC_COMMAND", &CommandWaiter::on, &wait_e);
  Plant plant(cc);
  sensor_t s{};
  std::vector<double> rtt_c, rtt_e;
  constexpr int kWarmup = 200;
  std::printf("lockstep: %d samples through amsmc-controller (%s) and a bare echo, interleaved\n", samples,
              cc.law.c_str());
  for (int64_t k = 1; k <= samples; ++k) {
    if (k == 50) send_request(lc_c, request_t::ENABLE);
    if (k == 100) send_paper_trajectory(lc_c);
    plant.fill(s, k);
    double u = 0.0;
    double t_c = 0.0, t_e = 0.0;
    for (int leg = 0; leg < 2; ++leg) {
      const bool controller_leg = (leg == 0) == (k % 2 == 0);  // alternate who goes first
      lcm::LCM& lc = controller_leg ? lc_c : lc_e;
      CommandWaiter& w = controller_leg ? wait_c : wait_e;
      const int64_t t0 = monotonic_us();
      lc.publish("AMSMC_SENSOR", &s);
      if (!w.wait(lc, k)) {
        std::cerr << "amsmc-bench-loop: no answer to sample " << k << " from the "
                  << (controller_leg ? "controller" : "echo") << "\n";
        ctl.stop();
        echo.stop();
        return 1;
      }
      (controller_leg ? t_c : t_e) = static_cast<double>(monotonic_us() - t0);
      if (controller_leg) u = w.u;
    }
    if (k > kWarmup) {
      rtt_c.push_back(t_c);
      rtt_e.push_back(t_e);
    }
    plant.advance(u, 1e-3);
    if (k % 1000 == 0) {
      std::fprintf(stderr, "\r  %lld / %d samples", static_cast<long long>(k), samples);
    }
  }
  std::fprintf(stderr, "\n");
  const int64_t drain_until = monotonic_us() + 200000;
  while (monotonic_us() < drain_until) lc_c.handleTimeout(20);
  ctl.stop();
  echo.stop();

  const double med_c = percentile(rtt_c, 0.5), med_e = percentile(rtt_e, 0.5);
  std::printf("  round trip via controller: median %.1f us, p99 %.1f us\n", med_c, percentile(rtt_c, 0.99));
  std::printf("  round trip via bare echo:  median %.1f us, p99 %.1f us\n", med_e, percentile(rtt_e, 0.99));
  std::printf("  controller, sensor receipt to command publish: median %.2f us, p99 %.2f us (%zu steps)\n",
              percentile(statuses.latency_us, 0.5), percentile(statuses.latency_us, 0.99), statuses.latency_us.size());
  std::printf("  controller final position error: %.3f mm, faults seen: %lld\n",
              1e3 * (plant.x(0) - 0.0), static_cast<long long>(statuses.faults_seen));
  bench_line("controller_latency_median", percentile(statuses.latency_us, 0.5), "us");
  bench_line("controller_latency_p99", percentile(statuses.latency_us, 0.99), "us");
  bench_line("controller_compute_median", percentile(statuses.compute_us, 0.5), "us");
  bench_line("lockstep_roundtrip_median", med_c, "us");
  bench_line("lockstep_roundtrip_p99", percentile(rtt_c, 0.99), "us");
  bench_line("echo_roundtrip_median", med_e, "us");
  bench_line("echo_roundtrip_p99", percentile(rtt_e, 0.99), "us");
  bench_line("roundtrip_vs_echo_ratio", med_c / med_e, "x");
  return 0;
}

int run_internal(const std::string& controller, const std::string& config, double seconds, int priority) {
  const ControllerConfig cc = load_controller_config(config);
  const std::string url = free_url();
  Child ctl = spawn({controller, "--config", config, "--lcm-url", url, "--clock", "internal", "--rt-priority",
                     std::to_string(priority), "--cpu", "1"});
  if (!ctl.wait_for("ready", 10)) {
    std::cerr << "amsmc-bench-loop: the controller did not start:\n" << ctl.output;
    ctl.stop();
    return 1;
  }
  std::printf("internal clock: %.0f s at 1 kHz under SCHED_FIFO %d, plant publishing at 1 kHz\n", seconds, priority);
  // The plant: its own absolute 1 kHz clock on CPU 0, applying the newest command.
  RealtimeSettings rt;
  rt.priority = priority > 1 ? priority - 1 : 0;
  rt.cpu = 0;
  (void)apply_realtime(rt);
  lcm::LCM lcm(url);
  struct Latest {
    std::atomic<double> u{0.0};
    command_t msg;
    void on(const lcm::ReceiveBuffer* rbuf, const std::string&) {
      if (msg.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) >= 0) u = msg.u_v;
    }
  } latest;
  lcm.subscribe("AMSMC_COMMAND", &Latest::on, &latest);
  std::atomic<bool> receiving{true};
  std::thread receiver([&] {
    while (receiving) lcm.handleTimeout(20);
  });
  Plant plant(cc);
  sensor_t s{};
  timespec next{};
  clock_gettime(CLOCK_MONOTONIC, &next);
  const auto samples = static_cast<int64_t>(seconds * 1000);
  for (int64_t k = 1; k <= samples; ++k) {
    next.tv_nsec += 1000000;
    if (next.tv_nsec >= 1000000000) {
      next.tv_nsec -= 1000000000;
      ++next.tv_sec;
    }
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, nullptr);
    plant.fill(s, k);
    lcm.publish("AMSMC_SENSOR", &s);
    if (k == 100) send_request(lcm, request_t::ENABLE);
    plant.advance(latest.u.load(), 1e-3);
    if (k % 5000 == 0) std::fprintf(stderr, "\r  %lld / %lld s", static_cast<long long>(k / 1000), static_cast<long long>(samples / 1000));
  }
  std::fprintf(stderr, "\n");
  receiving = false;
  receiver.join();
  ctl.stop();
  // The controller prints its histogram and counters on the way out.
  auto grab = [&](const std::string& key) -> double {
    const std::size_t at = ctl.output.find(key);
    return at == std::string::npos ? std::nan("") : std::atof(ctl.output.c_str() + at + key.size());
  };
  for (std::size_t from = 0;;) {
    const std::size_t at = ctl.output.find("wake-up latency", from);
    if (at == std::string::npos) break;
    const std::size_t end = ctl.output.find('\n', at);
    std::printf("  %s\n", ctl.output.substr(at, end - at).c_str());
    from = end;
  }
  bench_line("internal_clock_wakeup_p50", grab("p50 "), "us");
  bench_line("internal_clock_wakeup_p99", grab("p99 "), "us");
  bench_line("internal_clock_wakeup_max", grab("max "), "us");
  bench_line("internal_clock_missed_deadlines", grab("missed_deadlines="), "count");
  bench_line("internal_clock_stale_samples", grab("stale_samples="), "count");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  const std::string self = argv[0];
  std::string dir = self.substr(0, self.find_last_of('/') + 1);
  std::string controller = dir + "amsmc-controller";
  std::string config = std::string(AMSMC_SOURCE_DIR) + "/config/reference_controller.toml";
  int samples = 9000, priority = 80;
  bool auth_only = false;
  double internal_seconds = 60.0;
  std::string echo_url;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string { return i + 1 < argc ? argv[++i] : ""; };
    if (a == "--echo") echo_url = next();
    else if (a == "--controller") controller = next();
    else if (a == "--config") config = next();
    else if (a == "--samples") samples = std::stoi(next());
    else if (a == "--internal-seconds") internal_seconds = std::stod(next());
    else if (a == "--rt-priority") priority = std::stoi(next());
    else if (a == "--auth-only") auth_only = true;
    else {
      std::cerr << "usage: amsmc-bench-loop [--samples N] [--internal-seconds S] [--rt-priority P] [--controller PATH] [--config FILE] [--auth-only]\n";
      return 2;
    }
  }
  if (!echo_url.empty()) return run_echo(echo_url, priority);
  run_auth();
  if (auth_only) return 0;
  signal(SIGPIPE, SIG_IGN);
  int rc = run_lockstep(self, controller, config, samples, priority);
  if (rc == 0 && internal_seconds > 0) rc = run_internal(controller, config, internal_seconds, priority);
  return rc;
}
