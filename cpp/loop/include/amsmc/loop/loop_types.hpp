#pragma once
// Plain structs the loop consumes and produces. The LCM bridge translates
// them to and from the lcmtypes; the loop never sees LCM.

#include <array>
#include <cstdint>
#include <limits>

#include "amsmc/base/sensor_sample.hpp"
#include "amsmc/core/septic_hermite_trajectory.hpp"

namespace amsmc {

enum class RequestAction : int8_t { kEnable = 1, kDisable = 2, kEstop = 3, kReset = 4 };

struct Request {
  int64_t utime_us = 0;
  int64_t seq = 0;
  int8_t action = 0;  ///< a RequestAction; anything else is refused
};

/// trajectory_t.mode: what a trajectory does to the queue (TrajectoryQueue).
enum class TrajectoryMode : int8_t { kReplace = 0, kAppend = 1 };

struct TrajectoryRequest {
  int64_t utime_us = 0;
  int64_t seq = 0;
  int64_t start_utime_us = 0;  ///< sensor time of t = 0 (replace only); 0 = on receipt
  TrajectoryMode mode = TrajectoryMode::kReplace;  ///< any other value is refused
  int32_t num_knots = 0;
  std::array<TrajectoryKnot, SepticHermiteTrajectory::kMaxKnots> knots{};
};

enum class LoopState : int8_t { kIdle = 0, kRunning = 1, kFault = 2 };

/// Why the controller is in FAULT (status_t.fault_code).
enum class FaultCode : int16_t {
  kNone = 0,
  kSensorTimeout = 1,     ///< no valid sample within loop.watchdog_timeout_s
  kSensorInvalid = 2,     ///< a non-finite or out-of-range sample while RUNNING
  kBeyondSoftStroke = 3,  ///< measured position outside limits.soft_stroke_m
  kControlInvalid = 4,    ///< degenerate g or a non-finite command
  kOverrunStreak = 5,     ///< loop.overrun_fault_streak missed deadlines in a row
  kEstop = 6,             ///< e-stop requested
  kForeignController = 7, ///< another controller instance publishes on this controller's channels
  kSampleClockJump = 8,   ///< a sample's utime advanced beyond loop.watchdog_timeout_s in one step while RUNNING
};

const char* to_string(LoopState state);
const char* to_string(FaultCode code);

struct LoopCounters {
  int64_t missed_deadlines = 0;
  int64_t stale_samples = 0;
  int64_t rejected_samples = 0;
  int64_t decode_failures = 0;
  int64_t sequence_gaps = 0;
  int64_t watchdog_trips = 0;
  int64_t rejected_trajectories = 0;
  int64_t foreign_messages = 0;  ///< command_t or status_t of another instance on our channels
  int64_t requests_received = 0; ///< request_t received, every action (stops included)
  int64_t dropped_requests = 0;  ///< ordinary requests dropped, the oldest first, by a full queue (never a stop)
  int64_t time_gaps = 0;         ///< samples after a gap in time (filters re-seeded, see ControlLoop)
  int64_t config_changes = 0;    ///< live configuration changes the loop has taken
  int64_t refused_config_changes = 0;  ///< live configuration changes refused before they reached it
  int64_t trajectory_underruns = 0;    ///< the trajectory queue ran dry mid-move (TrajectoryQueue)
};

struct Command {
  int64_t utime_us = 0;
  int64_t seq = 0;
  int64_t instance_id = 0;  ///< the sending controller's instance id
  int64_t sensor_seq = -1;
  int64_t sensor_utime_us = 0;
  double u_v = 0.0;
  LoopState state = LoopState::kIdle;
};

/// Everything status_t carries, as plain data (fixed-size: no allocation).
struct StatusReport {
  int64_t utime_us = 0;
  int64_t seq = 0;
  int64_t instance_id = 0;
  int64_t sensor_seq = -1;
  int64_t trajectory_seq = -1;
  LoopState state = LoopState::kIdle;
  const char* law = "";
  int8_t order = 3;
  std::array<double, 5> reference{};
  /// s: the time on the active trajectory this step evaluated, sample time less
  /// the trajectory's origin (negative before an absolute start; a gap in sample
  /// time pauses it, see ControlLoop::step); NaN with no trajectory active
  double trajectory_time_s = std::numeric_limits<double>::quiet_NaN();
  int16_t trajectory_queue_depth = 0;  ///< segments queued, the playing one included
  int64_t trajectory_tail_seq = -1;    ///< seq of the last segment accepted (-1: none)
  double trajectory_queued_s = 0.0;    ///< s of trajectory left queued after this step's time
  std::array<double, 4> error{};
  double sliding_surface = 0.0;
  double sliding_surface_dot = 0.0;
  std::array<double, 3> c_hat{};
  std::array<double, 2> theta_hat{};
  double f = 0.0;
  double g = 0.0;
  double inertia_ratio = 1.0;
  double dead_time_s = 0.0;
  double disturbance_m_s2 = 0.0;
  double u_v = 0.0;
  double u_unsaturated_v = 0.0;
  double compute_time_us = 0.0;
  double period_us = 0.0;
  double latency_us = 0.0;
  LoopCounters counters;
  int64_t foreign_instance_id = 0;  ///< of the last foreign message, 0 = none or undecodable
  int8_t rt_memory_locked = 0;
  int16_t rt_priority = 0;
  int16_t rt_cpu = -1;
  int64_t status_drops = 0;
  FaultCode fault_code = FaultCode::kNone;
  std::array<char, 192> reason{};  ///< last fault or rejection, NUL-terminated
  std::array<char, 65> config_sha256{};  ///< of the effective configuration in force, NUL-terminated hex
};

}  // namespace amsmc
