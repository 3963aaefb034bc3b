// Signed messages (amsmc/bridge/message_auth.hpp): the tag is HMAC-SHA-256 as
// OpenSSL's own HMAC() computes it, a signed message verifies once and only
// once, every kind of forgery gets its verdict, and signing and verifying
// allocate nothing (malloc, OpenSSL's allocator and the global operator new counted).
// HMAC_CTX (deprecated in OpenSSL 3.0) only to show that it allocates.
#define OPENSSL_SUPPRESS_DEPRECATED
#include <gtest/gtest.h>

#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/hmac.h>

#include <atomic>
#include <cstdlib>
#include <cstring>
#include <new>
#include <random>
#include <string>
#include <vector>

#include "amsmc/bridge/message_auth.hpp"
#include "amsmc/command_t.hpp"
#include "amsmc/request_t.hpp"

#include "counting_allocator.hpp"

// malloc itself, counted (libsodium, or anything under the tag, would allocate with it).
extern "C" void* __libc_malloc(std::size_t n);
extern "C" void* malloc(std::size_t n) {
  if (g_counting.load(std::memory_order_relaxed)) g_allocations.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(n);
}

namespace {
void* counted_malloc(std::size_t n, const char*, int) {
  if (g_counting.load()) g_allocations.fetch_add(1);
  return __libc_malloc(n);
}
void* counted_realloc(void* p, std::size_t n, const char*, int) {
  if (g_counting.load()) g_allocations.fetch_add(1);
  return std::realloc(p, n);
}
void counted_free(void* p, const char*, int) { std::free(p); }
// Before any OpenSSL call of the binary: OpenSSL takes its allocator only then.
const int g_hooked = CRYPTO_set_mem_functions(counted_malloc, counted_realloc, counted_free);
}  // namespace

namespace amsmc {
namespace {

LcmKey key_from(uint8_t seed) {
  LcmKey k{};
  for (std::size_t i = 0; i < k.size(); ++i) k[i] = static_cast<uint8_t>(seed * 31 + i * 7 + 1);
  return k;
}

std::vector<uint8_t> encoded_command(double u_v) {
  command_t m{};
  m.utime = 1234567;
  m.seq = 42;
  m.instance_id = 0x1122334455667788;
  m.u_v = u_v;
  std::vector<uint8_t> buf(static_cast<std::size_t>(m.getEncodedSize()));
  EXPECT_EQ(m.encode(buf.data(), 0, static_cast<int>(buf.size())), static_cast<int>(buf.size()));
  return buf;
}

TEST(MessageAuth, TheTagIsOpensslsHmacSha256OfTheChannelASeparatorAndTheData) {
  std::mt19937 rng(7);
  for (int trial = 0; trial < 50; ++trial) {
    const LcmKey key = key_from(static_cast<uint8_t>(trial));
    MessageAuth auth(key, 5);
    std::vector<uint8_t> data(rng() % 300);
    for (auto& b : data) b = static_cast<uint8_t>(rng());
    const std::string channel = "AMSMC_CHANNEL_" + std::to_string(trial);
    uint8_t ours[MessageAuth::kTagBytes];
    auth.tag(channel, data.data(), data.size(), ours);
    // The independent reference: OpenSSL's one-shot HMAC() over the same bytes.
    std::vector<uint8_t> text(channel.begin(), channel.end());
    text.push_back(0);
    text.insert(text.end(), data.begin(), data.end());
    uint8_t full[EVP_MAX_MD_SIZE];
    unsigned int len = 0;
    ASSERT_NE(HMAC(EVP_sha256(), key.data(), static_cast<int>(key.size()), text.data(), text.size(), full, &len),
              nullptr);
    ASSERT_EQ(len, 32U);
    EXPECT_EQ(std::memcmp(ours, full, MessageAuth::kTagBytes), 0) << "trial " << trial;
  }
}

TEST(MessageAuth, ASignedMessageVerifiesOnceAndItsTrailerHoldsSenderAndCounter) {
  MessageAuth sender(key_from(1), 0x0102030405060708);
  MessageAuth receiver(key_from(1), 99);
  std::vector<uint8_t> m = encoded_command(1.5);
  sender.sign("AMSMC_COMMAND", m.data(), m.size());
  command_t decoded{};
  ASSERT_EQ(decoded.decode(m.data(), 0, static_cast<int>(m.size())), static_cast<int>(m.size()));
  EXPECT_EQ(decoded.auth.sender, 0x0102030405060708);
  const int64_t now = MessageAuth::wall_clock_us();
  // The counter is the sender's wall clock (within the second this test takes).
  EXPECT_LE(std::llabs(decoded.auth.counter - now), 1'000'000);
  EXPECT_EQ(decoded.u_v, 1.5);
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 0, m.data(), m.size(), now), MessageAuth::Verdict::kValid);
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 0, m.data(), m.size(), now), MessageAuth::Verdict::kReplay);
  // The next one is newer, even within the same microsecond.
  std::vector<uint8_t> next = encoded_command(1.5);
  sender.sign("AMSMC_COMMAND", next.data(), next.size());
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 0, next.data(), next.size(), now), MessageAuth::Verdict::kValid);
}

TEST(MessageAuth, EveryForgeryGetsItsVerdict) {
  MessageAuth sender(key_from(1), 7);
  MessageAuth receiver(key_from(1), 8);
  MessageAuth stranger(key_from(2), 7);
  const int64_t now = MessageAuth::wall_clock_us();
  const std::size_t n = encoded_command(0.0).size();
  auto signed_by = [&](MessageAuth& a, const std::string& channel) {
    std::vector<uint8_t> m = encoded_command(0.25);
    a.sign(channel, m.data(), m.size());
    return m;
  };
  std::vector<uint8_t> unsigned_msg = encoded_command(0.25);
  MessageAuth unsigned_sender;
  unsigned_sender.sign("AMSMC_COMMAND", unsigned_msg.data(), unsigned_msg.size());
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 0, unsigned_msg.data(), n, now), MessageAuth::Verdict::kUnsigned);
  for (std::size_t bit = 0; bit < 8 * MessageAuth::kTagBytes; bit += 13) {  // a flipped bit of the tag
    std::vector<uint8_t> m = signed_by(sender, "AMSMC_COMMAND");
    m[n - MessageAuth::kTagBytes + bit / 8] ^= static_cast<uint8_t>(1U << (bit % 8));
    EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 0, m.data(), n, now), MessageAuth::Verdict::kBadMac) << bit;
  }
  std::vector<uint8_t> field = signed_by(sender, "AMSMC_COMMAND");
  field[40] ^= 0x01;  // a bit of u_v
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 0, field.data(), n, now), MessageAuth::Verdict::kBadMac);
  std::vector<uint8_t> counter = signed_by(sender, "AMSMC_COMMAND");
  counter[n - 17] ^= 0x01;  // the counter: a replay made to look new
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 0, counter.data(), n, now), MessageAuth::Verdict::kBadMac);
  std::vector<uint8_t> moved = signed_by(sender, "AMSMC_COMMAND");  // sent on another channel
  EXPECT_EQ(receiver.verify("OTHER_COMMAND", 0, moved.data(), n, now), MessageAuth::Verdict::kBadMac);
  std::vector<uint8_t> other_key = signed_by(stranger, "AMSMC_COMMAND");
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 0, other_key.data(), n, now), MessageAuth::Verdict::kBadMac);
  // A sender not heard yet, with a message older than the freshness window: a replay.
  std::vector<uint8_t> old = signed_by(sender, "AMSMC_COMMAND");
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 1, old.data(), n, now + MessageAuth::kFreshnessUs + 2'000'000),
            MessageAuth::Verdict::kReplay);
  EXPECT_EQ(receiver.verify("AMSMC_COMMAND", 1, old.data(), n, now), MessageAuth::Verdict::kValid);
}

TEST(MessageAuth, CountersAreTrackedPerChannelSoTwoThreadsOfOneSenderInterleave) {
  MessageAuth sender(key_from(3), 11);
  MessageAuth receiver(key_from(3), 12);
  std::vector<uint8_t> first = encoded_command(0.0), second = encoded_command(0.0);
  sender.sign("A", first.data(), first.size());
  sender.sign("B", second.data(), second.size());
  const int64_t now = MessageAuth::wall_clock_us();
  // B's newer counter comes first; A's older one is still the first on its channel.
  EXPECT_EQ(receiver.verify("B", 1, second.data(), second.size(), now), MessageAuth::Verdict::kValid);
  EXPECT_EQ(receiver.verify("A", 0, first.data(), first.size(), now), MessageAuth::Verdict::kValid);
}

TEST(MessageAuth, WithoutAKeyEverythingPassesAndTheTrailerIsZero) {
  MessageAuth none;
  std::vector<uint8_t> m = encoded_command(0.5);
  std::memset(m.data() + m.size() - MessageAuth::kTrailerBytes, 0xAB, MessageAuth::kTrailerBytes);
  none.sign("AMSMC_COMMAND", m.data(), m.size());
  for (std::size_t i = m.size() - MessageAuth::kTrailerBytes; i < m.size(); ++i) EXPECT_EQ(m[i], 0) << i;
  EXPECT_EQ(none.check("AMSMC_COMMAND", 0, m.data(), m.size()), MessageAuth::Verdict::kValid);
  EXPECT_EQ(none.unsigned_drops(), 0);
}

TEST(MessageAuth, TheCountsGoByKind) {
  MessageAuth sender(key_from(4), 21);
  MessageAuth receiver(key_from(4), 22);
  std::vector<uint8_t> m = encoded_command(0.0), zero = encoded_command(0.0), bad = encoded_command(0.0);
  sender.sign("C", m.data(), m.size());
  sender.sign("C", bad.data(), bad.size());
  bad.back() ^= 0x80;
  MessageAuth().sign("C", zero.data(), zero.size());
  EXPECT_EQ(receiver.check("C", 0, m.data(), m.size()), MessageAuth::Verdict::kValid);
  EXPECT_EQ(receiver.check("C", 0, m.data(), m.size()), MessageAuth::Verdict::kReplay);
  EXPECT_EQ(receiver.check("C", 0, zero.data(), zero.size()), MessageAuth::Verdict::kUnsigned);
  EXPECT_EQ(receiver.check("C", 0, bad.data(), bad.size()), MessageAuth::Verdict::kBadMac);
  EXPECT_EQ(receiver.check("C", 0, bad.data(), bad.size()), MessageAuth::Verdict::kBadMac);
  EXPECT_EQ(receiver.unsigned_drops(), 1);
  EXPECT_EQ(receiver.bad_mac_drops(), 2);
  EXPECT_EQ(receiver.replay_drops(), 1);
}

TEST(MessageAuth, SigningAndVerifyingAllocateNothing) {
  ASSERT_EQ(g_hooked, 1) << "OpenSSL allocated before the test could count its allocations";
  MessageAuth sender(key_from(5), 31);
  MessageAuth receiver(key_from(5), 32);
  std::vector<uint8_t> m = encoded_command(0.0);
  const std::string channel = "AMSMC_COMMAND";
  // The counter: the hooks see an allocation, so that this test can fail.
  g_allocations = 0;
  g_counting = true;
  void* volatile probe = OPENSSL_malloc(16);
  g_counting = false;
  OPENSSL_free(probe);
  ASSERT_EQ(g_allocations.load(), 1);
  g_allocations = 0;
  g_counting = true;
  void* volatile plain = std::malloc(16);
  g_counting = false;
  std::free(plain);
  ASSERT_EQ(g_allocations.load(), 1);
  // The same for OpenSSL's own HMAC re-initialised with its key: it allocates (why we do not use it).
  HMAC_CTX* ctx = HMAC_CTX_new();
  HMAC_Init_ex(ctx, m.data(), 32, EVP_sha256(), nullptr);
  g_allocations = 0;
  g_counting = true;
  HMAC_Init_ex(ctx, nullptr, 0, nullptr, nullptr);
  g_counting = false;
  HMAC_CTX_free(ctx);
  EXPECT_GT(g_allocations.load(), 0);

  g_allocations = 0;
  g_counting = true;
  int valid = 0;
  for (int i = 0; i < 1000; ++i) {
    sender.sign(channel, m.data(), m.size());
    valid += receiver.check(channel, 0, m.data(), m.size()) == MessageAuth::Verdict::kValid;
    m[m.size() - 1] ^= 1;
    valid += receiver.check(channel, 0, m.data(), m.size()) == MessageAuth::Verdict::kValid;  // bad tag
  }
  g_counting = false;
  EXPECT_EQ(g_allocations.load(), 0);
  EXPECT_EQ(valid, 1000);
}

}  // namespace
}  // namespace amsmc
