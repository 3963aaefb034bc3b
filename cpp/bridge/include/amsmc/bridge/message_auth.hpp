#pragma once
// Signed messages: every amsmc lcmtype ends with an auth_t (sender, counter,
// 16-byte tag), so the last 32 bytes of an encoding are its signature and the
// tag covers everything before it:
//   tag = HMAC-SHA-256(key, channel || 0x00 || encoding[0, size - 16))[0, 16)
// (the fingerprint, every field, the sender and the counter). The counter is the
// sender's wall clock in microseconds, made strictly increasing (one more than
// the last when the clock has not moved on), so it increases across restarts.
//
// A receiver accepts a signed message when its tag is right and its counter is
// newer than the last accepted from that sender on that channel; a sender it does
// not know yet must be within kFreshnessUs of the receiver's clock, so that a
// message captured long ago is refused even once its sender is forgotten.
// Signing and verifying allocate nothing: the key's inner and outer SHA-256
// states are computed once and copied per message.

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <lcm/lcm-cpp.hpp>

#include "amsmc/settings/lcm_key.hpp"

namespace amsmc {

class MessageAuth {
 public:
  static constexpr std::size_t kTagBytes = 16;
  static constexpr std::size_t kTrailerBytes = 32;          ///< sender, counter, tag
  static constexpr int kSenderSlots = 64;                    ///< (sender, channel) pairs remembered
  static constexpr int64_t kFreshnessUs = 60'000'000;        ///< how old a first message may be
  enum class Verdict { kValid, kUnsigned, kBadMac, kReplay };

  /// Unsigned: sign() writes a zero trailer and verify() passes everything (as on a host without a key).
  MessageAuth();
  /// Signs as `sender` (non-zero) with `key`; verifies against the same key.
  MessageAuth(const LcmKey& key, int64_t sender);
  ~MessageAuth();
  MessageAuth(const MessageAuth&) = delete;
  MessageAuth& operator=(const MessageAuth&) = delete;

  [[nodiscard]] bool enabled() const { return enabled_; }
  [[nodiscard]] int64_t sender() const { return sender_; }

  /// The first 16 bytes of HMAC-SHA-256(key, channel || 0x00 || data[0, size)).
  void tag(const std::string& channel, const uint8_t* data, std::size_t size, uint8_t* out) const;

  /// Writes this sender, its next counter and the tag into the last 32 bytes of the encoded
  /// message `data` (all zero when unsigned). Safe from several threads at once.
  void sign(const std::string& channel, uint8_t* data, std::size_t size);

  /// The verdict on a received encoding; kValid always when unsigned. Remembers the counter
  /// of a valid message. `channel_slot` tells the receiver's channels apart (0..7). One
  /// thread at a time.
  Verdict verify(const std::string& channel, int channel_slot, const uint8_t* data, std::size_t size,
                 int64_t now_us);
  /// verify() on the wall clock, and the verdict counted.
  Verdict check(const std::string& channel, int channel_slot, const void* data, std::size_t size);
  /// Counts a drop of kind `v` (nothing for kValid).
  void count(Verdict v);

  /// Drops counted by check(), by kind (read from any thread).
  [[nodiscard]] int64_t unsigned_drops() const { return unsigned_.load(std::memory_order_relaxed); }
  [[nodiscard]] int64_t bad_mac_drops() const { return bad_mac_.load(std::memory_order_relaxed); }
  [[nodiscard]] int64_t replay_drops() const { return replays_.load(std::memory_order_relaxed); }

  static int64_t wall_clock_us();

 private:
  struct Slot {
    int64_t sender = 0;
    int channel = -1;
    int64_t last = 0;
  };
  bool enabled_ = false;
  int64_t sender_ = 0;
  struct KeyedStates;                   ///< libsodium's HMAC-SHA-256 state, keyed
  std::unique_ptr<KeyedStates> keyed_;
  std::atomic<int64_t> counter_{0};
  std::array<Slot, kSenderSlots> slots_{};
  std::atomic<int64_t> unsigned_{0}, bad_mac_{0}, replays_{0};
};

/// The auth of a process's configuration: unsigned when lcm.key_file is "", else its key
/// (read_lcm_key: throws ConfigError) and `sender`.
std::unique_ptr<MessageAuth> make_message_auth(const LcmSettings& lcm, int64_t sender);

/// Publishes lcmtypes signed: encodes into its own buffer (grown only for a message larger
/// than any before; `capacity` bytes at first), signs, publishes. One per publishing thread.
class SignedPublisher {
 public:
  SignedPublisher(lcm::LCM& lcm, MessageAuth& auth, std::size_t capacity = 4096)
      : lcm_(lcm), auth_(auth), buffer_(capacity) {}
  template <class T>
  int publish(const std::string& channel, const T& message) {
    const int size = message.getEncodedSize();
    if (static_cast<std::size_t>(size) > buffer_.size()) buffer_.resize(static_cast<std::size_t>(size));
    if (message.encode(buffer_.data(), 0, size) != size) return -1;
    auth_.sign(channel, buffer_.data(), static_cast<std::size_t>(size));
    return lcm_.publish(channel, buffer_.data(), static_cast<unsigned int>(size));
  }

 private:
  lcm::LCM& lcm_;
  MessageAuth& auth_;
  std::vector<uint8_t> buffer_;
};

}  // namespace amsmc
