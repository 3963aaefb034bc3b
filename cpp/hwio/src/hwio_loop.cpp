#include "amsmc/hwio/hwio_loop.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace amsmc {

HwioLoop::HwioLoop(const HwioConfig& config, IoBackend& backend)
    : config_(config), backend_(backend), last_written_v_(config.valve.to_value(config.valve.to_count(config.safe_voltage_v))) {}

bool HwioLoop::write(double u_v) {
  if (!backend_.write_valve(u_v)) {
    ++counters_.write_errors;
    state_changed_ = true;
    return false;
  }
  last_written_v_ = config_.valve.to_value(config_.valve.to_count(u_v));
  return true;
}

bool HwioLoop::on_tick(int64_t now_us, int64_t missed, SensorSample& out) {
  counters_.missed_periods += missed;
  if (!backend_.connected()) {
    if (now_us < next_connect_us_) return false;
    next_connect_us_ = now_us + static_cast<int64_t>(config_.reconnect_interval_s * 1e6);
    if (!backend_.connect()) {
      ++counters_.connect_failures;
      return false;
    }
    if (ever_connected_) ++counters_.reconnects;
    ever_connected_ = true;
    state_changed_ = true;
    // Whatever the module holds now, the valve starts from the safe voltage.
    if (!write(config_.safe_voltage_v)) return false;
    periods_without_command_ = 0;
  }
  RigInputs in;
  if (!backend_.read_inputs(in)) {
    ++counters_.read_errors;
    state_changed_ = true;
    return false;
  }
  if (++periods_without_command_ >= config_.command_timeout_periods && !watchdog_active_) trip_watchdog();
  out.seq = ++seq_;
  out.utime_us = config_.clock == SampleClock::Lockstep
                     ? kLockstepEpochUs + std::llround(1e6 * config_.period_s * static_cast<double>(seq_ - 1))
                     : now_us;
  out.position_m = in.position_m;
  out.velocity_m_s = std::numeric_limits<double>::quiet_NaN();  // no velocity channel on this rig
  out.pressure_p_pa = in.pressure_p_pa;
  out.pressure_n_pa = in.pressure_n_pa;
  ++counters_.samples;
  return true;
}

void HwioLoop::trip_watchdog() {
  watchdog_active_ = true;
  ++counters_.watchdog_trips;
  state_changed_ = true;
  write(config_.safe_voltage_v);
  // The latched source is gone: the next command's source is latched.
  latched_ = false;
  latched_source_ = 0;
  foreign_fault_ = false;
}

bool HwioLoop::awaits_answer() const {
  return config_.clock == SampleClock::Lockstep && backend_.connected() && latched_ && !watchdog_active_ &&
         !foreign_fault_ && seq_ > 0 && answered_seq_ < seq_;
}

void HwioLoop::on_answer_timeout() {
  if (!watchdog_active_) trip_watchdog();
}

void HwioLoop::on_command(double u_v, int64_t source_id, int64_t sensor_seq) {
  if (!latched_) {
    latched_ = true;
    latched_source_ = source_id;
    state_changed_ = true;
  }
  if (source_id != latched_source_) {
    ++counters_.foreign_commands;
    foreign_source_ = source_id;
    if (!foreign_fault_) {
      foreign_fault_ = true;
      state_changed_ = true;
      write(config_.safe_voltage_v);
    }
    return;
  }
  periods_without_command_ = 0;  // the latched source is alive
  if (foreign_fault_) return;    // held at the safe voltage until it is gone
  if (!std::isfinite(u_v)) {  // never write garbage to a valve
    u_v = config_.safe_voltage_v;
    ++counters_.invalid_commands;
  }
  if (watchdog_active_) {
    watchdog_active_ = false;
    state_changed_ = true;
  }
  if (write(u_v)) {
    ++counters_.commands_written;
    // An answer to a sample not yet published (a corrupt or hostile sensor_seq) answers nothing.
    if (sensor_seq <= seq_) answered_seq_ = std::max(answered_seq_, sensor_seq);
  }
}

void HwioLoop::shutdown() { write(config_.safe_voltage_v); }

bool HwioLoop::take_state_change() {
  const bool changed = state_changed_;
  state_changed_ = false;
  return changed;
}

}  // namespace amsmc
