#include "amsmc/core/trajectory_queue.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace amsmc {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// The degree-7 smoothstep's largest slope, 35/16: a velocity ramp-down from v0 over T
// has its peak deceleration 35/16 |v0| / T.
constexpr double kSmoothstep7PeakSlope = 35.0 / 16.0;

bool at_rest(const TrajectoryKnot& k) { return k.v_m_s == 0.0 && k.a_m_s2 == 0.0 && k.j_m_s3 == 0.0; }

}  // namespace

void QueueCheck::describe(char* buf, std::size_t size) const {
  static const char* const kDerivative[] = {"position", "velocity", "acceleration", "jerk"};
  static const char* const kUnit[] = {"m", "m/s", "m/s^2", "m/s^3"};
  switch (error) {
    case QueueError::kNone: std::snprintf(buf, size, "ok"); break;
    case QueueError::kKnots: knots.describe(buf, size); break;
    case QueueError::kFull:
      std::snprintf(buf, size, "the trajectory queue is full (%.0f segments); append when one has played", value);
      break;
    case QueueError::kNothingToFollow:
      std::snprintf(buf, size, "append with no segment to follow (none queued, or the queue ran dry and stopped); "
                               "send a replacing trajectory");
      break;
    case QueueError::kDiscontinuous: {
      const int d = std::clamp(derivative, 0, 3);
      std::snprintf(buf, size,
                    "first knot does not continue the queued segment's final knot: %s differs by %.9g %s, more than "
                    "the tolerance %.9g %s",
                    kDerivative[d], value, kUnit[d], limit, kUnit[d]);
      break;
    }
  }
}

TrajectoryQueue::TrajectoryQueue(const TrajectoryLimits& limits, const Continuity& continuity)
    : limits_(limits), continuity_(continuity), slots_(new Slot[kSlots]) {}

int64_t TrajectoryQueue::active_seq() const { return count_ == 0 ? -1 : slots_[head_].seq; }

int64_t TrajectoryQueue::tail_seq() const { return count_ == 0 ? -1 : tail().seq; }

double TrajectoryQueue::end_time() const {
  if (count_ == 0) return kNaN;
  const Slot& last = tail();
  return last.offset_s + last.trajectory.end_time();
}

void TrajectoryQueue::clear() {
  count_ = 0;
  stopping_ = false;
}

QueueCheck TrajectoryQueue::replace(const TrajectoryKnot* knots, int count, int64_t seq, double start_position_m) {
  QueueCheck check;
  // The spare slot: the one after the queue (kSlots = kCapacity + 1, so there is always one).
  Slot& spare = slots_[slot(count_)];
  check.knots = spare.trajectory.assign(knots, count);
  if (check.knots.ok()) check.knots = spare.trajectory.check_limits(limits_, start_position_m);
  if (!check.knots.ok()) {
    check.error = QueueError::kKnots;
    return check;
  }
  spare.offset_s = 0.0;
  spare.seq = seq;
  head_ = slot(count_);
  count_ = 1;
  stopping_ = false;
  return check;
}

QueueCheck TrajectoryQueue::append(const TrajectoryKnot* knots, int count, int64_t seq) {
  QueueCheck check;
  if (count_ == 0 || stopping_) {
    check.error = QueueError::kNothingToFollow;
    return check;
  }
  if (count_ == kCapacity) {
    check.error = QueueError::kFull;
    check.value = kCapacity;
    return check;
  }
  check.knots = check_knot_structure(knots, count);
  if (!check.knots.ok()) {
    check.error = QueueError::kKnots;
    return check;
  }
  const Slot& last = tail();
  const TrajectoryKnot& end = last.trajectory.knot(last.trajectory.size() - 1);
  const double differences[4] = {std::abs(knots[0].y_m - end.y_m), std::abs(knots[0].v_m_s - end.v_m_s),
                                 std::abs(knots[0].a_m_s2 - end.a_m_s2), std::abs(knots[0].j_m_s3 - end.j_m_s3)};
  const double tolerances[4] = {continuity_.position_m, continuity_.velocity_m_s, continuity_.acceleration_m_s2,
                                continuity_.jerk_m_s3};
  for (int d = 0; d < 4; ++d) {
    if (!(differences[d] <= tolerances[d])) {
      check.error = QueueError::kDiscontinuous;
      check.derivative = d;
      check.value = differences[d];
      check.limit = tolerances[d];
      return check;
    }
  }
  Slot& spare = slots_[slot(count_)];
  check.knots = spare.trajectory.assign(knots, count);
  if (check.knots.ok()) check.knots = spare.trajectory.check_limits(limits_);
  if (!check.knots.ok()) {
    check.error = QueueError::kKnots;
    return check;
  }
  spare.offset_s = last.offset_s + last.trajectory.end_time() - knots[0].t_s;
  spare.seq = seq;
  ++count_;
  return check;
}

void TrajectoryQueue::start_stop(const TrajectoryKnot& k, double t_end, int64_t seq) {
  ++underruns_;
  stopping_ = true;
  stop_duration_s_ = 0.0;
  stop_position_m_ = k.y_m;
  Slot& stop = slots_[slot(count_)];
  const double deceleration = 0.5 * limits_.acceleration_max_m_s2;
  double duration = kMinStop_s;
  if (std::isfinite(deceleration) && deceleration > 0.0) {
    duration = std::max(duration, kSmoothstep7PeakSlope * std::abs(k.v_m_s) / deceleration);
  }
  for (int attempt = 0; attempt < kStopTries; ++attempt, duration *= 2.0) {
    TrajectoryKnot knots[2];
    knots[0] = k;
    knots[0].t_s = 0.0;
    knots[1].t_s = duration;
    knots[1].y_m = k.y_m + 0.5 * k.v_m_s * duration;
    if (!stop.trajectory.assign(knots, 2).ok()) break;
    const KnotCheck check = stop.trajectory.check_limits(limits_);
    // A longer stop only goes further: beyond the stroke (or not finite), hold instead.
    if (check.error == KnotError::kPositionOutOfStroke || check.error == KnotError::kInterpolantNonFinite) break;
    if (!check.ok()) continue;
    stop.offset_s = t_end;
    stop.seq = seq;
    stop_duration_s_ = duration;
    stop_position_m_ = knots[1].y_m;
    ++count_;
    return;
  }
  // No stop passes the limits: hold the final knot's position (the segment does past its end).
}

TrajectoryQueue::Sample TrajectoryQueue::evaluate(double t) {
  if (count_ == 0) {
    Sample out = Sample::Zero();
    out(0) = kNaN;
    return out;
  }
  for (;;) {
    const Slot& head = slots_[head_];
    const double head_end = head.offset_s + head.trajectory.end_time();
    if (!(t >= head_end)) break;
    if (count_ == 1) {
      const TrajectoryKnot& k = head.trajectory.knot(head.trajectory.size() - 1);
      // A one-knot segment is a hold (its derivatives are not played); at rest the hold is exact.
      if (stopping_ || head.trajectory.size() == 1 || at_rest(k) || !(t > head_end)) break;
      start_stop(k, head_end, head.seq);
      if (count_ == 1) break;  // the plain hold
    }
    head_ = slot(1);
    --count_;
  }
  const Slot& head = slots_[head_];
  return head.trajectory.evaluate(t - head.offset_s);
}

}  // namespace amsmc
