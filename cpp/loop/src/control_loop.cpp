#include "amsmc/loop/control_loop.hpp"

#include <algorithm>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <limits>

namespace amsmc {
namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

/// now - since in microseconds, as a double: defined for any two int64 (no overflow).
double elapsed_us(int64_t since, int64_t now) { return static_cast<double>(now) - static_cast<double>(since); }

/// counter += n, held at INT64_MAX instead of overflowing (a hostile seq can ask for 2^63).
void add_saturating(int64_t& counter, uint64_t n) {
  const auto room = static_cast<uint64_t>(std::numeric_limits<int64_t>::max() - counter);
  counter = n > room ? std::numeric_limits<int64_t>::max() : counter + static_cast<int64_t>(n);
}
}  // namespace

const char* to_string(LoopState state) {
  switch (state) {
    case LoopState::kIdle: return "IDLE";
    case LoopState::kRunning: return "RUNNING";
    case LoopState::kFault: return "FAULT";
  }
  return "?";
}

const char* to_string(FaultCode code) {
  switch (code) {
    case FaultCode::kNone: return "none";
    case FaultCode::kSensorTimeout: return "sensor timeout";
    case FaultCode::kSensorInvalid: return "invalid sensor sample";
    case FaultCode::kBeyondSoftStroke: return "beyond the soft stroke";
    case FaultCode::kControlInvalid: return "invalid control";
    case FaultCode::kOverrunStreak: return "overrun streak";
    case FaultCode::kEstop: return "e-stop";
    case FaultCode::kForeignController: return "another controller";
    case FaultCode::kSampleClockJump: return "sample clock jump";
  }
  return "?";
}

ControlLoop::ControlLoop(const ControllerConfig& config, const LoopSettings& settings, int64_t instance_id)
    : config_(config),
      settings_(settings),
      model_(config.model),
      law_(make_law(config, config.law)),
      amsmc_(as_law<AdaptiveMovingSmc<3>>(*law_)),
      velocity_(config.velocity.tau_s, config.velocity.order, "estimator.velocity_filter"),
      pressure_p_(config.velocity.pressure_filter_tau_s, "estimator.pressure_filter"),
      pressure_n_(config.velocity.pressure_filter_tau_s, "estimator.pressure_filter"),
      inertia_(config.inertia, config.model.mass_kg, config.model.viscous_friction_n_s_per_m),
      dead_time_(config.dead_time),
      backoff_(config.backoff),
      spare_law_(make_law(config, config.law)),
      queue_(trajectory_limits(settings)) {
  validate_loop_settings(settings, config.source);
  if (!law_->takes_model_estimates()) {
    // A law on the identified model (the paper's): no mass estimate, no backoff of it.
    config_.inertia.enabled = false;
    config_.backoff.enabled = false;
  }
  if (config_.inertia.enabled) apply_inertia_ratio(inertia_.ratio());
  if (config_.dead_time.enabled) apply_dead_time(dead_time_.dead_time_s());
  status_.law = law_->name();
  status_.instance_id = instance_id;
  command_.instance_id = instance_id;
  command_.u_v = config_.safe_command_v;
  clear_control_status();
}

void ControlLoop::set_config_hash(const std::string& sha256) {
  status_.config_sha256.fill('\0');
  sha256.copy(status_.config_sha256.data(), status_.config_sha256.size() - 1);
}

bool ControlLoop::offer_change(const ControlLaw<3>& prepared, const std::string& sha256) {
  if (change_pending_.load(std::memory_order_acquire) != 0) return false;
  if (!spare_law_->retune(prepared)) return false;
  pending_hash_.fill('\0');
  sha256.copy(pending_hash_.data(), pending_hash_.size() - 1);
  change_pending_.store(1, std::memory_order_release);
  return true;
}

void ControlLoop::take_change() {
  status_.counters.refused_config_changes = refused_changes_.load(std::memory_order_relaxed);
  if (change_pending_.load(std::memory_order_acquire) == 0) return;
  (void)law_->retune(*spare_law_);  // the spare is of the running law's kind: offer_change checked
  status_.config_sha256 = pending_hash_;
  ++status_.counters.config_changes;
  changes_taken_.fetch_add(1, std::memory_order_release);
  change_pending_.store(0, std::memory_order_release);
}

void ControlLoop::apply_inertia_ratio(double ratio) {
  estimated_inertia_ratio_ = ratio;
  const double applied = std::min(ratio, backoff_.factor());
  model_.set_mass_kg(config_.model.mass_kg * applied);
  status_.inertia_ratio = applied;
}

void ControlLoop::apply_dead_time(double dead_time_s) {
  status_.dead_time_s = dead_time_s;
}

void ControlLoop::set_reason(const char* format, ...) {
  va_list args;
  va_start(args, format);
  std::vsnprintf(status_.reason.data(), status_.reason.size(), format, args);
  va_end(args);
}

void ControlLoop::fault(FaultCode code) {
  if (state_ == LoopState::kFault) return;  // latched: the first fault is kept
  state_ = LoopState::kFault;
  status_.state = state_;
  status_.fault_code = code;
  stop_trajectory();
}

void ControlLoop::stop_trajectory() {
  queue_.clear();
  status_.trajectory_queue_depth = 0;
  status_.trajectory_tail_seq = -1;
  status_.trajectory_queued_s = 0.0;
}

void ControlLoop::clear_control_status() {
  status_.reference.fill(kNaN);
  status_.trajectory_time_s = kNaN;
  status_.error.fill(kNaN);
  status_.c_hat.fill(kNaN);
  status_.theta_hat.fill(kNaN);
  status_.sliding_surface = status_.sliding_surface_dot = kNaN;
  status_.f = status_.g = kNaN;
  status_.u_unsaturated_v = kNaN;
  status_.disturbance_m_s2 = kNaN;
}

ControlLoop::SampleCheck ControlLoop::check_sample(const SensorSample& s, int64_t now_us) {
  if (have_seq_ && s.seq <= last_seq_) {
    ++status_.counters.rejected_samples;
    set_reason("sample seq %lld refused: out of order or repeated (last seq %lld)", static_cast<long long>(s.seq),
               static_cast<long long>(last_seq_));
    return SampleCheck::kOutOfOrder;
  }
  if (have_sample_ && !new_stream_ && s.utime_us <= last_utime_us_) {
    ++status_.counters.rejected_samples;
    set_reason("sample seq %lld refused: utime %lld us does not increase (last %lld us)", static_cast<long long>(s.seq),
               static_cast<long long>(s.utime_us), static_cast<long long>(last_utime_us_));
    return SampleCheck::kOutOfOrder;
  }
  if (have_seq_) {
    // s.seq > last_seq_, so the difference is exact in uint64 whatever their values.
    add_saturating(status_.counters.sequence_gaps, static_cast<uint64_t>(s.seq) - static_cast<uint64_t>(last_seq_) - 1);
  }
  have_seq_ = true;
  last_seq_ = s.seq;
  stream_receipt_us_ = now_us;

  const LoopSettings& l = settings_;
  const char* bad = nullptr;
  double value = 0.0;
  if (!std::isfinite(s.position_m) || s.position_m < l.position_range_min_m || s.position_m > l.position_range_max_m) {
    bad = "position_m";
    value = s.position_m;
  } else if (!std::isfinite(s.pressure_p_pa) || s.pressure_p_pa < l.pressure_range_min_pa ||
             s.pressure_p_pa > l.pressure_range_max_pa) {
    bad = "pressure_p_pa";
    value = s.pressure_p_pa;
  } else if (!std::isfinite(s.pressure_n_pa) || s.pressure_n_pa < l.pressure_range_min_pa ||
             s.pressure_n_pa > l.pressure_range_max_pa) {
    bad = "pressure_n_pa";
    value = s.pressure_n_pa;
  } else if (std::isinf(s.velocity_m_s) || std::abs(s.velocity_m_s) > l.velocity_range_m_s) {
    bad = "velocity_m_s";  // NaN means "no velocity channel" and is fine
    value = s.velocity_m_s;
  }
  if (bad != nullptr) {
    ++status_.counters.rejected_samples;
    set_reason("sample seq %lld refused: %s = %.9g is not finite or out of range", static_cast<long long>(s.seq), bad,
               value);
    return SampleCheck::kInvalid;
  }
  return SampleCheck::kOk;
}

void ControlLoop::answer(const SensorSample& s, double u) {
  stop_unanswered_ = false;  // this answer went out in the stop's state
  command_.utime_us = s.utime_us;
  ++command_.seq;
  command_.sensor_seq = s.seq;
  command_.sensor_utime_us = s.utime_us;
  command_.u_v = u;
  command_.state = state_;
  status_.utime_us = s.utime_us;
  ++status_.seq;
  status_.sensor_seq = s.seq;
  status_.state = state_;
  status_.u_v = u;
}

const Command& ControlLoop::on_sensor(const SensorSample& s, int64_t now_us) {
  honour_stops();
  take_change();
  check_watchdog(now_us);
  if (have_seq_ && elapsed_us(stream_receipt_us_, now_us) > 1e6 * settings_.watchdog_timeout_s) {
    // No sample in order for the watchdog's time: that stream is over (its source
    // restarted, or this process was stopped). The next one is taken as it comes.
    have_seq_ = false;
    new_stream_ = true;
    ++status_.counters.time_gaps;
  }
  switch (check_sample(s, now_us)) {
    case SampleCheck::kOutOfOrder:
      answer(s, command_.u_v);  // no step: repeat what the valve already has
      return command_;
    case SampleCheck::kInvalid:
      if (state_ == LoopState::kRunning) fault(FaultCode::kSensorInvalid);
      clear_control_status();
      answer(s, config_.safe_command_v);
      return command_;
    case SampleCheck::kOk:
      break;
  }
  step(s, now_us);
  return command_;
}

void ControlLoop::on_sample(const SensorSample& s, int64_t now_us) {
  newest_ = s;
  newest_is_fresh_ = true;
  newest_receipt_us_ = now_us;
}

const Command& ControlLoop::on_tick(int64_t now_us, int64_t missed) {
  honour_stops();  // a stop is honoured on this tick, new sample or not
  take_change();
  status_.counters.missed_deadlines += missed;
  overrun_streak_ = missed > 0 ? overrun_streak_ + 1 : 0;
  if (overrun_streak_ >= settings_.overrun_fault_streak && state_ == LoopState::kRunning) {
    fault(FaultCode::kOverrunStreak);
    set_reason("%lld missed deadlines in a row (limit %d)", static_cast<long long>(overrun_streak_),
               settings_.overrun_fault_streak);
  }
  if (!newest_is_fresh_) {
    ++status_.counters.stale_samples;
    check_watchdog(now_us);
    if (state_ != LoopState::kRunning) command_.u_v = config_.safe_command_v;
    command_.state = state_;
    ++command_.seq;
    status_.state = state_;
    ++status_.seq;
    return command_;
  }
  newest_is_fresh_ = false;
  return on_sensor(newest_, newest_receipt_us_);
}

void ControlLoop::on_foreign_source(int64_t instance_id) {
  ++status_.counters.foreign_messages;
  status_.foreign_instance_id = instance_id;
  if (state_ == LoopState::kFault) return;  // latched: counted, the first fault is kept
  fault(FaultCode::kForeignController);
  if (instance_id != 0) {
    set_reason("another controller (instance %016llx) publishes on this controller's channels",
               static_cast<unsigned long long>(instance_id));
  } else {
    set_reason("a command_t or status_t that does not decode (an older build?) on this controller's channels");
  }
  clear_control_status();
  command_.u_v = config_.safe_command_v;
  command_.state = state_;
}

bool ControlLoop::check_watchdog(int64_t now_us) {
  if (state_ != LoopState::kRunning) return false;
  const double silent_s = 1e-6 * elapsed_us(last_receipt_us_, now_us);
  if (silent_s <= settings_.watchdog_timeout_s) return false;
  ++status_.counters.watchdog_trips;
  fault(FaultCode::kSensorTimeout);
  set_reason("no valid sensor sample for %.1f ms (watchdog %.1f ms)", 1e3 * silent_s,
             1e3 * settings_.watchdog_timeout_s);
  clear_control_status();
  command_.u_v = config_.safe_command_v;
  command_.state = state_;
  return true;
}

void ControlLoop::step(const SensorSample& s, int64_t now_us) {
  // The first sample of a stream only initialises the filters (step 0); the law
  // then integrates over the nominal period once. A gap (utime advanced beyond
  // loop.max_dt_periods periods) does the same: the filters are re-seeded on this
  // sample, the law integrates one nominal period, and the trajectory plays on
  // from where one period takes it. A gap beyond the watchdog's time while RUNNING
  // is a fault: no sensor is silent that long without the watchdog noticing, so
  // the sample clock jumped.
  const bool first = !have_sample_ || new_stream_;
  new_stream_ = false;
  // utime > last_utime_us_ (check_sample), so the difference is exact in uint64.
  const uint64_t advance_us = first ? 0 : static_cast<uint64_t>(s.utime_us) - static_cast<uint64_t>(last_utime_us_);
  const double advance = static_cast<double>(advance_us);
  const bool gap = !first && advance > settings_.max_dt_periods * settings_.period_s * 1e6;
  if (gap) {
    ++status_.counters.time_gaps;
    if (state_ == LoopState::kRunning && advance > 1e6 * settings_.watchdog_timeout_s) {
      fault(FaultCode::kSampleClockJump);
      set_reason("sample seq %lld: utime jumped %llu us (%.6g s) ahead in one step, beyond the watchdog's %.1f ms",
                 static_cast<long long>(s.seq), static_cast<unsigned long long>(advance_us), 1e-6 * advance,
                 1e3 * settings_.watchdog_timeout_s);
    } else if (!queue_.empty()) {
      // Within the watchdog's time, so the excess fits an int64 by far.
      const auto excess = static_cast<int64_t>(advance_us) - std::llround(settings_.period_s * 1e6);
      if (__builtin_add_overflow(trajectory_t0_us_, excess, &trajectory_t0_us_)) {
        trajectory_t0_us_ = std::numeric_limits<int64_t>::max();
      }
    }
  }
  const bool seed = first || gap;
  const double filter_dt = seed ? 0.0 : 1e-6 * advance;
  const double dt = seed ? settings_.period_s : filter_dt;
  status_.period_us = advance;
  if (seed && have_sample_) {
    pressure_p_.reset();
    pressure_n_.reset();
    inertia_.restart();
    dead_time_.restart();
    previous_acceleration_ = kNaN;
  }
  // The estimates run in every state, so they are settled when enabled.
  const double v_estimate = seed ? velocity_.reseed(s.position_m) : velocity_.update(s.position_m, filter_dt);
  const double v = std::isnan(s.velocity_m_s) ? v_estimate : s.velocity_m_s;
  const double pp = pressure_p_.update(s.pressure_p_pa, filter_dt);
  const double pn = pressure_n_.update(s.pressure_n_pa, filter_dt);
  if (config_.inertia.enabled && !seed) {
    // Every state: by the time the loop is enabled the estimate has what the rig did.
    apply_inertia_ratio(
        inertia_.update(model_.piston_force(s.pressure_p_pa, s.pressure_n_pa), s.position_m, v, filter_dt));
  }
  have_sample_ = true;
  last_utime_us_ = s.utime_us;
  last_receipt_us_ = now_us;
  last_position_m_ = s.position_m;

  if (state_ == LoopState::kRunning &&
      (s.position_m < settings_.soft_stroke_min_m || s.position_m > settings_.soft_stroke_max_m)) {
    fault(FaultCode::kBeyondSoftStroke);
    set_reason("position %.6f m beyond the soft stroke [%.6f, %.6f] m", s.position_m, settings_.soft_stroke_min_m,
               settings_.soft_stroke_max_m);
  }
  if (state_ != LoopState::kRunning) {
    clear_control_status();
    dead_time_.restart();  // the command history is the running loop's
    previous_acceleration_ = kNaN;
    answer(s, config_.safe_command_v);
    return;
  }

  SepticHermiteTrajectory::Sample r = SepticHermiteTrajectory::Sample::Zero();
  if (!queue_.empty()) {
    status_.trajectory_time_s = 1e-6 * elapsed_us(trajectory_t0_us_, s.utime_us);
    const int64_t underruns = queue_.underruns();
    r = queue_.evaluate(status_.trajectory_time_s);
    if (queue_.underruns() != underruns) {
      status_.counters.trajectory_underruns = queue_.underruns();
      if (queue_.stop_duration_s() > 0.0) {
        set_reason("trajectory %lld: the queue ran dry at t = %.6g s while moving; stopping at %.6f m over %.3g s",
                   static_cast<long long>(queue_.active_seq()), status_.trajectory_time_s, queue_.stop_position_m(),
                   queue_.stop_duration_s());
      } else {
        set_reason("trajectory %lld: the queue ran dry at t = %.6g s while moving; no stop within the limits, "
                   "holding %.6f m", static_cast<long long>(queue_.active_seq()), status_.trajectory_time_s,
                   queue_.stop_position_m());
      }
    }
    status_.trajectory_seq = queue_.active_seq();
    status_.trajectory_queue_depth = static_cast<int16_t>(queue_.depth());
    status_.trajectory_queued_s = std::max(0.0, queue_.end_time() - status_.trajectory_time_s);
  } else {
    status_.trajectory_time_s = kNaN;
    r(0) = hold_position_m_;
  }
  PneumaticControlModel::State x;
  x << s.position_m, v, pp, pn;
  const AffineTerms<3> terms = model_.evaluate(x);
  const ControlOutput out = law_->compute(terms, r.head<4>(), dt);

  for (int i = 0; i < 5; ++i) status_.reference[i] = r(i);
  for (int i = 0; i < 3; ++i) status_.error[i] = terms.output(i) - r(i);
  status_.error[3] = kNaN;
  const auto slopes = law_->surface_slopes();
  status_.c_hat = {slopes(0), slopes(1), kNaN};
  const Eigen::Vector2d gains = law_->adaptive_gains();
  status_.theta_hat = {gains(0), gains(1)};
  status_.sliding_surface = out.s;
  status_.sliding_surface_dot = out.s_dot;
  status_.f = terms.f;
  status_.g = out.g;
  status_.u_unsaturated_v = out.u_unsaturated;
  status_.disturbance_m_s2 =
      amsmc_ != nullptr ? amsmc_->disturbance_estimate() : std::numeric_limits<double>::quiet_NaN();

  if (config_.dead_time.enabled && out.status == ControlStatus::kOk) {
    // z: the jerk the rig made over the last step, the model's f taken out; w: the one this command makes.
    const double z = (terms.output(2) - previous_acceleration_) / dt - terms.f;
    apply_dead_time(dead_time_.update(z, out.g * out.u, dt));
    previous_acceleration_ = terms.output(2);
  }
  if (config_.backoff.enabled) {
    if (config_.dead_time.enabled) backoff_.on_dead_time(dead_time_.dead_time_s());
    if (out.status == ControlStatus::kOk && backoff_.update(out.saturated, out.u_unsaturated, dt)) {
      // From the next step on: the model's mass, so every loop around the position, is lowered.
      apply_inertia_ratio(estimated_inertia_ratio_);
      set_reason("saturating oscillation (a leaky count of %.0f rail-to-rail reversals, time constant %.2f s): the "
                 "model's mass is bounded to %.2f of model.mass_kg (detection %ld)",
                 config_.backoff.reversals, config_.backoff.memory_s, backoff_.factor(), backoff_.detections());
    }
  }
  if (out.status != ControlStatus::kOk) {
    fault(FaultCode::kControlInvalid);
    set_reason("control invalid at seq %lld: %s (f = %.6g, g = %.6g)", static_cast<long long>(s.seq),
               out.status == ControlStatus::kDegenerateGain ? "degenerate g" : "non-finite command", terms.f, out.g);
    answer(s, config_.safe_command_v);
    return;
  }
  answer(s, out.u);
}

bool ControlLoop::latch_stop(const Request& r) noexcept {
  uint32_t stop = 0;
  if (r.action == static_cast<int8_t>(RequestAction::kEstop)) {
    latched_estop_seq_.store(r.seq, std::memory_order_relaxed);
    stop = kStopEstop;
  } else if (r.action == static_cast<int8_t>(RequestAction::kDisable)) {
    latched_disable_seq_.store(r.seq, std::memory_order_relaxed);
    stop = kStopDisable;
  }
  if (stop != 0) latched_stops_.fetch_or(stop, std::memory_order_release);
  return stop != 0;
}

bool ControlLoop::latch_request(const Request& r) noexcept {
  const bool stop = latch_stop(r);
  // Counted after the latch: a step that sees this count also sees the stop (honour_stops).
  requests_received_.fetch_add(1, std::memory_order_release);
  return stop;
}

void ControlLoop::honour_stops() {
  status_.counters.requests_received = requests_received_.load(std::memory_order_acquire);
  const uint32_t stops = latched_stops_.exchange(0, std::memory_order_acq_rel);
  if (stops == 0) return;
  // An e-stop still unanswered stays the one a refusal names, whatever disable follows it.
  const bool estop_unanswered = stop_unanswered_ && stop_is_estop_;
  stop_unanswered_ = true;
  if ((stops & kStopEstop) != 0) {
    stop_is_estop_ = true;
    stop_seq_ = latched_estop_seq_.load(std::memory_order_relaxed);
    fault(FaultCode::kEstop);
    set_reason("e-stop requested (request seq %lld)", static_cast<long long>(stop_seq_));
  } else {
    if (!estop_unanswered) {
      stop_is_estop_ = false;
      stop_seq_ = latched_disable_seq_.load(std::memory_order_relaxed);
    }
    if (state_ == LoopState::kRunning) {
      state_ = LoopState::kIdle;
      stop_trajectory();
    }
  }
  status_.state = state_;
  command_.state = state_;
  if (state_ != LoopState::kRunning) command_.u_v = config_.safe_command_v;
}

void ControlLoop::on_request(const Request& request) {
  const bool stop = latch_request(request);
  honour_stops();
  if (!stop) apply_request(request);
}

void ControlLoop::on_queued_request(const Request& request) {
  // A stop handed over here is latched now: it is never applied in queue order.
  const bool stop = latch_stop(request);
  honour_stops();
  if (!stop) apply_request(request);
}

void ControlLoop::apply_request(const Request& request) {
  switch (static_cast<RequestAction>(request.action)) {
    case RequestAction::kEnable:
      if (state_ == LoopState::kFault) {
        set_reason("enable refused: in FAULT (%s); reset first", to_string(status_.fault_code));
      } else if (stop_unanswered_) {
        set_reason("enable refused: %s (request seq %lld) came after the last answered sample and holds until the next",
                   stop_is_estop_ ? "an e-stop" : "a disable", static_cast<long long>(stop_seq_));
      } else if (!have_sample_) {
        set_reason("enable refused: no valid sensor sample yet");
      } else if (state_ == LoopState::kIdle) {
        state_ = LoopState::kRunning;
        law_->reset();
        stop_trajectory();
        hold_position_m_ = last_position_m_;
        status_.trajectory_seq = -1;
      }
      break;
    case RequestAction::kReset:
      if (state_ == LoopState::kFault) {
        if (stop_unanswered_) {
          set_reason("reset refused: %s (request seq %lld) came after the last answered sample and holds until the next",
                     stop_is_estop_ ? "an e-stop" : "a disable", static_cast<long long>(stop_seq_));
        } else {
          state_ = LoopState::kIdle;
          status_.fault_code = FaultCode::kNone;
        }
      }
      break;
    default:
      set_reason("request seq %lld refused: unknown action %d", static_cast<long long>(request.seq), request.action);
      break;
  }
  status_.state = state_;
  command_.state = state_;
  if (state_ != LoopState::kRunning) command_.u_v = config_.safe_command_v;
}

bool ControlLoop::on_trajectory(const TrajectoryRequest& t) {
  auto refuse = [&](const char* why) {
    ++status_.counters.rejected_trajectories;
    set_reason("trajectory %lld refused: %s", static_cast<long long>(t.seq), why);
  };
  char why[160];
  if (state_ != LoopState::kRunning) {
    if (state_ == LoopState::kIdle) {
      refuse("controller is IDLE; enable first");
    } else {
      std::snprintf(why, sizeof why, "controller is in FAULT (%s, code %d); reset first",
                    to_string(status_.fault_code), static_cast<int>(status_.fault_code));
      refuse(why);
    }
    return false;
  }
  if (t.num_knots < 1 || t.num_knots > SepticHermiteTrajectory::kMaxKnots) {
    std::snprintf(why, sizeof why, "num_knots = %d is outside [1, %d]", t.num_knots, SepticHermiteTrajectory::kMaxKnots);
    refuse(why);
    return false;
  }
  QueueCheck check;
  if (t.mode == TrajectoryMode::kAppend) {
    check = queue_.append(t.knots.data(), t.num_knots, t.seq);
  } else if (t.mode == TrajectoryMode::kReplace) {
    check = queue_.replace(t.knots.data(), t.num_knots, t.seq, last_position_m_);
  } else {
    std::snprintf(why, sizeof why, "unknown mode %d (0 replace, 1 append)", static_cast<int>(t.mode));
    refuse(why);
    return false;
  }
  if (!check.ok()) {
    check.describe(why, sizeof why);
    refuse(why);
    return false;
  }
  if (t.mode == TrajectoryMode::kReplace) {
    trajectory_t0_us_ = t.start_utime_us > 0 ? t.start_utime_us : last_utime_us_;
    status_.trajectory_seq = t.seq;
  }
  status_.trajectory_tail_seq = queue_.tail_seq();
  status_.trajectory_queue_depth = static_cast<int16_t>(queue_.depth());
  return true;
}

TrajectoryLimits trajectory_limits(const LoopSettings& settings) {
  TrajectoryLimits limits;
  limits.position_min_m = settings.soft_stroke_min_m;
  limits.position_max_m = settings.soft_stroke_max_m;
  limits.velocity_max_m_s = settings.velocity_max_m_s;
  limits.acceleration_max_m_s2 = settings.acceleration_max_m_s2;
  limits.start_tolerance_m = settings.start_tolerance_m;
  return limits;
}

}  // namespace amsmc
