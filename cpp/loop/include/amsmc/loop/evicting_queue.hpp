#pragma once
// A bounded single-producer single-consumer queue that never refuses the newest
// item: when it is full, the producer evicts the oldest one (and counts it).
// It carries the controller's ordinary requests from the receive thread to the
// loop thread in internal-clock mode, where a flood must not hold back what an
// operator sent last; stops never go through it (ControlLoop::latch_request).
//
// Lock-free: the producer evicts by advancing the consumer's index with a
// compare-and-swap, so the two never wait for each other. Each slot is stored
// as atomic words, so a pop that races with the eviction of the very item it is
// copying reads a torn copy without a data race, and then discards it: its own
// compare-and-swap on the index fails, since the producer moved the index
// before it wrote the slot. Nothing allocates after construction.

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

namespace amsmc {

template <typename T, std::size_t Capacity>
class EvictingQueue {
  static_assert((Capacity & (Capacity - 1)) == 0 && Capacity > 0, "capacity must be a power of two");
  static_assert(std::is_trivially_copyable_v<T>, "items are copied word by word");
  static constexpr std::size_t kWords = (sizeof(T) + sizeof(uint64_t) - 1) / sizeof(uint64_t);

 public:
  /// Producer side: copies `item` in, evicting the oldest item when full. True when it evicted one.
  bool push(const T& item) {
    const std::size_t head = head_.load(std::memory_order_relaxed);
    std::size_t tail = tail_.load(std::memory_order_acquire);
    bool evicted = false;
    if (head - tail == Capacity) {
      // Full: take the oldest item away from the consumer. If the consumer took it
      // first, the CAS fails and there is room anyway.
      if (tail_.compare_exchange_strong(tail, tail + 1, std::memory_order_acq_rel)) {
        evicted = true;
        evictions_.fetch_add(1, std::memory_order_relaxed);
      }
    }
    uint64_t words[kWords] = {};
    std::memcpy(words, &item, sizeof(T));
    Slot& slot = slots_[head & (Capacity - 1)];
    for (std::size_t i = 0; i < kWords; ++i) slot.words[i].store(words[i], std::memory_order_release);
    head_.store(head + 1, std::memory_order_release);
    return evicted;
  }

  /// Consumer side: copies the oldest item out; false when empty.
  bool try_pop(T& item) {
    std::size_t tail = tail_.load(std::memory_order_acquire);
    for (;;) {
      if (head_.load(std::memory_order_acquire) == tail) return false;
      uint64_t words[kWords];
      const Slot& slot = slots_[tail & (Capacity - 1)];
      for (std::size_t i = 0; i < kWords; ++i) words[i] = slot.words[i].load(std::memory_order_acquire);
      // Ours only if nobody evicted it meanwhile; otherwise `tail` now holds the new
      // oldest index and the loop copies that one.
      if (tail_.compare_exchange_strong(tail, tail + 1, std::memory_order_acq_rel)) {
        std::memcpy(&item, words, sizeof(T));
        return true;
      }
    }
  }

  /// Items the producer evicted so far (any thread).
  [[nodiscard]] int64_t evictions() const { return evictions_.load(std::memory_order_relaxed); }

 private:
  struct Slot {
    std::atomic<uint64_t> words[kWords];
  };
  std::array<Slot, Capacity> slots_{};
  alignas(64) std::atomic<std::size_t> head_{0};
  alignas(64) std::atomic<std::size_t> tail_{0};
  alignas(64) std::atomic<int64_t> evictions_{0};
};

}  // namespace amsmc
