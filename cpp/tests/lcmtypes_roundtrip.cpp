// amsmc-lcmtypes-roundtrip: the C++ half of the cross-language test of the
// message contract (tests/test_lcmtypes_roundtrip.py is the Python half).
//
//   encode TYPE SEED FILE   fill TYPE from SEED, write its LCM encoding to FILE,
//                           print its fields as JSON on stdout
//   decode TYPE FILE        decode FILE as TYPE, print its fields as JSON
//
// Doubles print with 17 significant digits, so the JSON round-trips exactly.

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <iterator>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "amsmc/auth_t.hpp"
#include "amsmc/command_t.hpp"
#include "amsmc/config_answer_t.hpp"
#include "amsmc/config_set_t.hpp"
#include "amsmc/config_t.hpp"
#include "amsmc/hwio_status_t.hpp"
#include "amsmc/request_t.hpp"
#include "amsmc/sensor_t.hpp"
#include "amsmc/status_t.hpp"
#include "amsmc/trajectory_t.hpp"

namespace {

// Every field of every type, once: the same list drives filling and printing.
template <typename V> void visit(amsmc::auth_t& m, V& v) {
  v("sender", m.sender); v("counter", m.counter); v.array("mac", m.mac, 16);
}
template <typename V> void visit(amsmc::sensor_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("position_m", m.position_m); v("velocity_m_s", m.velocity_m_s);
  v("pressure_p_pa", m.pressure_p_pa); v("pressure_n_pa", m.pressure_n_pa);
  v.object("auth", m.auth);
}
template <typename V> void visit(amsmc::command_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("instance_id", m.instance_id); v("sensor_seq", m.sensor_seq);
  v("sensor_utime", m.sensor_utime); v("u_v", m.u_v); v("state", m.state);
  v.object("auth", m.auth);
}
template <typename V> void visit(amsmc::trajectory_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("start_utime", m.start_utime); v("mode", m.mode);
  v("num_knots", m.num_knots);
  v.array("t_s", m.t_s, 256); v.array("y_m", m.y_m, 256); v.array("v_m_s", m.v_m_s, 256);
  v.array("a_m_s2", m.a_m_s2, 256); v.array("j_m_s3", m.j_m_s3, 256);
  v.object("auth", m.auth);
}
template <typename V> void visit(amsmc::request_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("action", m.action);
  v.object("auth", m.auth);
}
template <typename V> void visit(amsmc::status_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("instance_id", m.instance_id); v("sensor_seq", m.sensor_seq);
  v("trajectory_seq", m.trajectory_seq); v("trajectory_time_s", m.trajectory_time_s);
  v("trajectory_queue_depth", m.trajectory_queue_depth); v("trajectory_tail_seq", m.trajectory_tail_seq);
  v("trajectory_queued_s", m.trajectory_queued_s);
  v("state", m.state); v("law", m.law); v("order", m.order);
  v.array("reference", m.reference, 5); v.array("error", m.error, 4);
  v("sliding_surface", m.sliding_surface); v("sliding_surface_dot", m.sliding_surface_dot);
  v.array("c_hat", m.c_hat, 3); v.array("theta_hat", m.theta_hat, 2);
  v("f", m.f); v("g", m.g); v("inertia_ratio", m.inertia_ratio); v("dead_time_s", m.dead_time_s); v("disturbance_m_s2", m.disturbance_m_s2);
  v("u_v", m.u_v); v("u_unsaturated_v", m.u_unsaturated_v);
  v("compute_time_us", m.compute_time_us); v("period_us", m.period_us); v("latency_us", m.latency_us);
  v("missed_deadlines", m.missed_deadlines); v("stale_samples", m.stale_samples);
  v("rejected_samples", m.rejected_samples); v("decode_failures", m.decode_failures);
  v("sequence_gaps", m.sequence_gaps); v("watchdog_trips", m.watchdog_trips);
  v("rejected_trajectories", m.rejected_trajectories); v("trajectory_underruns", m.trajectory_underruns);
  v("foreign_messages", m.foreign_messages);
  v("foreign_instance_id", m.foreign_instance_id); v("rt_memory_locked", m.rt_memory_locked);
  v("rt_priority", m.rt_priority); v("rt_cpu", m.rt_cpu); v("status_drops", m.status_drops);
  v("fault_code", m.fault_code); v("reason", m.reason);
  v("requests_received", m.requests_received); v("dropped_requests", m.dropped_requests);
  v("time_gaps", m.time_gaps); v("config_sha256", m.config_sha256);
  v("config_changes", m.config_changes); v("refused_config_changes", m.refused_config_changes);
  v("auth_unsigned", m.auth_unsigned); v("auth_bad_mac", m.auth_bad_mac); v("auth_replays", m.auth_replays);
  v.object("auth", m.auth);
}

template <typename V> void visit(amsmc::config_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("instance_id", m.instance_id); v("source", m.source); v("text", m.text);
  v("sha256", m.sha256); v("changes", m.changes); v("change", m.change);
  v.object("auth", m.auth);
}

template <typename V> void visit(amsmc::config_set_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("assignments", m.assignments);
  v.object("auth", m.auth);
}

template <typename V> void visit(amsmc::config_answer_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("instance_id", m.instance_id); v("accepted", m.accepted);
  v("reason", m.reason); v("sha256", m.sha256); v("accepted_changes", m.accepted_changes);
  v("refused_changes", m.refused_changes);
  v.object("auth", m.auth);
}

template <typename V> void visit(amsmc::hwio_status_t& m, V& v) {
  v("utime", m.utime); v("seq", m.seq); v("connected", m.connected); v("watchdog_active", m.watchdog_active);
  v("last_u_v", m.last_u_v); v("samples", m.samples); v("missed_periods", m.missed_periods);
  v("read_errors", m.read_errors); v("write_errors", m.write_errors); v("reconnects", m.reconnects);
  v("watchdog_trips", m.watchdog_trips); v("commands_written", m.commands_written);
  v("latched_source_id", m.latched_source_id); v("foreign_fault", m.foreign_fault);
  v("foreign_commands", m.foreign_commands); v("foreign_source_id", m.foreign_source_id); v("last_error", m.last_error);
  v("undecodable_commands", m.undecodable_commands); v("invalid_commands", m.invalid_commands);
  v("auth_unsigned", m.auth_unsigned); v("auth_bad_mac", m.auth_bad_mac); v("auth_replays", m.auth_replays);
  v.object("auth", m.auth);
}

class Filler {
 public:
  explicit Filler(std::uint64_t seed) : rng_(seed) {}
  template <typename T> void operator()(const char*, T& x) {
    if constexpr (std::is_floating_point_v<T>) {
      x = value();
    } else {
      // The full range of the type, extremes included.
      std::uniform_int_distribution<long long> d(std::numeric_limits<T>::min(), std::numeric_limits<T>::max());
      x = static_cast<T>(d(rng_));
    }
  }
  void operator()(const char*, std::string& s) {
    const char* pieces[] = {"amsmc", " ", "fault: ", "\xc3\xa9", "\"q\"", "\\", "\n", "42"};
    s.clear();
    for (int i = 0; i < 6; ++i) s += pieces[rng_() % 8];
  }
  void array(const char*, double* x, int n) {
    for (int i = 0; i < n; ++i) x[i] = value();
  }
  void array(const char* name, int8_t* x, int n) {
    for (int i = 0; i < n; ++i) (*this)(name, x[i]);
  }
  template <typename T> void object(const char*, T& x) { visit(x, *this); }

 private:
  double value() {
    switch (rng_() % 10) {
      case 0: return std::nan("");  // "no data yet" travels too
      case 1: return -0.0;
      case 2: return 1e-300;
      default: return std::uniform_real_distribution<double>(-1e6, 1e6)(rng_);
    }
  }
  std::mt19937_64 rng_;
};

class JsonPrinter {
 public:
  template <typename T> void operator()(const char* name, T& x) {
    key(name);
    if constexpr (std::is_floating_point_v<T>) number(x); else out_ << static_cast<long long>(x);
  }
  void operator()(const char* name, std::string& s) {
    key(name);
    out_ << '"';
    for (unsigned char c : s) {
      if (c == '"' || c == '\\') out_ << '\\' << c;
      else if (c == '\n') out_ << "\\n";
      else if (c < 0x20) { char buf[8]; std::snprintf(buf, sizeof buf, "\\u%04x", c); out_ << buf; }
      else out_ << c;
    }
    out_ << '"';
  }
  void array(const char* name, double* x, int n) {
    key(name);
    out_ << '[';
    for (int i = 0; i < n; ++i) { if (i) out_ << ", "; number(x[i]); }
    out_ << ']';
  }
  void array(const char* name, int8_t* x, int n) {
    key(name);
    out_ << '[';
    for (int i = 0; i < n; ++i) out_ << (i ? ", " : "") << static_cast<int>(x[i]);
    out_ << ']';
  }
  template <typename T> void object(const char* name, T& x) {
    key(name);
    JsonPrinter inner;
    visit(x, inner);
    out_ << inner.str();
  }
  std::string str() const { return "{" + out_.str() + "}"; }

 private:
  void key(const char* name) { out_ << (first_ ? "" : ", ") << '"' << name << "\": "; first_ = false; }
  void number(double x) {
    if (std::isnan(x)) { out_ << "NaN"; return; }
    if (std::isinf(x)) { out_ << (x > 0 ? "Infinity" : "-Infinity"); return; }
    if (x == 0.0) { out_ << (std::signbit(x) ? "-0.0" : "0.0"); return; }  // JSON's -0 would read as int 0
    char buf[40];
    std::snprintf(buf, sizeof buf, "%.17g", x);
    out_ << buf;
  }
  std::ostringstream out_;
  bool first_ = true;
};

template <typename Msg>
int run(const std::string& mode, const std::vector<std::string>& args) {
  Msg m{};
  if (mode == "encode" && args.size() == 2) {
    Filler fill(std::stoull(args[0]));
    visit(m, fill);
    if constexpr (std::is_same_v<Msg, amsmc::trajectory_t>) m.num_knots = 1 + static_cast<int32_t>(m.num_knots & 0xff) % 256;
    std::vector<char> buf(static_cast<std::size_t>(m.getEncodedSize()));
    if (m.encode(buf.data(), 0, static_cast<int>(buf.size())) < 0) return 3;
    std::ofstream(args[1], std::ios::binary).write(buf.data(), static_cast<std::streamsize>(buf.size()));
  } else if (mode == "decode" && args.size() == 1) {
    std::ifstream in(args[0], std::ios::binary);
    std::vector<char> buf((std::istreambuf_iterator<char>(in)), {});
    if (m.decode(buf.data(), 0, static_cast<int>(buf.size())) < 0) {
      std::cerr << "decode failed\n";
      return 3;
    }
  } else {
    return 2;
  }
  JsonPrinter print;
  visit(m, print);
  std::cout << print.str() << "\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::cerr << "usage: amsmc-lcmtypes-roundtrip encode TYPE SEED FILE | decode TYPE FILE\n";
    return 2;
  }
  const std::string mode = argv[1], type = argv[2];
  const std::vector<std::string> args(argv + 3, argv + argc);
  int rc = 2;
  if (type == "sensor_t") rc = run<amsmc::sensor_t>(mode, args);
  else if (type == "command_t") rc = run<amsmc::command_t>(mode, args);
  else if (type == "trajectory_t") rc = run<amsmc::trajectory_t>(mode, args);
  else if (type == "request_t") rc = run<amsmc::request_t>(mode, args);
  else if (type == "status_t") rc = run<amsmc::status_t>(mode, args);
  else if (type == "hwio_status_t") rc = run<amsmc::hwio_status_t>(mode, args);
  else if (type == "config_t") rc = run<amsmc::config_t>(mode, args);
  else if (type == "config_set_t") rc = run<amsmc::config_set_t>(mode, args);
  else if (type == "config_answer_t") rc = run<amsmc::config_answer_t>(mode, args);
  if (rc == 2) std::cerr << "amsmc-lcmtypes-roundtrip: bad arguments for " << mode << " " << type << "\n";
  return rc;
}
