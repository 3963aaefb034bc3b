// HMAC-SHA-256 (RFC 2104) on OpenSSL's SHA-256. OpenSSL 3.0's HMAC_CTX and EVP_MAC
// re-initialised with the same key still allocate twice per message (they duplicate
// the keyed digest context), so the keyed inner and outer states are OpenSSL
// SHA256_CTX values, computed once and copied by value per message: no allocation.
// tests: cpp/tests/test_message_auth.cpp checks the tags against OpenSSL's HMAC()
// and RFC 4231, and that signing and verifying allocate nothing.
#define OPENSSL_SUPPRESS_DEPRECATED
#include "amsmc/bridge/message_auth.hpp"

#include <openssl/crypto.h>
#include <openssl/sha.h>

#include <chrono>
#include <cstring>

namespace amsmc {

struct MessageAuth::KeyedStates {
  SHA256_CTX inner;
  SHA256_CTX outer;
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
  // A 32-byte key is shorter than SHA-256's 64-byte block: it is padded with zeros.
  uint8_t pad[SHA256_CBLOCK];
  std::memset(pad, 0x36, sizeof pad);
  for (std::size_t i = 0; i < key.size(); ++i) pad[i] = static_cast<uint8_t>(key[i] ^ 0x36U);
  SHA256_Init(&keyed_->inner);
  SHA256_Update(&keyed_->inner, pad, sizeof pad);
  std::memset(pad, 0x5c, sizeof pad);
  for (std::size_t i = 0; i < key.size(); ++i) pad[i] = static_cast<uint8_t>(key[i] ^ 0x5cU);
  SHA256_Init(&keyed_->outer);
  SHA256_Update(&keyed_->outer, pad, sizeof pad);
  OPENSSL_cleanse(pad, sizeof pad);
}

MessageAuth::~MessageAuth() {
  if (keyed_) OPENSSL_cleanse(keyed_.get(), sizeof(KeyedStates));
}

int64_t MessageAuth::wall_clock_us() {
  return std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

void MessageAuth::tag(const std::string& channel, const uint8_t* data, std::size_t size, uint8_t* out) const {
  uint8_t digest[SHA256_DIGEST_LENGTH];
  SHA256_CTX ctx = keyed_->inner;
  static constexpr uint8_t kSeparator = 0;
  SHA256_Update(&ctx, channel.data(), channel.size());
  SHA256_Update(&ctx, &kSeparator, 1);
  SHA256_Update(&ctx, data, size);
  SHA256_Final(digest, &ctx);
  ctx = keyed_->outer;
  SHA256_Update(&ctx, digest, sizeof digest);
  SHA256_Final(digest, &ctx);
  std::memcpy(out, digest, kTagBytes);
  OPENSSL_cleanse(&ctx, sizeof ctx);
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
  if (CRYPTO_memcmp(expected, trailer + 16, kTagBytes) != 0) return Verdict::kBadMac;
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
