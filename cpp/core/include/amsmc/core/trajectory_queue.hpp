#pragma once
// A queue of trajectory segments that play one after another on one time axis,
// the programme's, so that a trajectory of any length can be sent in pieces of
// at most SepticHermiteTrajectory::kMaxKnots knots.
//
//  - replace(): the queue becomes this one segment; its first knot is checked
//    against the measured position (start tolerance), like a single trajectory.
//    Programme time t = 0 is the caller's choice (the loop: receipt or the
//    message's start time), and the segment's own knot times are programme times.
//  - append(): the segment follows the queue's last one. Its first knot must
//    continue the last one's final knot, in position, velocity, acceleration and
//    jerk, within `Continuity`; its knot times are shifted so that its first knot
//    falls on the last one's final time (only differences between its knot
//    times count). Nothing is checked against the measured position: the knot it
//    continues was.
//  - evaluate(t): the reference at programme time t. A segment whose final time
//    t has passed is dropped when another follows it.
//
// Running dry. When t passes the final knot of the last segment and that knot is
// not at rest (any of v, a, j nonzero), the programme meant to go on: the queue
// ran dry mid-move (an underrun, counted). Holding the final position then would
// step the reference's velocity to zero, which the law answers with the largest
// braking its gains allow. Instead the queue appends a stop: the degree-7
// Hermite from the final knot's state to rest at y1 = y0 + v0 T / 2, the
// distance a smooth velocity ramp-down over T covers. T is chosen so that the
// ramp-down's peak deceleration 2.1875 |v0| / T (the degree-7 smoothstep's
// largest slope, 35/16) is half the acceleration limit, at least kMinStop_s, and
// doubled until the stop passes the same limits as any segment (stroke,
// velocity, acceleration); if none of kStopTries lengths passes, for instance
// because the stroke ends first, the reference holds the final knot's position
// (the plain hold). The stop's final knot is at rest, so after it the position
// is held and no second underrun is counted. A segment appended while the stop
// plays is refused (nothing to continue: the programme's end is gone); replace()
// starts anew.
//
// Storage is fixed: kCapacity segments, one more for checking a segment before
// it is taken (the old queue stands if it is refused), allocated once at
// construction; nothing allocates afterwards.

#include <cstdint>
#include <memory>

#include "amsmc/core/septic_hermite_trajectory.hpp"

namespace amsmc {

/// How far an appended segment's first knot may be from the final knot it continues.
struct Continuity {
  double position_m = 1e-6;
  double velocity_m_s = 1e-5;
  double acceleration_m_s2 = 1e-3;
  double jerk_m_s3 = 1e-1;
};

enum class QueueError : int {
  kNone = 0,
  kKnots,           ///< the segment's own knots or limits (QueueCheck::knots says which)
  kFull,            ///< kCapacity segments already queued
  kNothingToFollow, ///< append with no segment, or while the stop after an underrun plays
  kDiscontinuous,   ///< the first knot does not continue the last segment's final knot
};

struct QueueCheck {
  QueueError error = QueueError::kNone;
  KnotCheck knots;        ///< for kKnots
  int derivative = -1;    ///< for kDiscontinuous: 0 position, 1 velocity, 2 acceleration, 3 jerk
  double value = 0.0;     ///< for kDiscontinuous: |difference|; for kFull: the capacity
  double limit = 0.0;     ///< for kDiscontinuous: the tolerance
  [[nodiscard]] bool ok() const { return error == QueueError::kNone; }
  /// The message, written into buf (NUL-terminated, truncated to size): no allocation.
  void describe(char* buf, std::size_t size) const;
};

class TrajectoryQueue {
 public:
  static constexpr int kCapacity = 8;     ///< segments queued, the playing one included
  static constexpr double kMinStop_s = 0.1;
  static constexpr int kStopTries = 6;
  using Sample = SepticHermiteTrajectory::Sample;

  explicit TrajectoryQueue(const TrajectoryLimits& limits = {}, const Continuity& continuity = {});

  /// The queue becomes this one segment, if it passes the limits (`start_position_m`
  /// against its first knot, NaN to skip); otherwise the queue stands as it was.
  QueueCheck replace(const TrajectoryKnot* knots, int count, int64_t seq, double start_position_m);
  /// The segment is queued after the last one, if it continues it and passes the limits.
  QueueCheck append(const TrajectoryKnot* knots, int count, int64_t seq);
  /// The reference at programme time t (s); t should not decrease between calls.
  Sample evaluate(double t);
  void clear();

  [[nodiscard]] bool empty() const { return count_ == 0; }
  /// Segments queued, the playing one included (the stop after an underrun counts).
  [[nodiscard]] int depth() const { return count_; }
  /// seq of the playing segment (the stop keeps the seq of the segment it follows); -1 if empty.
  [[nodiscard]] int64_t active_seq() const;
  /// seq of the last segment accepted; -1 if empty.
  [[nodiscard]] int64_t tail_seq() const;
  /// Programme time (s) of the last segment's final knot; NaN if empty.
  [[nodiscard]] double end_time() const;
  [[nodiscard]] int64_t underruns() const { return underruns_; }
  /// True while the stop after an underrun plays or holds.
  [[nodiscard]] bool stopping() const { return stopping_; }
  /// The stop of the last underrun: its length (s, 0 for a plain hold) and rest position (m).
  [[nodiscard]] double stop_duration_s() const { return stop_duration_s_; }
  [[nodiscard]] double stop_position_m() const { return stop_position_m_; }
  [[nodiscard]] const TrajectoryLimits& limits() const { return limits_; }

 private:
  struct Slot {
    SepticHermiteTrajectory trajectory;
    double offset_s = 0.0;  // programme time = knot time + offset
    int64_t seq = -1;
  };
  static constexpr int kSlots = kCapacity + 1;

  [[nodiscard]] int slot(int position) const { return (head_ + position) % kSlots; }
  [[nodiscard]] Slot& tail() { return slots_[slot(count_ - 1)]; }
  [[nodiscard]] const Slot& tail() const { return slots_[slot(count_ - 1)]; }
  /// Queues the stop after the final knot `k` (programme time t_end) of the last segment.
  void start_stop(const TrajectoryKnot& k, double t_end, int64_t seq);

  TrajectoryLimits limits_;
  Continuity continuity_;
  std::unique_ptr<Slot[]> slots_;
  int head_ = 0;
  int count_ = 0;
  bool stopping_ = false;
  int64_t underruns_ = 0;
  double stop_duration_s_ = 0.0;
  double stop_position_m_ = 0.0;
};

}  // namespace amsmc
