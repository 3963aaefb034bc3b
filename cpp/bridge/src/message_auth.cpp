// HMAC-SHA-256 (RFC 2104): libsodium's crypto_auth_hmacsha256. Its state after
// crypto_auth_hmacsha256_init() with the key (the keyed inner and outer SHA-256
// states) is a plain value, computed once and copied per message: no allocation
// (OpenSSL 3.0's HMAC_CTX and EVP_MAC, re-initialised with the same key, allocate
// twice per message).
// tests: cpp/tests/test_message_auth.cpp checks the tags against OpenSSL's HMAC()
// and RFC 4231, and that signing and verifying allocate nothing.
#include "amsmc/bridge/message_auth.hpp"

#include <sodium.h>

#include <chrono>
#include <cstring>
#include <stdexcept>

namespace amsmc {

struct MessageAuth::KeyedStates {
  crypto_auth_hmacsha256_state keyed;
};

namespace {

void put_big_endian(uint8_t* p, int64_t value) {
  auto v = static_cast<uint64_t>(value);
  for (int i = 7; i >= 0; --i) {
    p[i] = static_cast<uint8_t>(v & 0xFFU);
    v >>= 8;
  }
}

int64_t get_big_endian(const uint8_t* p) {
  uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v = (v << 8) | p[i];
  return static_cast<int64_t>(v);
}

}  // namespace

MessageAuth::MessageAuth() = default;

MessageAuth::MessageAuth(const LcmKey& key, int64_t sender)
    : enabled_(true), sender_(sender), keyed_(std::make_unique<KeyedStates>()) {
  if (sodium_init() < 0) throw std::runtime_error("libsodium could not initialise");
  crypto_auth_hmacsha256_init(&keyed_->keyed, reinterpret_cast<const unsigned char*>(key.data()), key.size());
}

MessageAuth::~MessageAuth() {
  if (keyed_) sodium_memzero(keyed_.get(), sizeof(KeyedStates));
}

int64_t MessageAuth::wall_clock_us() {
  return std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

void MessageAuth::tag(const std::string& channel, const uint8_t* data, std::size_t size, uint8_t* out) const {
  unsigned char digest[crypto_auth_hmacsha256_BYTES];
  crypto_auth_hmacsha256_state state = keyed_->keyed;
  static constexpr unsigned char kSeparator = 0;
  crypto_auth_hmacsha256_update(&state, reinterpret_cast<const unsigned char*>(channel.data()), channel.size());
  crypto_auth_hmacsha256_update(&state, &kSeparator, 1);
  crypto_auth_hmacsha256_update(&state, data, size);
  crypto_auth_hmacsha256_final(&state, digest);
  std::memcpy(out, digest, kTagBytes);
  sodium_memzero(&state, sizeof state);
  sodium_memzero(digest, sizeof digest);
}

void MessageAuth::sign(const std::string& channel, uint8_t* data, std::size_t size) {
  if (size < 8 + kTrailerBytes) return;  // not an amsmc message
  uint8_t* trailer = data + size - kTrailerBytes;
  if (!enabled_) {
    std::memset(trailer, 0, kTrailerBytes);
    return;
  }
  // The next counter: the wall clock, or one more than the last if the clock has not moved on.
  const int64_t now = wall_clock_us();
  int64_t last = counter_.load(std::memory_order_relaxed);
  int64_t next = 0;
  do {
    next = now > last ? now : last + 1;
  } while (!counter_.compare_exchange_weak(last, next, std::memory_order_relaxed));
  put_big_endian(trailer, sender_);
  put_big_endian(trailer + 8, next);
  tag(channel, data, size - kTagBytes, trailer + 16);
}

MessageAuth::Verdict MessageAuth::verify(const std::string& channel, int channel_slot, const uint8_t* data,
                                         std::size_t size, int64_t now_us) {
  if (!enabled_) return Verdict::kValid;
  if (size < 8 + kTrailerBytes) return Verdict::kUnsigned;
  const uint8_t* trailer = data + size - kTrailerBytes;
  bool all_zero = true;
  for (std::size_t i = 0; i < kTrailerBytes; ++i) all_zero = all_zero && trailer[i] == 0;
  if (all_zero) return Verdict::kUnsigned;
  uint8_t expected[kTagBytes];
  tag(channel, data, size - kTagBytes, expected);
  if (sodium_memcmp(expected, trailer + 16, kTagBytes) != 0) return Verdict::kBadMac;
  const int64_t sender = get_big_endian(trailer);
  const int64_t counter = get_big_endian(trailer + 8);
  Slot* known = nullptr;
  Slot* free_slot = nullptr;  // empty, or one whose sender has been silent past the freshness window
  for (Slot& s : slots_) {
    if (s.channel == channel_slot && s.sender == sender) {
      known = &s;
      break;
    }
    if (free_slot == nullptr && (s.channel < 0 || s.last < now_us - kFreshnessUs)) free_slot = &s;
  }
  if (known != nullptr) {
    if (counter <= known->last) return Verdict::kReplay;
    known->last = counter;
    return Verdict::kValid;
  }
  // A sender not heard on this channel (or forgotten): only a fresh message, and only with room.
  if (counter < now_us - kFreshnessUs || free_slot == nullptr) return Verdict::kReplay;
  *free_slot = {sender, channel_slot, counter};
  return Verdict::kValid;
}

MessageAuth::Verdict MessageAuth::check(const std::string& channel, int channel_slot, const void* data,
                                        std::size_t size) {
  const Verdict v = verify(channel, channel_slot, static_cast<const uint8_t*>(data), size,
                           enabled_ ? wall_clock_us() : 0);
  count(v);
  return v;
}

void MessageAuth::count(Verdict v) {
  switch (v) {
    case Verdict::kUnsigned: unsigned_.fetch_add(1, std::memory_order_relaxed); break;
    case Verdict::kBadMac: bad_mac_.fetch_add(1, std::memory_order_relaxed); break;
    case Verdict::kReplay: replays_.fetch_add(1, std::memory_order_relaxed); break;
    case Verdict::kValid: break;
  }
}

std::unique_ptr<MessageAuth> make_message_auth(const LcmSettings& lcm, int64_t sender) {
  if (lcm.key_file.empty()) return std::make_unique<MessageAuth>();
  return std::make_unique<MessageAuth>(read_lcm_key(lcm.key_file), sender);
}

}  // namespace amsmc
