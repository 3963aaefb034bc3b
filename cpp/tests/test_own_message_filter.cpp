// drop_own_messages on real udpm (ttl=0, a port of its own): our own command_t and
// status_t, looped back by multicast, never reach the LCM instance's handlers, and
// every other message still does, in the order it was sent. No clock: each wait is for
// a message, and its time limit only turns a hang into a failure.
#include <gtest/gtest.h>

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <string>
#include <vector>

#include "amsmc/bridge/lcm_bridge.hpp"

namespace amsmc {
namespace {

std::string free_udpm_url() {
  const int fd = socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  socklen_t len = sizeof a;
  EXPECT_EQ(bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
  EXPECT_EQ(getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len), 0);
  close(fd);
  return "udpm://239.255.76.67:" + std::to_string(ntohs(a.sin_port)) + "?ttl=0";
}

constexpr int64_t kOwnId = 0x0123456789abcdefLL;

// The controller's LCM, filtered, subscribed to what the controller reads there (the
// sensor channel, and the command and status channels its watch reads); `sender_` is
// everybody else on the bus, ourselves included. Each message the controller's LCM
// dispatches is written down as "<channel> <instance id or seq>".
class OwnMessageFilterTest : public ::testing::Test {
 protected:
  OwnMessageFilterTest()
      : url_(free_udpm_url()), channels_(Channels::with_prefix("OF_")), loop_lcm_(url_), sender_(url_) {
    why_not_ = drop_own_messages(loop_lcm_, url_, channels_, kOwnId);
    for (const std::string* c : {&channels_.sensor, &channels_.command, &channels_.status}) {
      loop_lcm_.subscribe(*c, &OwnMessageFilterTest::on_message, this);
    }
  }

  void on_message(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
    int64_t id = -1;
    if (channel == channels_.sensor) {
      sensor_t s;
      ASSERT_GE(s.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)), 0);
      last_sample_seq_ = s.seq;
      id = s.seq;
    } else if (rbuf->data_size >= 8) {
      // The watch's peek, with either fingerprint: which instance sent it (-1: neither type).
      if (!peek_instance_id(rbuf->data, rbuf->data_size, command_t::getHash(), id)) {
        (void)peek_instance_id(rbuf->data, rbuf->data_size, status_t::getHash(), id);
      }
    }
    got_.push_back(channel + " " + std::to_string(id));
  }

  // Publishes sample `seq` and handles the controller's LCM until it has dispatched it.
  void sample(int64_t seq) {
    sensor_t s{};
    s.seq = seq;
    sender_.publish(channels_.sensor, &s);
    for (int i = 0; i < 200 && last_sample_seq_ != seq; ++i) loop_lcm_.handleTimeout(10);
    ASSERT_EQ(last_sample_seq_, seq) << "sample " << seq << " never came";
  }

  std::string url_;
  Channels channels_;
  lcm::LCM loop_lcm_, sender_;
  std::string why_not_;
  std::vector<std::string> got_;
  int64_t last_sample_seq_ = 0;
};

TEST_F(OwnMessageFilterTest, OurOwnCommandAndStatusNeverComeAndEveryOtherMessageComesInOrder) {
  ASSERT_TRUE(loop_lcm_.good() && sender_.good());
  ASSERT_EQ(why_not_, "");
  std::vector<std::string> expected;
  for (int k = 1; k <= 100; ++k) {
    command_t own{}, other{};
    own.instance_id = kOwnId;
    other.instance_id = 1000 + k;
    status_t own_status{}, other_status{};
    own_status.instance_id = kOwnId;
    other_status.instance_id = 2000 + k;
    sender_.publish(channels_.command, &own);
    sender_.publish(channels_.status, &own_status);
    sender_.publish(channels_.command, &other);
    sender_.publish(channels_.status, &own_status);
    sender_.publish(channels_.status, &other_status);
    sender_.publish(channels_.command, &own);
    sample(k);
    expected.push_back(channels_.command + " " + std::to_string(1000 + k));
    expected.push_back(channels_.status + " " + std::to_string(2000 + k));
    expected.push_back(channels_.sensor + " " + std::to_string(k));
  }
  EXPECT_EQ(got_, expected);
}

TEST_F(OwnMessageFilterTest, WhatIsNotOurOwnCommandOrStatusStillComes) {
  ASSERT_EQ(why_not_, "");
  const uint8_t junk[3] = {1, 2, 3};
  sender_.publish(channels_.command, junk, sizeof junk);  // too short to carry an id
  status_t own_status{};
  own_status.instance_id = kOwnId;
  sender_.publish(channels_.command, &own_status);  // our id, but a status_t on the command channel
  command_t own{};
  own.instance_id = kOwnId;
  std::vector<uint8_t> whole(static_cast<std::size_t>(own.getEncodedSize()));
  ASSERT_EQ(own.encode(whole.data(), 0, own.getEncodedSize()), own.getEncodedSize());
  const std::vector<uint8_t> head(whole.begin(), whole.begin() + 24);  // our command's head, cut before the id
  sender_.publish(channels_.command, head.data(), static_cast<unsigned int>(head.size()));
  // A message too big for one datagram goes in fragments: kept, every one of them.
  std::vector<uint8_t> big(100000, 0);
  command_t other{};
  other.instance_id = 77;
  ASSERT_EQ(other.encode(big.data(), 0, other.getEncodedSize()), other.getEncodedSize());
  sender_.publish(channels_.command, big.data(), static_cast<unsigned int>(big.size()));
  sender_.publish(channels_.request, &own);  // another channel: not ours to drop (nobody subscribed here)
  sample(1);
  const std::vector<std::string> expected = {channels_.command + " -1", channels_.command + " " + std::to_string(kOwnId),
                                             channels_.command + " -1", channels_.command + " 77",
                                             channels_.sensor + " 1"};
  EXPECT_EQ(got_, expected);
}

TEST(DropOwnMessages, SaysWhyWhenThereIsNoSocketToFilter) {
  const Channels channels = Channels::with_prefix("");
  lcm::LCM memq("memq://");
  EXPECT_NE(drop_own_messages(memq, "memq://", channels, 1).find("not a udpm:// URL"), std::string::npos);
  // An instance that already receives: its socket is not the one that appears now.
  const std::string url = free_udpm_url();
  lcm::LCM running(url);
  ASSERT_GE(running.getFileno(), 0);
  EXPECT_NE(drop_own_messages(running, url, channels, 1).find("was not found"), std::string::npos);
}

}  // namespace
}  // namespace amsmc
