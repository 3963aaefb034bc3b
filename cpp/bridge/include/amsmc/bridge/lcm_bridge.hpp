#pragma once
// The LCM bridge: translation between the lcmtypes and the loop's plain
// structs, and a transport that subscribes with raw handlers so that a packet
// that does not decode is counted, never thrown. Nothing here controls
// anything; nothing in the loop knows LCM.

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include <lcm/lcm-cpp.hpp>

#include "amsmc/bridge/channels.hpp"
#include "amsmc/bridge/message_auth.hpp"
#include "amsmc/command_t.hpp"
#include "amsmc/config/live_config.hpp"
#include "amsmc/config_answer_t.hpp"
#include "amsmc/config_set_t.hpp"
#include "amsmc/config_t.hpp"
#include "amsmc/loop/control_loop.hpp"
#include "amsmc/loop/loop_types.hpp"
#include "amsmc/request_t.hpp"
#include "amsmc/sensor_t.hpp"
#include "amsmc/status_t.hpp"
#include "amsmc/trajectory_t.hpp"

namespace amsmc {

Request from_lcm(const request_t& m);
/// Copies at most MAX_KNOTS knots; num_knots is kept as sent, so the loop can refuse a bad count.
void from_lcm(const trajectory_t& m, TrajectoryRequest& out);
void to_lcm(const Command& c, command_t& m);
/// Assigns the law, reason and hash strings: give `m` reserved capacity to avoid allocating.
void to_lcm(const StatusReport& s, status_t& m);
/// The messages `auth` dropped, by kind, into the status.
void to_lcm(const MessageAuth& auth, status_t& m);

/// The sender's instance id of an encoded message of the type whose fingerprint is
/// `fingerprint` (command_t::getHash(), status_t::getHash()), read in place: their
/// first fields are utime, seq and instance_id, so nothing is decoded or
/// allocated. False when the data is too short or of another type (an older build).
bool peek_instance_id(const void* data, std::size_t size, int64_t fingerprint, int64_t& instance_id);

/// Watches the command and status channels for a controller other than `own_id`:
/// `on_foreign` gets its instance id, or 0 for a message that is not a command_t
/// or status_t of this build. Our own messages come back too (multicast loops
/// back to the sender) and are ignored.
class ForeignSourceWatch {
 public:
  static constexpr int kQueueCapacity = 4096;  ///< LCM's queue per channel (its default is 30)
  ForeignSourceWatch(lcm::LCM& lcm, const Channels& channels, int64_t own_id,
                     std::function<void(int64_t instance_id)> on_foreign);
  ~ForeignSourceWatch();
  ForeignSourceWatch(const ForeignSourceWatch&) = delete;
  ForeignSourceWatch& operator=(const ForeignSourceWatch&) = delete;

 private:
  void on_command(const lcm::ReceiveBuffer* rbuf, const std::string& channel);
  void on_status(const lcm::ReceiveBuffer* rbuf, const std::string& channel);
  void check(const lcm::ReceiveBuffer* rbuf, int64_t fingerprint);

  lcm::LCM& lcm_;
  int64_t own_id_;
  std::function<void(int64_t)> on_foreign_;
  lcm::Subscription* subscriptions_[2] = {nullptr, nullptr};
};

/// Our own command and status kept out of `lcm`'s receive queue. Multicast loops every
/// command_t and status_t back to its sender, and a ForeignSourceWatch on the same LCM
/// has to see every other one, so without this each sample would wake the thread that
/// handles LCM three times. On a udpm:// URL this attaches to the instance's receive
/// socket a socket filter (classic BPF) that drops, in the kernel, the datagrams on the
/// command and status channels that are a command_t or status_t of this build carrying
/// `own_id`; every other datagram goes to LCM as before, in the order it came, so a
/// foreign message still reaches the watch before the sample that follows it.
///
/// Call it on an instance that has not set up its receiving yet (nothing subscribed, no
/// getFileno(), no handle()): the socket is the one that appears when it does, bound to
/// the URL's group and port. Returns "" once the filter holds; otherwise why it does not
/// (not a udpm:// URL, or no such socket appeared), and the watch then sees our own
/// messages and ignores them, as without the filter.
std::string drop_own_messages(lcm::LCM& lcm, const std::string& url, const Channels& channels, int64_t own_id);

/// The controller's configuration on LCM: publishes it (config_t) and takes live changes
/// (config_set_t), answering each (config_answer_t) and publishing the configuration again
/// after an accepted one. Its handler runs in the thread that handles LCM (the loop's
/// own between two steps in sensor-paced mode, the receive thread in internal-clock mode):
/// a change is checked and the law rebuilt there, and the loop takes it at its next step
/// (ControlLoop::offer_change). Nothing here runs in a control step.
class ConfigService {
 public:
  /// A config_set_t is verified by `auth` (and dropped, counted there, unless valid);
  /// config_t and config_answer_t go out signed by it.
  ConfigService(lcm::LCM& lcm, const Channels& channels, ControlLoop& loop, const ProcessConfig& config,
                int64_t instance_id, MessageAuth& auth);
  ~ConfigService();
  ConfigService(const ConfigService&) = delete;
  ConfigService& operator=(const ConfigService&) = delete;

  /// config_t of the configuration in force (at start: before the loop reports ready).
  void publish();
  [[nodiscard]] const LiveConfig& config() const { return live_; }

 private:
  void on_set(const lcm::ReceiveBuffer* rbuf, const std::string& channel);
  void answer(int64_t seq, bool accepted, const std::string& reason);

  lcm::LCM& lcm_;
  Channels channels_;
  ControlLoop& loop_;
  LiveConfig live_;
  int64_t instance_id_;
  MessageAuth& auth_;
  SignedPublisher publisher_;
  int64_t published_ = 0;
  config_set_t set_msg_;
  lcm::Subscription* subscription_ = nullptr;
};

/// Receives the controller's inputs; each handler gets the decoded plain struct.
/// LCM queues at most kRequestQueueCapacity request_t for the handler (LCM's
/// default is 30), so that a flood of requests does not crowd out a stop, and
/// kTrajectoryQueueCapacity trajectory_t; sensor_t only the newest 4.
/// Every message is verified by `auth` before it is decoded: one that is not valid
/// (unsigned, a wrong tag, a replay) is dropped and counted there, and reaches no
/// handler; with `unsigned_estop`, an unsigned ESTOP request is the one exception.
class ControllerInputs {
 public:
  static constexpr int kRequestQueueCapacity = 65536;
  static constexpr int kTrajectoryQueueCapacity = 1024;
  struct Handlers {
    std::function<void(const SensorSample&)> sensor;
    std::function<void(const Request&)> request;
    std::function<void(const TrajectoryRequest&)> trajectory;
    std::function<void(const std::string& channel)> decode_failure;
  };

  ControllerInputs(lcm::LCM& lcm, const Channels& channels, Handlers handlers, MessageAuth& auth,
                   bool unsigned_estop = false);
  ~ControllerInputs();
  ControllerInputs(const ControllerInputs&) = delete;
  ControllerInputs& operator=(const ControllerInputs&) = delete;

 private:
  void on_sensor(const lcm::ReceiveBuffer* rbuf, const std::string& channel);
  void on_request(const lcm::ReceiveBuffer* rbuf, const std::string& channel);
  void on_trajectory(const lcm::ReceiveBuffer* rbuf, const std::string& channel);

  lcm::LCM& lcm_;
  Handlers handlers_;
  MessageAuth& auth_;
  bool unsigned_estop_;
  sensor_t sensor_msg_;
  request_t request_msg_;
  std::unique_ptr<trajectory_t> trajectory_msg_;     // 10 kB: not on the stack
  std::unique_ptr<TrajectoryRequest> trajectory_;
  lcm::Subscription* subscriptions_[3] = {nullptr, nullptr, nullptr};
};

}  // namespace amsmc
