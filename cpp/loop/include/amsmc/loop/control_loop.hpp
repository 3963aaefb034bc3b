#pragma once
// ControlLoop: timing, watchdog, state machine and statistics around a control
// law. It has no LCM and no clock: the caller passes every time in, so a
// scripted test drives it exactly as the process does.
//
// Timing assumptions:
//  1. Controller time is the sensor's utime (rig clock), in both modes; the
//     adaptive laws integrate over the measured step between accepted samples.
//  2. Sensor-paced mode: on_sensor() runs exactly one control step per sample
//     and returns the command that answers it (echoing its seq).
//  3. Internal-clock mode: on_sample() stores the newest sample; on_tick(),
//     called at each absolute deadline, steps on it if it is new and otherwise
//     counts a stale sample and repeats the last command.
//  4. `now_us` arguments are a monotonic clock (CLOCK_MONOTONIC in the process),
//     used only by the watchdog: no valid sample for loop.watchdog_timeout_s
//     while RUNNING is a FAULT.
//  5. Nothing here allocates or throws after construction.
//  6. A live gain change (offer_change, from the thread that receives it) is
//     taken at the start of the next step, whole: the law takes the new gains
//     and keeps its state, and that step's status carries the new hash. It
//     crosses threads through a law object the loop allocated at construction.
//
// States: IDLE (safe command, waits for ENABLE) -> RUNNING (tracks the
// trajectory's segments, TrajectoryQueue: a replacing one starts a programme, an
// appended one is queued after it; with none, holds the position it had when
// enabled; after the last knot holds the final point, or stops smoothly if the
// queue ran dry mid-move) -> FAULT (latched, safe command, needs RESET). E-stop
// goes to FAULT at once. A refused trajectory does not fault: the queue stays as
// it was and the status says why.
//
// Stops (ESTOP, DISABLE) bypass every queue: latch_request(), safe from any
// thread and lock-free, latches them, and the loop honours them at the start of
// its next step (on_sensor, on_tick: with or without a new sample) before
// anything else. A stop holds until the loop has answered a sample after it: an
// ENABLE or RESET that arrives in between is refused, so nothing that arrives
// with a stop, before or after it, undoes it. Ordinary requests (ENABLE, RESET,
// anything else) are applied in arrival order, on_request() in the loop's
// thread, or on_queued_request() for one the receive thread counted and queued.
// Reactions to bad input:
//  - non-finite or out-of-range sample: rejected (counted), answered with the
//    safe command, and a FAULT if RUNNING;
//  - repeated or out-of-order seq, or a utime that does not increase: rejected
//    (counted), answered with the previous command, no step;
//  - a gap in seq: counted, the sample is used;
//  - a gap in time, a utime advance beyond loop.max_dt_periods periods: counted
//    (time_gaps); the filters are re-seeded, the laws integrate one nominal
//    period and the trajectory's clock advances one period; beyond the
//    watchdog's time while RUNNING, a FAULT (sample clock jump);
//  - no sample in order for the watchdog's time (a source that restarted, or
//    this process stopped): the next sample starts a new stream, its seq and
//    utime taken as they come, the filters re-seeded (counted in time_gaps);
//  - a command_t or status_t of another controller instance on this loop's
//    channels (on_foreign_source): counted, and a FAULT whatever the state: two
//    controllers answering one valve is never safe.

#include <array>
#include <atomic>
#include <limits>
#include <memory>
#include <string>

#include "amsmc/config/process_config.hpp"
#include "amsmc/core/adaptive_moving_smc.hpp"
#include "amsmc/core/control_law.hpp"
#include "amsmc/core/filtered_differentiator.hpp"
#include "amsmc/core/pneumatic_control_model.hpp"
#include "amsmc/core/trajectory_queue.hpp"
#include "amsmc/loop/loop_types.hpp"

namespace amsmc {

class ControlLoop {
 public:
  /// Builds the model and the law named by config.law; throws ConfigError on bad settings.
  /// `instance_id` goes into every command and status (the process draws it at random).
  ControlLoop(const ControllerConfig& config, const LoopSettings& settings, int64_t instance_id = 0);

  /// Sensor-paced step; `now_us` is the monotonic receipt time.
  const Command& on_sensor(const SensorSample& sample, int64_t now_us);

  /// Internal clock: store the newest sample (no step).
  void on_sample(const SensorSample& sample, int64_t now_us);
  /// Internal clock: the deadline tick; `missed` deadlines were skipped before it.
  const Command& on_tick(int64_t now_us, int64_t missed);

  /// The loop's thread: any request as it arrives (a stop is honoured at once).
  void on_request(const Request& request);
  /// Any thread, lock-free: counts the request as received and latches it if it is
  /// a stop (ESTOP, DISABLE), which the next step honours; true then. False for an
  /// ordinary request, which the caller hands to the loop's thread (on_queued_request).
  bool latch_request(const Request& request) noexcept;
  /// The loop's thread: an ordinary request that latch_request() already counted.
  void on_queued_request(const Request& request);
  /// The loop's thread: an ordinary request the caller's queue dropped when full.
  void on_dropped_request() { ++status_.counters.dropped_requests; }
  /// The loop's thread: honours the latched stops now and refreshes the request
  /// counters. Every step begins with it; the internal clock also calls it first
  /// thing at each tick, before it takes the queued requests and trajectories.
  void honour_stops();
  /// True when the trajectory was accepted; otherwise status().reason says why.
  bool on_trajectory(const TrajectoryRequest& trajectory);
  void on_decode_failure() { ++status_.counters.decode_failures; }
  /// A command_t or status_t from another instance (`instance_id`, 0 when it did not decode).
  void on_foreign_source(int64_t instance_id);

  /// The watchdog alone (when no sample arrives); true if it just tripped.
  bool check_watchdog(int64_t now_us);

  /// The hash of the configuration in force (status_t.config_sha256); before the loop runs.
  void set_config_hash(const std::string& sha256);
  /// A live change, from one thread (the one that receives the changes; the loop's own
  /// in sensor-paced mode): `prepared` is the running law rebuilt from the new
  /// configuration, `sha256` that configuration's hash. Its parameters are copied now
  /// into the loop's spare law; the next step (on_sensor, on_tick) retunes the running
  /// law to them, keeping its state, before it computes. False, and nothing handed
  /// over, while the previous change waits for its step, or for a law of another kind.
  bool offer_change(const ControlLaw<3>& prepared, const std::string& sha256);
  /// A change refused before it reached the loop: counted in the status (any thread).
  void count_refused_change() { refused_changes_.fetch_add(1, std::memory_order_relaxed); }
  /// Changes the loop has taken since it was built (any thread).
  [[nodiscard]] int64_t changes_taken() const { return changes_taken_.load(std::memory_order_acquire); }
  /// The running law (for tests and the bindings: its state, copy_state).
  [[nodiscard]] const ControlLaw<3>& law() const { return *law_; }
  [[nodiscard]] ControlLaw<3>& law() { return *law_; }

  [[nodiscard]] LoopState state() const { return state_; }
  [[nodiscard]] const StatusReport& status() const { return status_; }
  /// The caller fills what only it can measure: compute time and latency.
  [[nodiscard]] StatusReport& status() { return status_; }
  [[nodiscard]] const Command& last_command() const { return command_; }
  [[nodiscard]] double safe_command() const { return config_.safe_command_v; }

 private:
  enum class SampleCheck { kOk, kInvalid, kOutOfOrder };

  /// Latches `request` if it is a stop (any thread); true then.
  bool latch_stop(const Request& request) noexcept;
  void apply_request(const Request& request);
  SampleCheck check_sample(const SensorSample& s, int64_t now_us);
  void step(const SensorSample& s, int64_t now_us);
  void fault(FaultCode code);
  void set_reason(const char* format, ...) __attribute__((format(printf, 2, 3)));
  void answer(const SensorSample& s, double u);
  void clear_control_status();
  /// Empties the trajectory queue (a stop, a fault, an enable): the loop holds.
  void stop_trajectory();
  /// Takes a change offer_change handed over, if one waits (the start of each step).
  void take_change();
  /// The model's mass from here on: model.mass_kg times min(the inertia estimator's
  /// ratio, the oscillation backoff's factor); status_t.inertia_ratio shows that ratio.
  void apply_inertia_ratio(double ratio);
  /// The loop's dead time from here on: into the status (status_t.dead_time_s).
  void apply_dead_time(double dead_time_s);

  ControllerConfig config_;
  LoopSettings settings_;
  PneumaticControlModel model_;
  std::unique_ptr<ControlLaw<3>> law_;
  const AdaptiveMovingSmc<3>* amsmc_;  ///< law_ when it is AMSMC (its disturbance estimate), else null
  FilteredDifferentiator velocity_;
  FirstOrderLowPass pressure_p_, pressure_n_;
  InertiaEstimator inertia_;
  DeadTimeEstimator dead_time_;
  OscillationBackoff backoff_;
  double estimated_inertia_ratio_ = 1.0;  // the inertia estimator's last ratio (1 when it is off)
  double previous_acceleration_ = std::numeric_limits<double>::quiet_NaN();  // the model's e'' + y_d'' of the last running step (NaN: none)

  LoopState state_ = LoopState::kIdle;
  Command command_;
  StatusReport status_;

  bool have_sample_ = false;     // a valid sample was accepted
  int64_t last_seq_ = 0;         // of the last sample that was in order
  bool have_seq_ = false;
  int64_t last_utime_us_ = 0;    // of the last accepted sample
  int64_t stream_receipt_us_ = 0;  // monotonic receipt of the last sample in order (seq and utime)
  bool new_stream_ = false;      // the old stream ended (no sample in order for the watchdog's time)
  int64_t last_receipt_us_ = 0;  // monotonic receipt of the last accepted sample
  double last_position_m_ = 0.0;

  // Stops latched by latch_request() (any thread) until honour_stops() honours them.
  static constexpr uint32_t kStopDisable = 1u, kStopEstop = 2u;
  std::atomic<uint32_t> latched_stops_{0};
  std::atomic<int64_t> latched_estop_seq_{0};    // request seq of the last e-stop latched
  std::atomic<int64_t> latched_disable_seq_{0};  // and of the last disable
  std::atomic<int64_t> requests_received_{0};
  bool stop_unanswered_ = false;  // a stop was honoured and no sample answered since
  bool stop_is_estop_ = false;    // which (an unanswered e-stop is kept), and its request seq,
  int64_t stop_seq_ = 0;          // for the reason of a refused ENABLE or RESET

  SensorSample newest_{};        // internal clock: the newest stored sample
  bool newest_is_fresh_ = false;
  int64_t newest_receipt_us_ = 0;
  int64_t overrun_streak_ = 0;

  // Live changes: the spare holds the offered gains until a step takes them.
  std::unique_ptr<ControlLaw<3>> spare_law_;
  std::array<char, 65> pending_hash_{};
  std::atomic<int> change_pending_{0};  // 1: spare_law_ and pending_hash_ hold a change for the next step
  std::atomic<int64_t> changes_taken_{0};
  std::atomic<int64_t> refused_changes_{0};

  // The trajectory's segments (TrajectoryQueue); empty = hold hold_position_m_.
  TrajectoryQueue queue_;
  int64_t trajectory_t0_us_ = 0;  // sensor time of the programme's t = 0
  double hold_position_m_ = 0.0;
};

/// The limits every trajectory segment is checked against, from the loop's settings.
TrajectoryLimits trajectory_limits(const LoopSettings& settings);

}  // namespace amsmc
