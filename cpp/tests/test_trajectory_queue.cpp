// TrajectoryQueue: segments that play one after another on the programme's time
// axis, continuity refusals by name, a full queue, and the smooth stop after an
// underrun. The reference for a queued programme is the same knots played as one
// SepticHermiteTrajectory piece by piece: the queue must not change a value.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "amsmc/core/trajectory_queue.hpp"

namespace amsmc {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Knots of y = A sin(w t) (exact derivatives), n knots h apart from t0.
std::vector<TrajectoryKnot> sine_knots(int n, double h, double t0 = 0.0, double amplitude = 0.05, double hz = 0.5) {
  const double w = 2.0 * kPi * hz;
  std::vector<TrajectoryKnot> k;
  for (int i = 0; i < n; ++i) {
    const double t = t0 + h * i;
    k.push_back({t, amplitude * std::sin(w * t), amplitude * w * std::cos(w * t),
                 -amplitude * w * w * std::sin(w * t), -amplitude * w * w * w * std::cos(w * t)});
  }
  return k;
}

TrajectoryLimits wide_limits() {
  TrajectoryLimits limits;
  limits.position_min_m = -0.2;
  limits.position_max_m = 0.2;
  limits.velocity_max_m_s = 1.0;
  limits.acceleration_max_m_s2 = 20.0;
  limits.start_tolerance_m = 0.005;
  return limits;
}

std::string text(const QueueCheck& c) {
  char buf[256];
  c.describe(buf, sizeof buf);
  return buf;
}

// 1000 knots of a sine cut into pieces of at most 256 that share their boundary knot.
std::vector<std::vector<TrajectoryKnot>> pieces_of(const std::vector<TrajectoryKnot>& all, int size) {
  std::vector<std::vector<TrajectoryKnot>> pieces;
  for (std::size_t first = 0; first + 1 < all.size(); first += size - 1) {
    const std::size_t last = std::min(all.size() - 1, first + size - 1);
    pieces.emplace_back(all.begin() + static_cast<long>(first), all.begin() + static_cast<long>(last) + 1);
  }
  return pieces;
}

TEST(TrajectoryQueue, AppendedSegmentsPlayAsTheWholeProgrammeWouldBitForBit) {
  const auto all = sine_knots(1000, 0.02);
  const auto pieces = pieces_of(all, 256);
  ASSERT_EQ(pieces.size(), 4u);
  TrajectoryQueue queue(wide_limits());
  ASSERT_TRUE(queue.replace(pieces[0].data(), static_cast<int>(pieces[0].size()), 10, 0.0).ok());
  for (std::size_t p = 1; p < pieces.size(); ++p) {
    const QueueCheck c = queue.append(pieces[p].data(), static_cast<int>(pieces[p].size()), 10 + p);
    ASSERT_TRUE(c.ok()) << text(c);
  }
  EXPECT_EQ(queue.depth(), 4);
  EXPECT_EQ(queue.tail_seq(), 13);
  EXPECT_DOUBLE_EQ(queue.end_time(), all.back().t_s);
  // The reference: each piece as its own trajectory, on its own times (the knots keep the
  // programme's times, so the queue's offset is exactly zero and nothing may differ).
  std::vector<SepticHermiteTrajectory> reference(pieces.size());
  for (std::size_t p = 0; p < pieces.size(); ++p) reference[p].assign(pieces[p].data(), static_cast<int>(pieces[p].size()));
  std::size_t piece = 0;
  for (double t = 0.0; t <= all.back().t_s; t += 0.001) {
    while (piece + 1 < pieces.size() && t >= reference[piece].end_time()) ++piece;
    const auto got = queue.evaluate(t);
    const auto want = reference[piece].evaluate(t);
    ASSERT_EQ(got, want) << "t = " << t;
    ASSERT_EQ(queue.active_seq(), static_cast<int64_t>(10 + piece)) << "t = " << t;
    ASSERT_EQ(queue.depth(), static_cast<int>(pieces.size() - piece)) << "t = " << t;
  }
  EXPECT_EQ(queue.underruns(), 0);
}

TEST(TrajectoryQueue, AnAppendedSegmentsOwnTimesAreShiftedToFollowTheLastOne) {
  const auto all = sine_knots(400, 0.01);
  auto pieces = pieces_of(all, 256);
  ASSERT_EQ(pieces.size(), 2u);
  const double shift = pieces[1].front().t_s - 3.0;  // the second piece's times start at 3 s
  for (auto& k : pieces[1]) k.t_s -= shift;
  TrajectoryQueue queue(wide_limits());
  ASSERT_TRUE(queue.replace(pieces[0].data(), 256, 1, 0.0).ok());
  ASSERT_TRUE(queue.append(pieces[1].data(), static_cast<int>(pieces[1].size()), 2).ok());
  // The interpolant of a knot list depends only on time differences, so the shifted piece
  // gives the unshifted one's values up to rounding: the shifted knot times and t - offset
  // are off by a few ulp of 4 s, which changes each h = 10 ms in its 14th digit, and the
  // 4x4 solve and the powers of h lose more digits on each derivative. The bounds are the
  // ones the interpolation itself meets at its knots (test_trajectory.cpp).
  const auto unshifted = pieces_of(all, 256)[1];
  SepticHermiteTrajectory second;
  second.assign(unshifted.data(), static_cast<int>(unshifted.size()));
  for (double t = 2.56; t <= all.back().t_s; t += 0.0037) {
    const auto got = queue.evaluate(t);
    const auto want = second.evaluate(t);
    const double bounds[4] = {1e-12, 1e-10, 1e-8, 1e-6};
    for (int d = 0; d < 4; ++d) EXPECT_NEAR(got(d), want(d), bounds[d]) << t << " " << d;
  }
}

TEST(TrajectoryQueue, ADiscontinuousAppendIsRefusedNamingTheDerivativeAndTheQueueStands) {
  const auto all = sine_knots(300, 0.01);
  const auto pieces = pieces_of(all, 256);
  TrajectoryQueue queue(wide_limits());
  ASSERT_TRUE(queue.replace(pieces[0].data(), 256, 1, 0.0).ok());
  const char* names[] = {"position", "velocity", "acceleration", "jerk"};
  const double steps[] = {2e-6, 2e-5, 2e-3, 0.2};  // twice each default tolerance
  for (int d = 0; d < 4; ++d) {
    auto bad = pieces[1];
    double* field[] = {&bad[0].y_m, &bad[0].v_m_s, &bad[0].a_m_s2, &bad[0].j_m_s3};
    *field[d] += steps[d];
    const QueueCheck c = queue.append(bad.data(), static_cast<int>(bad.size()), 2);
    EXPECT_EQ(c.error, QueueError::kDiscontinuous);
    EXPECT_EQ(c.derivative, d);
    EXPECT_NE(text(c).find(names[d]), std::string::npos) << text(c);
    EXPECT_EQ(queue.depth(), 1);
  }
  // Half the tolerance is continuous.
  auto close = pieces[1];
  close[0].y_m += 5e-7;
  EXPECT_TRUE(queue.append(close.data(), static_cast<int>(close.size()), 2).ok());
}

TEST(TrajectoryQueue, IsFullAtItsCapacityAndAppendNeedsSomethingToFollow) {
  TrajectoryQueue queue(wide_limits());
  TrajectoryKnot rest[2] = {{0.0, 0.01, 0, 0, 0}, {0.5, 0.01, 0, 0, 0}};
  const QueueCheck none = queue.append(rest, 2, 1);
  EXPECT_EQ(none.error, QueueError::kNothingToFollow) << text(none);
  ASSERT_TRUE(queue.replace(rest, 2, 1, 0.01).ok());
  for (int i = 1; i < TrajectoryQueue::kCapacity; ++i) ASSERT_TRUE(queue.append(rest, 2, 1 + i).ok()) << i;
  const QueueCheck full = queue.append(rest, 2, 99);
  EXPECT_EQ(full.error, QueueError::kFull);
  EXPECT_NE(text(full).find("full (8 segments)"), std::string::npos) << text(full);
  // Once the first has played, there is room again.
  queue.evaluate(0.6);
  EXPECT_EQ(queue.depth(), TrajectoryQueue::kCapacity - 1);
  EXPECT_TRUE(queue.append(rest, 2, 99).ok());
  EXPECT_DOUBLE_EQ(queue.end_time(), 0.5 * (TrajectoryQueue::kCapacity + 1));
}

TEST(TrajectoryQueue, ARefusedReplaceOrAppendLeavesTheQueueAsItWas) {
  const auto all = sine_knots(300, 0.01);
  const auto pieces = pieces_of(all, 256);
  TrajectoryQueue queue(wide_limits());
  ASSERT_TRUE(queue.replace(pieces[0].data(), 256, 1, 0.0).ok());
  ASSERT_TRUE(queue.append(pieces[1].data(), static_cast<int>(pieces[1].size()), 2).ok());
  const auto before = queue.evaluate(1.0);
  TrajectoryKnot far[2] = {{0.0, 0.1, 0, 0, 0}, {1.0, 0.1, 0, 0, 0}};
  const QueueCheck start = queue.replace(far, 2, 3, 0.0);
  EXPECT_EQ(start.error, QueueError::kKnots);
  EXPECT_EQ(start.knots.error, KnotError::kFirstKnotFarFromStart);
  auto fast = pieces[1];
  for (auto& k : fast) k.y_m *= 100.0;  // continuity fails first at the first knot's position
  EXPECT_EQ(queue.append(fast.data(), static_cast<int>(fast.size()), 4).error, QueueError::kDiscontinuous);
  EXPECT_EQ(queue.depth(), 2);
  EXPECT_EQ(queue.tail_seq(), 2);
  EXPECT_EQ(queue.evaluate(1.0), before);
}

TEST(TrajectoryQueue, RunningDryMidMoveStopsSmoothlyWithinTheLimitsAndCountsOnce) {
  // A segment that ends at full speed: 0.1 m/s at y = 0.
  TrajectoryKnot moving[2] = {{0.0, -0.05, 0.1, 0, 0}, {0.5, 0.0, 0.1, 0, 0}};
  const TrajectoryLimits limits = wide_limits();
  TrajectoryQueue queue(limits);
  ASSERT_TRUE(queue.replace(moving, 2, 7, -0.05).ok());
  const auto at_end = queue.evaluate(0.5);
  EXPECT_EQ(queue.underruns(), 0) << "at the final knot the segment still plays";
  // The stop: T = max(0.1, 35/16 * 0.1 / (20 / 2)) = 0.1 s, rest at 0 + 0.1 * 0.1 / 2 = 5 mm.
  const double duration = std::max(TrajectoryQueue::kMinStop_s, 35.0 / 16.0 * 0.1 / 10.0);
  double previous_v = at_end(1), peak_a = 0.0;
  for (double t = 0.5005; t <= 0.5 + duration + 0.05; t += 0.0005) {
    const auto r = queue.evaluate(t);
    // Continuous: no step in velocity (a sampled C3 curve moves |a| dt at most per step).
    ASSERT_LE(std::abs(r(1) - previous_v), limits.acceleration_max_m_s2 * 0.0005 + 1e-12) << t;
    previous_v = r(1);
    peak_a = std::max(peak_a, std::abs(r(2)));
    EXPECT_EQ(queue.active_seq(), 7);
  }
  EXPECT_EQ(queue.underruns(), 1);
  EXPECT_TRUE(queue.stopping());
  EXPECT_DOUBLE_EQ(queue.stop_duration_s(), duration);
  EXPECT_NEAR(queue.stop_position_m(), 0.1 * duration / 2.0, 1e-15);
  EXPECT_LE(peak_a, limits.acceleration_max_m_s2);
  const auto rest = queue.evaluate(10.0);
  EXPECT_DOUBLE_EQ(rest(0), queue.stop_position_m());
  EXPECT_EQ(rest(1), 0.0);
  EXPECT_EQ(queue.underruns(), 1) << "the stop ends at rest: no second underrun";
  TrajectoryKnot next[2] = {{0.0, 0.0, 0.1, 0, 0}, {0.5, 0.05, 0.1, 0, 0}};
  EXPECT_EQ(queue.append(next, 2, 8).error, QueueError::kNothingToFollow);
}

TEST(TrajectoryQueue, AStopThatWouldLeaveTheStrokeHoldsTheFinalKnotInstead) {
  TrajectoryLimits limits = wide_limits();
  limits.position_max_m = 0.0102;  // the stop would rest at 0.01 + 0.1 * 0.1 / 2 = 0.015 m
  TrajectoryKnot moving[2] = {{0.0, 0.0, 0.02, 0, 0}, {0.5, 0.01, 0.1, 0, 0}};
  TrajectoryQueue queue(limits);
  ASSERT_TRUE(queue.replace(moving, 2, 1, 0.0).ok());
  queue.evaluate(0.6);
  EXPECT_EQ(queue.underruns(), 1);
  EXPECT_EQ(queue.stop_duration_s(), 0.0);
  const auto r = queue.evaluate(0.7);
  EXPECT_DOUBLE_EQ(r(0), 0.01);
  EXPECT_EQ(r(1), 0.0);
}

TEST(TrajectoryQueue, AProgrammeThatEndsAtRestIsNoUnderrun) {
  TrajectoryKnot move[2] = {{0.0, 0.0, 0, 0, 0}, {1.0, 0.05, 0, 0, 0}};
  TrajectoryQueue queue(wide_limits());
  ASSERT_TRUE(queue.replace(move, 2, 1, 0.0).ok());
  for (double t = 0.0; t < 3.0; t += 0.01) queue.evaluate(t);
  EXPECT_EQ(queue.underruns(), 0);
  EXPECT_FALSE(queue.stopping());
  EXPECT_DOUBLE_EQ(queue.evaluate(3.0)(0), 0.05);
}

}  // namespace
}  // namespace amsmc
