// amsmc-logger: records every message on an LCM URL into an lcm-logger-format
// log (lcm::LogFile), with a subscription queue deep enough that nothing is
// dropped while the logger is descheduled.
//
// Why not lcm-logger itself: LCM drops what a subscription has not dispatched
// once its queue holds lcm's default of 30 messages, and lcm-logger has no
// option to raise it. In a lockstep run that is 10 samples (about 1.5 ms of
// wall time); on a shared 2-core VM lcm-logger lost a burst in 4 of 10 runs,
// where a subscriber with a deep queue in the same runs lost none
// (docs/user-guide/scenarios.md, "Every message is kept, and checked"). The
// file format, the event numbers and the timestamps (receive time,
// microseconds) are lcm-logger's, so lcm-logplayer, lcm-spy and every log
// reader take these logs unchanged.
//
// Threads: LCM's receive thread queues packets; this thread dispatches them
// into the file's stdio buffer and flushes it every --flush-interval. On SIGINT
// or SIGTERM it drains what is queued, flushes, prints a summary and exits 0.

#include <sched.h>

#include <chrono>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include <lcm/lcm-cpp.hpp>

#include "command_line.hpp"

namespace {

using namespace amsmc;

constexpr const char* kUsage = R"(usage: amsmc-logger --lcm-url URL [options] FILE

Records every message on URL whose channel matches --channel into FILE, in
lcm-logger's format. Refuses to overwrite FILE unless --force.

  --lcm-url URL          LCM provider URL, e.g. udpm://239.255.76.67:7667?ttl=0
  --channel REGEX        channels to record (default .*)
  --queue N              messages LCM may hold for the logger before dropping (default 1000000)
  --flush-interval MS    flush the file every MS milliseconds (default 100)
  --rt-priority N        SCHED_FIFO priority 1..99, 0 = leave the scheduler alone (default 0)
  --force                overwrite FILE
  --quiet                no summary line on exit
  --help                 this text

Exit codes: 0 after SIGINT/SIGTERM, 2 on a bad command line or an unwritable
FILE, 4 when LCM cannot start.
)";

const CommandLine kCli("amsmc-logger", kUsage);

struct Options {
  std::string url;
  std::string channel = ".*";
  std::string path;
  int queue = 1000000;
  int flush_interval_ms = 100;
  int rt_priority = 0;
  bool force = false;
  bool quiet = false;
};

Options parse(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  Options o;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= args.size()) kCli.fail(a + " needs a value");
      return args[++i];
    };
    if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      std::exit(0);
    } else if (a == "--lcm-url") {
      o.url = value();
    } else if (a == "--channel") {
      o.channel = value();
    } else if (a == "--queue") {
      o.queue = kCli.integer(a, value());
      if (o.queue < 1) kCli.fail("--queue must be >= 1, got " + std::to_string(o.queue));
    } else if (a == "--flush-interval") {
      o.flush_interval_ms = kCli.integer(a, value());
      if (o.flush_interval_ms < 1) kCli.fail("--flush-interval must be >= 1 ms, got " + std::to_string(o.flush_interval_ms));
    } else if (a == "--rt-priority") {
      o.rt_priority = kCli.integer(a, value());
      if (o.rt_priority < 0 || o.rt_priority > 99) kCli.fail("--rt-priority must be in [0, 99]");
    } else if (a == "--force") {
      o.force = true;
    } else if (a == "--quiet") {
      o.quiet = true;
    } else if (!a.empty() && a[0] == '-') {
      kCli.fail("unknown option " + a);
    } else if (o.path.empty()) {
      o.path = a;
    } else {
      kCli.fail("one FILE only, got \"" + o.path + "\" and \"" + a + "\"");
    }
  }
  if (o.url.empty()) kCli.fail("--lcm-url URL is required");
  if (o.path.empty()) kCli.fail("FILE is required");
  return o;
}

class Recorder {
 public:
  explicit Recorder(lcm::LogFile& log) : log_(log) {}

  void on_message(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
    lcm::LogEvent event;
    event.eventnum = events_;
    event.timestamp = rbuf->recv_utime;
    event.channel = channel;
    event.datalen = static_cast<int32_t>(rbuf->data_size);
    event.data = rbuf->data;
    if (log_.writeEvent(&event) != 0) {
      ++write_failures_;
      return;
    }
    ++events_;
  }

  [[nodiscard]] int64_t events() const { return events_; }
  [[nodiscard]] int64_t write_failures() const { return write_failures_; }

 private:
  lcm::LogFile& log_;
  int64_t events_ = 0;
  int64_t write_failures_ = 0;
};

}  // namespace

int main(int argc, char** argv) {
  const Options o = parse(argc, argv);
  if (!o.force) {
    if (std::FILE* existing = std::fopen(o.path.c_str(), "rb")) {
      std::fclose(existing);
      std::cerr << "amsmc-logger: " << o.path << " exists; refusing to overwrite it (--force)\n";
      return 2;
    }
  }
  if (o.rt_priority > 0) {
    sched_param param{};
    param.sched_priority = o.rt_priority;
    if (sched_setscheduler(0, SCHED_FIFO, &param) != 0) {
      std::cerr << "amsmc-logger: warning: SCHED_FIFO " << o.rt_priority << " refused; running at normal priority\n";
    }
  }
  lcm::LogFile log(o.path, "w");
  if (!log.good()) {
    std::cerr << "amsmc-logger: cannot write " << o.path << "\n";
    return 2;
  }
  lcm::LCM lcm(o.url);
  if (!lcm.good()) {
    std::cerr << "amsmc-logger: cannot start LCM on \"" << o.url << "\"\n";
    return 4;
  }
  install_stop_signals();
  Recorder recorder(log);
  lcm::Subscription* subscription = lcm.subscribe(o.channel, &Recorder::on_message, &recorder);
  subscription->setQueueCapacity(o.queue);

  using Clock = std::chrono::steady_clock;
  const auto interval = std::chrono::milliseconds(o.flush_interval_ms);
  auto last_flush = Clock::now();
  while (!stop_requested().load()) {
    const int rc = lcm.handleTimeout(o.flush_interval_ms);
    if (rc < 0 && !stop_requested().load()) {
      std::cerr << "amsmc-logger: LCM receive failed\n";
      break;
    }
    if (Clock::now() - last_flush >= interval) {
      std::fflush(log.getFilePtr());
      last_flush = Clock::now();
    }
  }
  // What LCM has already queued for us is part of the run.
  while (lcm.handleTimeout(0) > 0) {
  }
  std::fflush(log.getFilePtr());
  lcm.unsubscribe(subscription);
  if (!o.quiet || recorder.write_failures() > 0) {
    std::fprintf(stderr, "amsmc-logger: %lld events written to %s, %lld write failures\n",
                 static_cast<long long>(recorder.events()), o.path.c_str(),
                 static_cast<long long>(recorder.write_failures()));
  }
  return recorder.write_failures() > 0 ? 1 : 0;
}
