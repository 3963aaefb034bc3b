// amsmc_loop: the loop layer (ControlLoop and its configuration loading) bound
// into Python with nanobind, for the in-process engine (pybench.campaign.inproc).
//
// It is the same ControlLoop the amsmc-controller process runs, built from the
// same static libraries: the process is ControlLoop + LCM + a clock, this
// module is ControlLoop + Python. Nothing here computes control.
//
// Python API (docs/design/engines.md, "The in-process engine"):
//   ControlLoop.from_file(path, law=None, watchdog_timeout_s=None)
//   ControlLoop.from_toml(text, source="<toml>", law=None, watchdog_timeout_s=None)
//   loop.on_sensor(sample: SensorSample, now_us: int) -> Command
//   loop.on_request(action, seq=0, utime=0)   action: int (request_t) or "enable"/...
//   loop.on_trajectory(t_s, y_m, v_m_s, a_m_s2, j_m_s3, seq=1, start_utime=0, utime=0, mode=0)
//       -> (accepted: bool, reason: str)
//   loop.status -> Status (a read-only snapshot, status_t's field names)
//   loop.config_text, loop.config_sha256: the effective configuration and its hash
//   loop.set_config(assignments) -> (accepted, reason): a live change, taken by the next on_sensor
//   loop.copy_law_state_from(other): the law's state of another loop of the same law
// Field names follow the lcmtypes (sensor_t, command_t, status_t), so a status
// from here and one decoded from the process's log compare field by field.
//
// The fast path for the engine: a C entry point, `on_sensor_address`, that
// compiled code (numba) calls once per sample with `loop.handle`; it runs
// exactly what on_sensor runs, and both append to the loop's recording (see
// start_recording) so that the engine never goes through Python per step.
//
// Timing: the loop has no clock. `now_us` feeds only the watchdog; the engine
// passes the sample's utime (simulated time), so in process the watchdog runs on
// simulated time. compute_time_us and latency_us are measured by the process
// around the transport; here there is none, and they are NaN.

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "amsmc/config/live_config.hpp"
#include "amsmc/config/process_config.hpp"
#include "amsmc/settings/schema.hpp"
#include "amsmc/loop/control_loop.hpp"
#include "amsmc/base/instance_id.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace amsmc {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// One recorded control step: the command_t and the status_t of that step, as
// plain 8-byte fields (no padding), described to Python by kRecordFields.
struct StepRecord {
  int64_t command_utime, command_seq, command_instance_id, command_sensor_seq, command_sensor_utime;
  double command_u_v;
  int64_t command_state;
  int64_t utime, seq, instance_id, sensor_seq, trajectory_seq, state, order;
  double reference[5], error[4], sliding_surface, sliding_surface_dot, c_hat[3], theta_hat[2], f, g, inertia_ratio,
      dead_time_s, disturbance_m_s2, u_v, u_unsaturated_v, compute_time_us, period_us, latency_us, trajectory_time_s;
  int64_t missed_deadlines, stale_samples, rejected_samples, decode_failures, sequence_gaps, watchdog_trips,
      rejected_trajectories, foreign_messages, foreign_instance_id, rt_memory_locked, rt_priority, rt_cpu,
      status_drops, fault_code, reason_index, requests_received, dropped_requests, time_gaps, config_index,
      config_changes, refused_config_changes, trajectory_queue_depth, trajectory_tail_seq, trajectory_underruns;
  double trajectory_queued_s;
};

struct RecordField {
  const char* name;
  char kind;  // 'i' int64, 'f' float64
  int count;
  std::size_t offset;
};

#define AMSMC_FIELD(name, kind, count) RecordField{#name, kind, count, offsetof(StepRecord, name)}
const RecordField kRecordFields[] = {
    AMSMC_FIELD(command_utime, 'i', 1), AMSMC_FIELD(command_seq, 'i', 1), AMSMC_FIELD(command_instance_id, 'i', 1),
    AMSMC_FIELD(command_sensor_seq, 'i', 1),
    AMSMC_FIELD(command_sensor_utime, 'i', 1), AMSMC_FIELD(command_u_v, 'f', 1), AMSMC_FIELD(command_state, 'i', 1),
    AMSMC_FIELD(utime, 'i', 1), AMSMC_FIELD(seq, 'i', 1), AMSMC_FIELD(instance_id, 'i', 1), AMSMC_FIELD(sensor_seq, 'i', 1),
    AMSMC_FIELD(trajectory_seq, 'i', 1), AMSMC_FIELD(state, 'i', 1), AMSMC_FIELD(order, 'i', 1),
    AMSMC_FIELD(reference, 'f', 5), AMSMC_FIELD(error, 'f', 4), AMSMC_FIELD(sliding_surface, 'f', 1),
    AMSMC_FIELD(sliding_surface_dot, 'f', 1), AMSMC_FIELD(c_hat, 'f', 3), AMSMC_FIELD(theta_hat, 'f', 2),
    AMSMC_FIELD(f, 'f', 1), AMSMC_FIELD(g, 'f', 1), AMSMC_FIELD(inertia_ratio, 'f', 1), AMSMC_FIELD(dead_time_s, 'f', 1),
    AMSMC_FIELD(disturbance_m_s2, 'f', 1),
    AMSMC_FIELD(u_v, 'f', 1), AMSMC_FIELD(u_unsaturated_v, 'f', 1),
    AMSMC_FIELD(compute_time_us, 'f', 1), AMSMC_FIELD(period_us, 'f', 1), AMSMC_FIELD(latency_us, 'f', 1),
    AMSMC_FIELD(trajectory_time_s, 'f', 1),
    AMSMC_FIELD(missed_deadlines, 'i', 1), AMSMC_FIELD(stale_samples, 'i', 1), AMSMC_FIELD(rejected_samples, 'i', 1),
    AMSMC_FIELD(decode_failures, 'i', 1), AMSMC_FIELD(sequence_gaps, 'i', 1), AMSMC_FIELD(watchdog_trips, 'i', 1),
    AMSMC_FIELD(rejected_trajectories, 'i', 1), AMSMC_FIELD(foreign_messages, 'i', 1),
    AMSMC_FIELD(foreign_instance_id, 'i', 1), AMSMC_FIELD(rt_memory_locked, 'i', 1),
    AMSMC_FIELD(rt_priority, 'i', 1), AMSMC_FIELD(rt_cpu, 'i', 1), AMSMC_FIELD(status_drops, 'i', 1),
    AMSMC_FIELD(fault_code, 'i', 1), AMSMC_FIELD(reason_index, 'i', 1), AMSMC_FIELD(requests_received, 'i', 1),
    AMSMC_FIELD(dropped_requests, 'i', 1), AMSMC_FIELD(time_gaps, 'i', 1), AMSMC_FIELD(config_index, 'i', 1),
    AMSMC_FIELD(config_changes, 'i', 1), AMSMC_FIELD(refused_config_changes, 'i', 1),
    AMSMC_FIELD(trajectory_queue_depth, 'i', 1), AMSMC_FIELD(trajectory_tail_seq, 'i', 1),
    AMSMC_FIELD(trajectory_underruns, 'i', 1), AMSMC_FIELD(trajectory_queued_s, 'f', 1)};
#undef AMSMC_FIELD

std::string reason_of(const StatusReport& s) { return std::string(s.reason.data(), strnlen(s.reason.data(), s.reason.size())); }
std::string hash_of(const StatusReport& s) {
  return std::string(s.config_sha256.data(), strnlen(s.config_sha256.data(), s.config_sha256.size()));
}

/// Appends `text` (length `length`) to `distinct` unless it is the last entry; returns its index.
int64_t distinct_index(std::vector<std::string>& distinct, const char* text, std::size_t length) {
  if (distinct.back().size() != length || distinct.back().compare(0, length, text, length) != 0) {
    distinct.emplace_back(text, length);
  }
  return static_cast<int64_t>(distinct.size() - 1);
}

/// A ControlLoop with its recording: what the Python object owns.
class BoundLoop {
 public:
  BoundLoop(const ProcessConfig& config, std::string source)
      : source_(std::move(source)),
        law_name_(config.controller.law),
        loop_(config.controller, config.loop, draw_instance_id()),
        watchdog_timeout_s_(config.loop.watchdog_timeout_s),
        live_(config) {
    loop_.set_config_hash(live_.sha256());
    mark_unmeasured();
  }

  /// A live change, as the process takes one from config_set_t: checked here, taken by
  /// the next on_sensor. (accepted, reason).
  std::pair<bool, std::string> set_config(const std::string& assignments) {
    LiveConfig::Proposal proposal = live_.propose(assignments, "set_config");
    if (proposal.accepted && !loop_.offer_change(*proposal.law, proposal.sha256)) {
      proposal.accepted = false;
      proposal.reason = "set_config: the previous change has not been taken by a control step yet";
    }
    if (!proposal.accepted) {
      live_.count_refused();
      loop_.count_refused_change();
      return {false, proposal.reason};
    }
    live_.commit(std::move(proposal), assignments);
    return {true, std::string()};
  }

  const Command& on_sensor(const SensorSample& sample, int64_t now_us) {
    const Command& c = loop_.on_sensor(sample, now_us);
    mark_unmeasured();
    if (recording_) record(c);
    return c;
  }

  void on_request(int64_t action, int64_t seq, int64_t utime) {
    if (action < -128 || action > 127) {
      throw nb::value_error(("action must be a request_t action (1 enable, 2 disable, 3 estop, 4 reset), got " +
                             std::to_string(action)).c_str());
    }
    loop_.on_request(Request{utime, seq, static_cast<int8_t>(action)});
  }

  std::pair<bool, std::string> on_trajectory(const TrajectoryRequest& t) {
    const bool accepted = loop_.on_trajectory(t);
    return {accepted, accepted ? std::string() : reason_of(loop_.status())};
  }

  void start_recording(int64_t capacity) {
    if (capacity < 0) throw nb::value_error(("capacity must be >= 0, got " + std::to_string(capacity)).c_str());
    records_.clear();
    records_.reserve(static_cast<std::size_t>(capacity));
    reasons_.assign(1, std::string());
    hashes_.assign(1, std::string());
    recording_ = true;
  }

  void stop_recording() { recording_ = false; }

  [[nodiscard]] const ControlLoop& loop() const { return loop_; }
  [[nodiscard]] ControlLoop& loop() { return loop_; }
  [[nodiscard]] const std::string& source() const { return source_; }
  [[nodiscard]] const std::string& law() const { return law_name_; }
  [[nodiscard]] double watchdog_timeout_s() const { return watchdog_timeout_s_; }
  [[nodiscard]] const std::vector<StepRecord>& records() const { return records_; }
  /// The recording, moved out: the loop's is empty after.
  [[nodiscard]] std::vector<StepRecord> take_records() {
    std::vector<StepRecord> taken;
    taken.swap(records_);
    return taken;
  }
  [[nodiscard]] const std::vector<std::string>& reasons() const { return reasons_; }
  [[nodiscard]] const std::vector<std::string>& hashes() const { return hashes_; }
  [[nodiscard]] const std::string& config_text() const { return live_.text(); }
  [[nodiscard]] const std::string& config_sha256() const { return live_.sha256(); }
  [[nodiscard]] bool recording() const { return recording_; }
  [[nodiscard]] bool record_failed() const { return record_failed_; }
  void mark_record_failed() {
    record_failed_ = true;
    recording_ = false;
  }

 private:
  // The process measures these around its transport; in process there is none.
  void mark_unmeasured() {
    loop_.status().compute_time_us = kNaN;
    loop_.status().latency_us = kNaN;
  }

  void record(const Command& c) {
    const StatusReport& s = loop_.status();
    StepRecord r{};
    r.command_utime = c.utime_us;
    r.command_seq = c.seq;
    r.command_instance_id = c.instance_id;
    r.command_sensor_seq = c.sensor_seq;
    r.command_sensor_utime = c.sensor_utime_us;
    r.command_u_v = c.u_v;
    r.command_state = static_cast<int64_t>(c.state);
    r.utime = s.utime_us;
    r.seq = s.seq;
    r.instance_id = s.instance_id;
    r.sensor_seq = s.sensor_seq;
    r.trajectory_seq = s.trajectory_seq;
    r.state = static_cast<int64_t>(s.state);
    r.order = s.order;
    std::copy(s.reference.begin(), s.reference.end(), r.reference);
    std::copy(s.error.begin(), s.error.end(), r.error);
    r.sliding_surface = s.sliding_surface;
    r.sliding_surface_dot = s.sliding_surface_dot;
    std::copy(s.c_hat.begin(), s.c_hat.end(), r.c_hat);
    std::copy(s.theta_hat.begin(), s.theta_hat.end(), r.theta_hat);
    r.f = s.f;
    r.g = s.g;
    r.inertia_ratio = s.inertia_ratio;
    r.dead_time_s = s.dead_time_s;
    r.disturbance_m_s2 = s.disturbance_m_s2;
    r.u_v = s.u_v;
    r.u_unsaturated_v = s.u_unsaturated_v;
    r.compute_time_us = s.compute_time_us;
    r.period_us = s.period_us;
    r.latency_us = s.latency_us;
    r.trajectory_time_s = s.trajectory_time_s;
    r.missed_deadlines = s.counters.missed_deadlines;
    r.stale_samples = s.counters.stale_samples;
    r.rejected_samples = s.counters.rejected_samples;
    r.decode_failures = s.counters.decode_failures;
    r.sequence_gaps = s.counters.sequence_gaps;
    r.watchdog_trips = s.counters.watchdog_trips;
    r.rejected_trajectories = s.counters.rejected_trajectories;
    r.foreign_messages = s.counters.foreign_messages;
    r.foreign_instance_id = s.foreign_instance_id;
    r.rt_memory_locked = s.rt_memory_locked;
    r.rt_priority = s.rt_priority;
    r.rt_cpu = s.rt_cpu;
    r.status_drops = s.status_drops;
    r.fault_code = static_cast<int64_t>(s.fault_code);
    r.requests_received = s.counters.requests_received;
    r.dropped_requests = s.counters.dropped_requests;
    r.time_gaps = s.counters.time_gaps;
    r.config_changes = s.counters.config_changes;
    r.refused_config_changes = s.counters.refused_config_changes;
    r.trajectory_queue_depth = s.trajectory_queue_depth;
    r.trajectory_tail_seq = s.trajectory_tail_seq;
    r.trajectory_underruns = s.counters.trajectory_underruns;
    r.trajectory_queued_s = s.trajectory_queued_s;
    // Reasons and hashes change rarely: each distinct run of them is stored once.
    r.reason_index = distinct_index(reasons_, s.reason.data(), strnlen(s.reason.data(), s.reason.size()));
    r.config_index =
        distinct_index(hashes_, s.config_sha256.data(), strnlen(s.config_sha256.data(), s.config_sha256.size()));
    records_.push_back(r);
  }

  std::string source_;
  std::string law_name_;
  ControlLoop loop_;
  double watchdog_timeout_s_;
  bool recording_ = false;
  bool record_failed_ = false;
  LiveConfig live_;
  std::vector<StepRecord> records_;
  std::vector<std::string> reasons_{std::string()};
  std::vector<std::string> hashes_{std::string()};
};

// The C entry point for compiled callers (numba, through ctypes): one sensor
// sample in, the command's u_v out. It never throws into its caller: a failed
// recording (out of memory) is flagged and reported by take_recording().
double fast_on_sensor(uint64_t handle, int64_t utime, int64_t seq, double position_m, double velocity_m_s,
                                 double pressure_p_pa, double pressure_n_pa, int64_t now_us) {
  auto* bound = reinterpret_cast<BoundLoop*>(static_cast<uintptr_t>(handle));
  try {
    return bound->on_sensor(SensorSample{utime, seq, position_m, velocity_m_s, pressure_p_pa, pressure_n_pa}, now_us)
        .u_v;
  } catch (...) {
    bound->mark_record_failed();
    return bound->loop().last_command().u_v;
  }
}

ProcessConfig with_overrides(ProcessConfig config, const std::optional<std::string>& law,
                             const std::optional<double>& watchdog_timeout_s) {
  // As the process's --law and --watchdog-timeout: checked as the file's values, then the whole again.
  if (law) override_setting(config, "controller.law", *law, "override");
  if (watchdog_timeout_s) override_setting(config, "loop.watchdog_timeout_s", toml_float(*watchdog_timeout_s), "override");
  if (law || watchdog_timeout_s) finish_process_config(config, "override");
  return config;
}

/// A 1-D float64 copy of `value`, or TypeError/ValueError naming `name`.
std::vector<double> float_vector(nb::handle value, const char* name) {
  nb::object numpy = nb::module_::import_("numpy");
  nb::object array;
  try {
    array = numpy.attr("asarray")(value);
  } catch (nb::python_error& e) {
    throw nb::type_error((std::string(name) + " must be a 1-D array of numbers: " + e.what()).c_str());
  }
  nb::object dtype = array.attr("dtype");
  const std::string kind = nb::cast<std::string>(nb::str(dtype.attr("kind")));
  if (kind != "f" && kind != "i" && kind != "u") {
    throw nb::type_error(
        (std::string(name) + " must be a 1-D array of numbers, got dtype " + nb::cast<std::string>(nb::str(dtype)))
            .c_str());
  }
  const int ndim = nb::cast<int>(nb::object(array.attr("ndim")));
  if (ndim != 1) {
    throw nb::value_error(
        (std::string(name) + " must be 1-D, got shape " + nb::cast<std::string>(nb::str(nb::object(array.attr("shape"))))).c_str());
  }
  nb::object contiguous = numpy.attr("ascontiguousarray")(array, "dtype"_a = "float64");
  auto view = nb::cast<nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>>(contiguous);
  return std::vector<double>(view.data(), view.data() + view.shape(0));
}

template <std::size_t N>
nb::ndarray<nb::numpy, double> numpy_copy(const std::array<double, N>& values) {
  auto* data = new double[N];
  std::copy(values.begin(), values.end(), data);
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  return nb::ndarray<nb::numpy, double>(data, {N}, owner);
}

int8_t action_from_name(const std::string& name) {
  if (name == "enable") return static_cast<int8_t>(RequestAction::kEnable);
  if (name == "disable") return static_cast<int8_t>(RequestAction::kDisable);
  if (name == "estop") return static_cast<int8_t>(RequestAction::kEstop);
  if (name == "reset") return static_cast<int8_t>(RequestAction::kReset);
  throw nb::value_error(("action must be \"enable\", \"disable\", \"estop\" or \"reset\", got \"" + name + "\"").c_str());
}

}  // namespace
}  // namespace amsmc

NB_MODULE(amsmc_loop, m) {
  using namespace amsmc;
  m.doc() = "amsmc's ControlLoop (the controller process's loop layer) bound into Python for the in-process engine.";

  nb::exception<ConfigError>(m, "ConfigError", PyExc_ValueError);

  m.attr("IDLE") = static_cast<int>(LoopState::kIdle);
  m.attr("RUNNING") = static_cast<int>(LoopState::kRunning);
  m.attr("FAULT") = static_cast<int>(LoopState::kFault);
  m.attr("ENABLE") = static_cast<int>(RequestAction::kEnable);
  m.attr("DISABLE") = static_cast<int>(RequestAction::kDisable);
  m.attr("ESTOP") = static_cast<int>(RequestAction::kEstop);
  m.attr("RESET") = static_cast<int>(RequestAction::kReset);
  m.attr("MAX_KNOTS") = SepticHermiteTrajectory::kMaxKnots;
  m.attr("LAWS") = law_names();
  m.attr("on_sensor_address") = reinterpret_cast<uintptr_t>(&fast_on_sensor);

  m.def(
      "schema",
      [] {
        // The controller file's schema, one dict per key (what --print-schema json prints).
        const Schema<ProcessConfig>& schema = controller_schema();
        nb::list keys;
        for (const Key<ProcessConfig>& k : schema.keys()) {
          nb::dict d;
          d["name"] = k.name;
          d["type"] = Schema<ProcessConfig>::kind_text(k.kind);
          d["count"] = k.count;
          d["unit"] = k.unit;
          d["required"] = k.required;
          d["live"] = k.change == Change::kLive;
          d["low"] = k.range.lo;
          d["low_open"] = k.range.lo_open;
          d["high"] = k.range.hi;
          d["high_open"] = k.range.hi_open;
          nb::list choices;
          for (const char* c : k.choices) choices.append(c);
          d["choices"] = choices;
          d["description"] = k.description;
          d["conditions"] = k.conditions;
          keys.append(d);
        }
        return keys;
      },
      "Every key of the controller file: name, type, count, unit, required, live, the valid range (low, high and "
      "whether each is open) or choices, description and the cross-key conditions it takes part in.");

  nb::list fields;
  for (const RecordField& f : kRecordFields) {
    fields.append(nb::make_tuple(f.name, std::string(1, f.kind), f.count, f.offset));
  }
  m.attr("RECORD_FIELDS") = fields;
  m.attr("RECORD_SIZE") = sizeof(StepRecord);

  nb::class_<SensorSample>(m, "SensorSample", "One sensor_t: utime (us), seq, position_m, velocity_m_s (NaN: none), "
                                              "pressure_p_pa, pressure_n_pa (Pa abs).")
      .def(nb::init<>())
      .def(
          "__init__",
          [](SensorSample* s, int64_t utime, int64_t seq, double position_m, double pressure_p_pa,
             double pressure_n_pa, double velocity_m_s) {
            new (s) SensorSample{utime, seq, position_m, velocity_m_s, pressure_p_pa, pressure_n_pa};
          },
          "utime"_a, "seq"_a, "position_m"_a, "pressure_p_pa"_a, "pressure_n_pa"_a,
          "velocity_m_s"_a = std::numeric_limits<double>::quiet_NaN())
      .def_rw("utime", &SensorSample::utime_us)
      .def_rw("seq", &SensorSample::seq)
      .def_rw("position_m", &SensorSample::position_m)
      .def_rw("velocity_m_s", &SensorSample::velocity_m_s)
      .def_rw("pressure_p_pa", &SensorSample::pressure_p_pa)
      .def_rw("pressure_n_pa", &SensorSample::pressure_n_pa)
      .def("__repr__", [](const SensorSample& s) {
        return "SensorSample(utime=" + std::to_string(s.utime_us) + ", seq=" + std::to_string(s.seq) + ", position_m=" +
               std::to_string(s.position_m) + ", ...)";
      });

  nb::class_<Command>(m, "Command", "One command_t: the answer to a sensor sample.")
      .def_ro("utime", &Command::utime_us)
      .def_ro("seq", &Command::seq)
      .def_ro("instance_id", &Command::instance_id)
      .def_ro("sensor_seq", &Command::sensor_seq)
      .def_ro("sensor_utime", &Command::sensor_utime_us)
      .def_ro("u_v", &Command::u_v)
      .def_prop_ro("state", [](const Command& c) { return static_cast<int>(c.state); })
      .def("__repr__", [](const Command& c) {
        return "Command(seq=" + std::to_string(c.seq) + ", sensor_seq=" + std::to_string(c.sensor_seq) +
               ", u_v=" + std::to_string(c.u_v) + ", state=" + to_string(c.state) + ")";
      });

  nb::class_<StatusReport>(m, "Status", "A read-only snapshot of every field status_t carries, by status_t's names.")
      .def_ro("utime", &StatusReport::utime_us)
      .def_ro("seq", &StatusReport::seq)
      .def_ro("instance_id", &StatusReport::instance_id)
      .def_ro("sensor_seq", &StatusReport::sensor_seq)
      .def_ro("trajectory_seq", &StatusReport::trajectory_seq)
      .def_prop_ro("state", [](const StatusReport& s) { return static_cast<int>(s.state); })
      .def_prop_ro("law", [](const StatusReport& s) { return std::string(s.law); })
      .def_prop_ro("order", [](const StatusReport& s) { return static_cast<int>(s.order); })
      .def_prop_ro("reference", [](const StatusReport& s) { return numpy_copy(s.reference); }, nb::rv_policy::move)
      .def_prop_ro("error", [](const StatusReport& s) { return numpy_copy(s.error); }, nb::rv_policy::move)
      .def_ro("sliding_surface", &StatusReport::sliding_surface)
      .def_ro("sliding_surface_dot", &StatusReport::sliding_surface_dot)
      .def_prop_ro("c_hat", [](const StatusReport& s) { return numpy_copy(s.c_hat); }, nb::rv_policy::move)
      .def_prop_ro("theta_hat", [](const StatusReport& s) { return numpy_copy(s.theta_hat); }, nb::rv_policy::move)
      .def_ro("f", &StatusReport::f)
      .def_ro("g", &StatusReport::g)
      .def_ro("inertia_ratio", &StatusReport::inertia_ratio)
      .def_ro("dead_time_s", &StatusReport::dead_time_s)
      .def_ro("disturbance_m_s2", &StatusReport::disturbance_m_s2)
      .def_ro("u_v", &StatusReport::u_v)
      .def_ro("u_unsaturated_v", &StatusReport::u_unsaturated_v)
      .def_ro("compute_time_us", &StatusReport::compute_time_us)
      .def_ro("period_us", &StatusReport::period_us)
      .def_ro("latency_us", &StatusReport::latency_us)
      .def_ro("trajectory_time_s", &StatusReport::trajectory_time_s)
      .def_prop_ro("trajectory_queue_depth", [](const StatusReport& s) { return static_cast<int>(s.trajectory_queue_depth); })
      .def_ro("trajectory_tail_seq", &StatusReport::trajectory_tail_seq)
      .def_ro("trajectory_queued_s", &StatusReport::trajectory_queued_s)
      .def_prop_ro("trajectory_underruns", [](const StatusReport& s) { return s.counters.trajectory_underruns; })
      .def_prop_ro("missed_deadlines", [](const StatusReport& s) { return s.counters.missed_deadlines; })
      .def_prop_ro("stale_samples", [](const StatusReport& s) { return s.counters.stale_samples; })
      .def_prop_ro("rejected_samples", [](const StatusReport& s) { return s.counters.rejected_samples; })
      .def_prop_ro("decode_failures", [](const StatusReport& s) { return s.counters.decode_failures; })
      .def_prop_ro("sequence_gaps", [](const StatusReport& s) { return s.counters.sequence_gaps; })
      .def_prop_ro("watchdog_trips", [](const StatusReport& s) { return s.counters.watchdog_trips; })
      .def_prop_ro("rejected_trajectories", [](const StatusReport& s) { return s.counters.rejected_trajectories; })
      .def_prop_ro("foreign_messages", [](const StatusReport& s) { return s.counters.foreign_messages; })
      .def_ro("foreign_instance_id", &StatusReport::foreign_instance_id)
      .def_prop_ro("rt_memory_locked", [](const StatusReport& s) { return static_cast<int>(s.rt_memory_locked); })
      .def_prop_ro("rt_priority", [](const StatusReport& s) { return static_cast<int>(s.rt_priority); })
      .def_prop_ro("rt_cpu", [](const StatusReport& s) { return static_cast<int>(s.rt_cpu); })
      .def_ro("status_drops", &StatusReport::status_drops)
      .def_prop_ro("fault_code", [](const StatusReport& s) { return static_cast<int>(s.fault_code); })
      .def_prop_ro("reason", [](const StatusReport& s) { return reason_of(s); })
      .def_prop_ro("requests_received", [](const StatusReport& s) { return s.counters.requests_received; })
      .def_prop_ro("dropped_requests", [](const StatusReport& s) { return s.counters.dropped_requests; })
      .def_prop_ro("time_gaps", [](const StatusReport& s) { return s.counters.time_gaps; })
      .def_prop_ro("config_sha256", [](const StatusReport& s) { return hash_of(s); })
      .def_prop_ro("config_changes", [](const StatusReport& s) { return s.counters.config_changes; })
      .def_prop_ro("refused_config_changes", [](const StatusReport& s) { return s.counters.refused_config_changes; })
      .def("__repr__", [](const StatusReport& s) {
        return std::string("Status(seq=") + std::to_string(s.seq) + ", state=" + to_string(s.state) + ", law=" + s.law +
               ", fault_code=" + std::to_string(static_cast<int>(s.fault_code)) + ", reason=\"" + reason_of(s) + "\")";
      });

  nb::class_<BoundLoop>(m, "ControlLoop",
                        "The controller process's ControlLoop, in process. Build it with from_file or from_toml.")
      .def_static(
          "from_file",
          [](const std::string& path, std::optional<std::string> law, std::optional<double> watchdog_timeout_s) {
            return new BoundLoop(with_overrides(load_process_config(path), law, watchdog_timeout_s), path);
          },
          "path"_a, "law"_a = nb::none(), "watchdog_timeout_s"_a = nb::none(), nb::rv_policy::take_ownership,
          "A loop from a controller TOML file, checked as amsmc-controller checks it (ConfigError names the file, "
          "the key and the value); `law` and `watchdog_timeout_s` override the file, as --law and "
          "--watchdog-timeout do.")
      .def_static(
          "from_toml",
          [](const std::string& text, const std::string& source, std::optional<std::string> law,
             std::optional<double> watchdog_timeout_s) {
            return new BoundLoop(with_overrides(load_process_config_text(text, source), law, watchdog_timeout_s),
                                 source);
          },
          "text"_a, "source"_a = "<toml>", "law"_a = nb::none(), "watchdog_timeout_s"_a = nb::none(),
          nb::rv_policy::take_ownership, "A loop from controller TOML text; `source` names it in errors.")
      .def("on_sensor", &BoundLoop::on_sensor, "sample"_a, "now_us"_a, nb::rv_policy::copy,
           "One sensor-paced control step; `now_us` feeds the watchdog only. Returns the Command answering the "
           "sample (a rejected sample is answered as the process answers it).")
      .def("on_request", &BoundLoop::on_request, "action"_a, "seq"_a = 0, "utime"_a = 0,
           "A request_t: ENABLE (1), DISABLE (2), ESTOP (3) or RESET (4); an unknown action is refused in the "
           "status, as the process refuses it.")
      .def(
          "on_request",
          [](BoundLoop& self, const std::string& action, int64_t seq, int64_t utime) {
            self.on_request(action_from_name(action), seq, utime);
          },
          "action"_a, "seq"_a = 0, "utime"_a = 0)
      .def(
          "on_trajectory",
          [](BoundLoop& self, nb::handle t_s, nb::handle y_m, nb::handle v_m_s, nb::handle a_m_s2, nb::handle j_m_s3,
             int64_t seq, int64_t start_utime, int64_t utime, int mode) {
            const char* names[5] = {"t_s", "y_m", "v_m_s", "a_m_s2", "j_m_s3"};
            const nb::handle values[5] = {t_s, y_m, v_m_s, a_m_s2, j_m_s3};
            std::vector<double> columns[5];
            for (int i = 0; i < 5; ++i) {
              columns[i] = float_vector(values[i], names[i]);
              if (columns[i].size() != columns[0].size()) {
                throw nb::value_error((std::string(names[i]) + " has " + std::to_string(columns[i].size()) +
                                       " knots but t_s has " + std::to_string(columns[0].size()))
                                          .c_str());
              }
            }
            auto request = std::make_unique<TrajectoryRequest>();
            request->utime_us = utime;
            request->seq = seq;
            request->start_utime_us = start_utime;
            // As the LCM bridge: any int8 reaches the loop, which refuses a mode it does not know.
            if (mode < INT8_MIN || mode > INT8_MAX) throw nb::value_error(("mode must fit an int8, got " + std::to_string(mode)).c_str());
            request->mode = static_cast<TrajectoryMode>(mode);
            // As the LCM bridge: the count is kept as given, at most MAX_KNOTS knots are copied, and the
            // loop refuses a bad count with the process's message.
            request->num_knots = static_cast<int32_t>(std::min<std::size_t>(columns[0].size(), INT32_MAX));
            const std::size_t n = std::min<std::size_t>(columns[0].size(), SepticHermiteTrajectory::kMaxKnots);
            for (std::size_t i = 0; i < n; ++i) {
              request->knots[i] = {columns[0][i], columns[1][i], columns[2][i], columns[3][i], columns[4][i]};
            }
            return self.on_trajectory(*request);
          },
          "t_s"_a.none(), "y_m"_a.none(), "v_m_s"_a.none(), "a_m_s2"_a.none(), "j_m_s3"_a.none(), "seq"_a = 1, "start_utime"_a = 0, "utime"_a = 0, "mode"_a = 0,
          "A trajectory_t from knot arrays (s, m, m/s, m/s^2, m/s^3); start_utime = 0 starts on receipt; mode 0 "
          "replaces the queue, 1 appends the segment to it (trajectory_t.MODE_*). Returns (accepted, reason): a "
          "refused trajectory leaves the queue as it was, as in the process.")
      .def("on_foreign_source", [](BoundLoop& self, int64_t instance_id) { self.loop().on_foreign_source(instance_id); },
           "instance_id"_a, "What the process does when another controller publishes on its channels: a FAULT.")
      .def("check_watchdog", [](BoundLoop& self, int64_t now_us) { return self.loop().check_watchdog(now_us); },
           "now_us"_a, "The watchdog alone, as the process runs it when no sample arrives; True if it tripped.")
      .def_prop_ro("status", [](const BoundLoop& self) { return self.loop().status(); }, nb::rv_policy::copy,
                   "A snapshot of the status of the last step (status_t's fields).")
      .def_prop_ro("state", [](const BoundLoop& self) { return static_cast<int>(self.loop().state()); })
      .def_prop_ro("last_command", [](const BoundLoop& self) { return self.loop().last_command(); },
                   nb::rv_policy::copy)
      .def_prop_ro("safe_command", [](const BoundLoop& self) { return self.loop().safe_command(); })
      .def_prop_ro("law", &BoundLoop::law)
      .def_prop_ro("source", &BoundLoop::source)
      .def_prop_ro("watchdog_timeout_s", &BoundLoop::watchdog_timeout_s)
      .def_prop_ro("config_text", &BoundLoop::config_text,
                   "The effective configuration as canonical TOML (what amsmc-controller publishes in config_t).")
      .def_prop_ro("config_sha256", &BoundLoop::config_sha256, "SHA-256 of config_text, as status_t carries it.")
      .def("set_config", &BoundLoop::set_config, "assignments"_a,
           "A live change (TOML `table.key = value` lines), checked as the process checks config_set_t; the next "
           "on_sensor takes it whole. Returns (accepted, reason).")
      .def(
          "copy_law_state_from",
          [](BoundLoop& self, const BoundLoop& other) {
            if (!self.loop().law().copy_state(other.loop().law())) {
              throw nb::value_error(("copy_law_state_from: the laws differ (" + self.law() + ", " + other.law() + ")")
                                        .c_str());
            }
          },
          "other"_a,
          "The law's state (estimates, integrators, filters) of `other`, a loop of the same law; this loop's "
          "gains are kept: a run with other gains restarted from another run's state.")
      .def_prop_ro("handle", [](const BoundLoop& self) { return reinterpret_cast<uintptr_t>(&self); },
                   "The address on_sensor_address takes as its first argument; valid while this object lives.")
      .def("start_recording", &BoundLoop::start_recording, "capacity"_a,
           "Record every step from now on (command and status), `capacity` steps reserved.")
      .def("stop_recording", &BoundLoop::stop_recording)
      .def(
          "take_recording",
          [](BoundLoop& self) {
            if (self.record_failed()) throw std::runtime_error("the recording ran out of memory and was stopped");
            // The records themselves, not a copy: the array owns them (some 10 MB for a 20 s run).
            auto* taken = new std::vector<StepRecord>(self.take_records());
            nb::capsule owner(taken, [](void* p) noexcept { delete static_cast<std::vector<StepRecord>*>(p); });
            nb::ndarray<nb::numpy, uint8_t, nb::ndim<1>> data(reinterpret_cast<uint8_t*>(taken->data()),
                                                              {taken->size() * sizeof(StepRecord)}, owner);
            return nb::make_tuple(data, self.reasons(), self.hashes());
          },
          "(a uint8 array of RECORD_SIZE-byte records laid out as RECORD_FIELDS, the distinct reasons by "
          "reason_index, the distinct configuration hashes by config_index). The records are moved out: a second "
          "call without a new recording gives none.")
      .def("__repr__", [](const BoundLoop& self) {
        return "ControlLoop(law=" + self.law() + ", source=" + self.source() + ", state=" +
               to_string(self.loop().state()) + ")";
      });
}
