// EvictingQueue: the ordinary requests' queue of the internal clock. When full it
// keeps the newest item and drops the oldest, counting it; under a producer and
// a consumer racing, every item comes out whole and in order, or was counted.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

#include "amsmc/loop/evicting_queue.hpp"
#include "amsmc/loop/loop_types.hpp"

namespace amsmc {
namespace {

TEST(EvictingQueue, WhenFullItDropsTheOldestAndKeepsTheNewest) {
  EvictingQueue<Request, 16> q;
  for (int64_t i = 0; i < 20; ++i) EXPECT_EQ(q.push({0, i, 1}), i >= 16) << i;
  EXPECT_EQ(q.evictions(), 4);
  Request r;
  for (int64_t i = 4; i < 20; ++i) {
    ASSERT_TRUE(q.try_pop(r));
    EXPECT_EQ(r.seq, i) << "the oldest four are gone, the rest in order";
  }
  EXPECT_FALSE(q.try_pop(r));
  EXPECT_FALSE(q.push({0, 20, 1}));
  ASSERT_TRUE(q.try_pop(r));
  EXPECT_EQ(r.seq, 20);
}

// An item that shows a torn copy: b is always ~a.
struct Checked {
  int64_t a;
  int64_t b;
  int64_t pad[2];
};

TEST(EvictingQueue, RacingProducerAndConsumerLoseNothingUncountedAndTearNothing) {
  constexpr int64_t kItems = 300000;
  EvictingQueue<Checked, 16> q;
  std::atomic<bool> finished{false};
  std::thread producer([&] {
    for (int64_t i = 0; i < kItems; ++i) q.push({i, ~i, {i, i}});
    finished.store(true);
  });
  std::vector<int64_t> popped;
  popped.reserve(kItems);
  bool torn = false;
  Checked c{};
  for (bool last_round = false; !last_round;) {
    last_round = finished.load();  // one more drain after the producer's last push
    while (q.try_pop(c)) {
      torn |= c.b != ~c.a || c.pad[0] != c.a || c.pad[1] != c.a;
      popped.push_back(c.a);
    }
  }
  producer.join();
  EXPECT_FALSE(torn);
  for (std::size_t i = 1; i < popped.size(); ++i) ASSERT_LT(popped[i - 1], popped[i]) << "in order, each once";
  EXPECT_EQ(static_cast<int64_t>(popped.size()) + q.evictions(), kItems) << "every item popped or counted";
  ASSERT_FALSE(popped.empty());
  EXPECT_EQ(popped.back(), kItems - 1) << "the newest is never the one dropped";
}

}  // namespace
}  // namespace amsmc
