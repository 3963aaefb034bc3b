#include "amsmc/bridge/lcm_bridge.hpp"

#include <arpa/inet.h>
#include <dirent.h>
#include <linux/filter.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <vector>

namespace amsmc {

Request from_lcm(const request_t& m) { return {m.utime, m.seq, m.action}; }

void from_lcm(const trajectory_t& m, TrajectoryRequest& out) {
  out.utime_us = m.utime;
  out.seq = m.seq;
  out.start_utime_us = m.start_utime;
  out.mode = static_cast<TrajectoryMode>(m.mode);  // the loop refuses a value it does not know
  out.num_knots = m.num_knots;
  const int n = std::clamp(m.num_knots, 0, SepticHermiteTrajectory::kMaxKnots);
  for (int i = 0; i < n; ++i) out.knots[i] = {m.t_s[i], m.y_m[i], m.v_m_s[i], m.a_m_s2[i], m.j_m_s3[i]};
}

void to_lcm(const Command& c, command_t& m) {
  m.utime = c.utime_us;
  m.seq = c.seq;
  m.instance_id = c.instance_id;
  m.sensor_seq = c.sensor_seq;
  m.sensor_utime = c.sensor_utime_us;
  m.u_v = c.u_v;
  m.state = static_cast<int8_t>(c.state);
}

void to_lcm(const StatusReport& s, status_t& m) {
  m.utime = s.utime_us;
  m.seq = s.seq;
  m.instance_id = s.instance_id;
  m.sensor_seq = s.sensor_seq;
  m.trajectory_seq = s.trajectory_seq;
  m.state = static_cast<int8_t>(s.state);
  m.law.assign(s.law);
  m.order = s.order;
  m.trajectory_time_s = s.trajectory_time_s;
  m.trajectory_queue_depth = s.trajectory_queue_depth;
  m.trajectory_tail_seq = s.trajectory_tail_seq;
  m.trajectory_queued_s = s.trajectory_queued_s;
  std::copy(s.reference.begin(), s.reference.end(), m.reference);
  std::copy(s.error.begin(), s.error.end(), m.error);
  m.sliding_surface = s.sliding_surface;
  m.sliding_surface_dot = s.sliding_surface_dot;
  std::copy(s.c_hat.begin(), s.c_hat.end(), m.c_hat);
  std::copy(s.theta_hat.begin(), s.theta_hat.end(), m.theta_hat);
  m.f = s.f;
  m.g = s.g;
  m.inertia_ratio = s.inertia_ratio;
  m.dead_time_s = s.dead_time_s;
  m.disturbance_m_s2 = s.disturbance_m_s2;
  m.u_v = s.u_v;
  m.u_unsaturated_v = s.u_unsaturated_v;
  m.compute_time_us = s.compute_time_us;
  m.period_us = s.period_us;
  m.latency_us = s.latency_us;
  m.missed_deadlines = s.counters.missed_deadlines;
  m.stale_samples = s.counters.stale_samples;
  m.rejected_samples = s.counters.rejected_samples;
  m.decode_failures = s.counters.decode_failures;
  m.sequence_gaps = s.counters.sequence_gaps;
  m.watchdog_trips = s.counters.watchdog_trips;
  m.rejected_trajectories = s.counters.rejected_trajectories;
  m.trajectory_underruns = s.counters.trajectory_underruns;
  m.foreign_messages = s.counters.foreign_messages;
  m.foreign_instance_id = s.foreign_instance_id;
  m.rt_memory_locked = s.rt_memory_locked;
  m.rt_priority = s.rt_priority;
  m.rt_cpu = s.rt_cpu;
  m.status_drops = s.status_drops;
  m.fault_code = static_cast<int16_t>(s.fault_code);
  m.reason.assign(s.reason.data(), strnlen(s.reason.data(), s.reason.size()));
  m.requests_received = s.counters.requests_received;
  m.dropped_requests = s.counters.dropped_requests;
  m.time_gaps = s.counters.time_gaps;
  m.config_sha256.assign(s.config_sha256.data(), strnlen(s.config_sha256.data(), s.config_sha256.size()));
  m.config_changes = s.counters.config_changes;
  m.refused_config_changes = s.counters.refused_config_changes;
}

void to_lcm(const MessageAuth& auth, status_t& m) {
  m.auth_unsigned = auth.unsigned_drops();
  m.auth_bad_mac = auth.bad_mac_drops();
  m.auth_replays = auth.replay_drops();
}

namespace {

int64_t read_big_endian_int64(const uint8_t* p) {
  uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v = (v << 8) | p[i];
  return static_cast<int64_t>(v);
}

}  // namespace

bool peek_instance_id(const void* data, std::size_t size, int64_t fingerprint, int64_t& instance_id) {
  // fingerprint, utime, seq, instance_id: four big-endian int64s.
  if (size < 32) return false;
  const auto* bytes = static_cast<const uint8_t*>(data);
  if (read_big_endian_int64(bytes) != fingerprint) return false;
  instance_id = read_big_endian_int64(bytes + 24);
  return true;
}

ForeignSourceWatch::ForeignSourceWatch(lcm::LCM& lcm, const Channels& channels, int64_t own_id,
                                       std::function<void(int64_t)> on_foreign)
    : lcm_(lcm), own_id_(own_id), on_foreign_(std::move(on_foreign)) {
  subscriptions_[0] = lcm_.subscribe(channels.command, &ForeignSourceWatch::on_command, this);
  subscriptions_[1] = lcm_.subscribe(channels.status, &ForeignSourceWatch::on_status, this);
  // Every foreign message is counted, a burst of them too (LCM's default queue is 30).
  for (lcm::Subscription* s : subscriptions_) s->setQueueCapacity(kQueueCapacity);
}

ForeignSourceWatch::~ForeignSourceWatch() {
  for (lcm::Subscription* s : subscriptions_) {
    if (s != nullptr) lcm_.unsubscribe(s);
  }
}

void ForeignSourceWatch::check(const lcm::ReceiveBuffer* rbuf, int64_t fingerprint) {
  int64_t id = 0;
  if (!peek_instance_id(rbuf->data, rbuf->data_size, fingerprint, id)) {
    on_foreign_(0);  // not of this build: nobody else may publish here
  } else if (id != own_id_) {
    on_foreign_(id);
  }
}

void ForeignSourceWatch::on_command(const lcm::ReceiveBuffer* rbuf, const std::string&) {
  check(rbuf, command_t::getHash());
}

void ForeignSourceWatch::on_status(const lcm::ReceiveBuffer* rbuf, const std::string&) {
  check(rbuf, status_t::getHash());
}

namespace {

// LCM's udpm datagrams (big-endian): a whole message is "LC02", a sequence number, the
// channel and its NUL, then the payload; a fragment is "LC03", the sequence number, the
// message's size, the fragment's offset, its number and the count (16 bits each), and the
// first fragment only then has the channel and its NUL before its part of the payload.
constexpr uint32_t kMagicShort = 0x4c433032, kMagicLong = 0x4c433033;
constexpr uint32_t kShortHeader = 8, kLongHeader = 20, kFragmentNumberAt = 16;
constexpr uint32_t kPeekedBytes = 32;  // fingerprint, utime, seq, instance id
// A socket filter sees a UDP datagram from its UDP header on.
constexpr uint32_t kUdpHeader = 8;

uint32_t read_big_endian_uint32(const uint8_t* p) {
  return (static_cast<uint32_t>(p[0]) << 24) | (static_cast<uint32_t>(p[1]) << 16) | (static_cast<uint32_t>(p[2]) << 8) |
         static_cast<uint32_t>(p[3]);
}

// A classic BPF program with forward labels: every conditional jump skips one
// unconditional jump (whose offset has 32 bits), so no program is too long to jump over.
class FilterAssembler {
 public:
  int label() {
    at_.push_back(-1);
    return static_cast<int>(at_.size()) - 1;
  }
  void bind(int l) { at_[static_cast<std::size_t>(l)] = static_cast<int>(code_.size()); }
  void load_word(uint32_t at) { code_.push_back(BPF_STMT(BPF_LD | BPF_W | BPF_ABS, at)); }
  void load_half(uint32_t at) { code_.push_back(BPF_STMT(BPF_LD | BPF_H | BPF_ABS, at)); }
  void load_byte(uint32_t at) { code_.push_back(BPF_STMT(BPF_LD | BPF_B | BPF_ABS, at)); }
  void load_length() { code_.push_back(BPF_STMT(BPF_LD | BPF_W | BPF_LEN, 0)); }
  void ret(uint32_t k) { code_.push_back(BPF_STMT(BPF_RET | BPF_K, k)); }
  void go(int l) {
    jumps_.emplace_back(code_.size(), l);
    code_.push_back(BPF_STMT(BPF_JMP | BPF_JA, 0));
  }
  void if_equal_go(uint32_t k, int l) {
    code_.push_back(BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, k, 0, 1));
    go(l);
  }
  void unless_equal_go(uint32_t k, int l) {
    code_.push_back(BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, k, 1, 0));
    go(l);
  }
  void if_below_go(uint32_t k, int l) {
    code_.push_back(BPF_JUMP(BPF_JMP | BPF_JGE | BPF_K, k, 1, 0));
    go(l);
  }
  std::vector<sock_filter> finish() {
    for (const auto& [i, l] : jumps_) code_[i].k = static_cast<uint32_t>(at_[static_cast<std::size_t>(l)] - static_cast<int>(i) - 1);
    return code_;
  }

 private:
  std::vector<sock_filter> code_;
  std::vector<int> at_;
  std::vector<std::pair<std::size_t, int>> jumps_;
};

// Goes to `mismatch` unless the bytes at `at` are `text` and its NUL.
void match_channel(FilterAssembler& a, uint32_t at, const std::string& text, int mismatch) {
  std::string bytes = text;
  bytes.push_back('\0');
  const auto* b = reinterpret_cast<const uint8_t*>(bytes.data());
  std::size_t i = 0;
  for (; i + 4 <= bytes.size(); i += 4) {
    a.load_word(at + static_cast<uint32_t>(i));
    a.unless_equal_go(read_big_endian_uint32(b + i), mismatch);
  }
  if (i + 2 <= bytes.size()) {
    a.load_half(at + static_cast<uint32_t>(i));
    a.unless_equal_go((static_cast<uint32_t>(b[i]) << 8) | b[i + 1], mismatch);
    i += 2;
  }
  if (i < bytes.size()) {
    a.load_byte(at + static_cast<uint32_t>(i));
    a.unless_equal_go(b[i], mismatch);
  }
}

// The payload at `at`: dropped when it is of the type `fingerprint` and carries `own_id`;
// kept otherwise (one too short to tell is kept: the watch judges it).
void drop_if_own(FilterAssembler& a, uint32_t at, int64_t fingerprint, int64_t own_id, int keep) {
  const auto fp = static_cast<uint64_t>(fingerprint), id = static_cast<uint64_t>(own_id);
  a.load_length();
  a.if_below_go(at + kPeekedBytes, keep);
  a.load_word(at);
  a.unless_equal_go(static_cast<uint32_t>(fp >> 32), keep);
  a.load_word(at + 4);
  a.unless_equal_go(static_cast<uint32_t>(fp), keep);
  a.load_word(at + 24);
  a.unless_equal_go(static_cast<uint32_t>(id >> 32), keep);
  a.load_word(at + 28);
  a.unless_equal_go(static_cast<uint32_t>(id), keep);
  a.ret(0);
}

// Drops our own command_t on the command channel and status_t on the status channel (a
// whole message, or the first fragment of one: LCM never completes the rest); keeps every
// other datagram whole. Any load past the datagram's end would drop it, so only a
// datagram long enough to hold the channel name is compared with it, and only one long
// enough for the peeked bytes is read there.
std::vector<sock_filter> own_messages_filter(const Channels& channels, int64_t own_id) {
  FilterAssembler a;
  const int whole = a.label(), fragment = a.label(), keep = a.label();
  const std::pair<const std::string*, int64_t> watched[] = {{&channels.command, command_t::getHash()},
                                                            {&channels.status, status_t::getHash()}};
  a.load_length();
  a.if_below_go(kUdpHeader + kLongHeader, keep);
  a.load_word(kUdpHeader);
  a.if_equal_go(kMagicShort, whole);
  a.if_equal_go(kMagicLong, fragment);
  a.go(keep);
  for (const auto& [header, start] : {std::pair<uint32_t, int>{kShortHeader, whole}, {kLongHeader, fragment}}) {
    a.bind(start);
    if (header == kLongHeader) {
      a.load_half(kUdpHeader + kFragmentNumberAt);
      a.unless_equal_go(0, keep);  // a later fragment
    }
    for (const auto& [channel, fingerprint] : watched) {
      const int next = a.label();
      const uint32_t payload = kUdpHeader + header + static_cast<uint32_t>(channel->size()) + 1;
      a.load_length();
      a.if_below_go(payload, next);
      match_channel(a, kUdpHeader + header, *channel, next);
      drop_if_own(a, payload, fingerprint, own_id, keep);
      a.bind(next);
    }
    a.go(keep);
  }
  a.bind(keep);
  a.ret(0xFFFFFFFFu);
  return a.finish();
}

// The sockets of this process bound to `group`:`port` (UDP, IPv4).
std::vector<int> sockets_bound_to(const in_addr& group, uint16_t port) {
  std::vector<int> found;
  DIR* fds = opendir("/proc/self/fd");
  if (fds == nullptr) return found;
  while (const dirent* entry = readdir(fds)) {
    const int fd = std::atoi(entry->d_name);
    if (entry->d_name[0] < '0' || entry->d_name[0] > '9' || fd == dirfd(fds)) continue;
    int type = 0;
    socklen_t type_size = sizeof type;
    sockaddr_in bound{};
    socklen_t bound_size = sizeof bound;
    if (getsockopt(fd, SOL_SOCKET, SO_TYPE, &type, &type_size) == 0 && type == SOCK_DGRAM &&
        getsockname(fd, reinterpret_cast<sockaddr*>(&bound), &bound_size) == 0 && bound.sin_family == AF_INET &&
        bound.sin_port == htons(port) && bound.sin_addr.s_addr == group.s_addr) {
      found.push_back(fd);
    }
  }
  closedir(fds);
  return found;
}

}  // namespace

std::string drop_own_messages(lcm::LCM& lcm, const std::string& url, const Channels& channels, int64_t own_id) {
  // udpm://GROUP:PORT?options, as check_lcm_url accepts it.
  if (url.rfind("udpm://", 0) != 0) return "\"" + url + "\" is not a udpm:// URL";
  std::string rest = url.substr(7);
  rest.resize(std::min(rest.size(), rest.find('?')));
  const std::size_t colon = rest.rfind(':');
  in_addr group{};
  if (colon == std::string::npos || inet_pton(AF_INET, rest.substr(0, colon).c_str(), &group) != 1) {
    return "\"" + url + "\" is not udpm://GROUP:PORT";
  }
  const auto port = static_cast<uint16_t>(std::atoi(rest.c_str() + colon + 1));
  const std::vector<int> before = sockets_bound_to(group, port);
  if (lcm.getFileno() < 0) return "LCM on \"" + url + "\" could not set up its receiving";
  std::vector<int> fresh;
  for (const int fd : sockets_bound_to(group, port)) {
    if (std::find(before.begin(), before.end(), fd) == before.end()) fresh.push_back(fd);
  }
  if (fresh.size() != 1) {
    return "LCM's receive socket on \"" + url + "\" was not found (" + std::to_string(fresh.size()) +
           " new sockets bound to its group and port)";
  }
  std::vector<sock_filter> code = own_messages_filter(channels, own_id);
  const sock_fprog program{static_cast<unsigned short>(code.size()), code.data()};
  if (setsockopt(fresh.front(), SOL_SOCKET, SO_ATTACH_FILTER, &program, sizeof program) != 0) {
    return "SO_ATTACH_FILTER on LCM's receive socket on \"" + url + "\" failed: " + std::strerror(errno);
  }
  return "";
}

namespace {

int64_t wall_clock_us() {
  return std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

}  // namespace

ConfigService::ConfigService(lcm::LCM& lcm, const Channels& channels, ControlLoop& loop, const ProcessConfig& config,
                             int64_t instance_id, MessageAuth& auth)
    : lcm_(lcm),
      channels_(channels),
      loop_(loop),
      live_(config),
      instance_id_(instance_id),
      auth_(auth),
      publisher_(lcm, auth, 65536) {
  loop_.set_config_hash(live_.sha256());
  subscription_ = lcm_.subscribe(channels_.config_set, &ConfigService::on_set, this);
}

ConfigService::~ConfigService() {
  if (subscription_ != nullptr) lcm_.unsubscribe(subscription_);
}

void ConfigService::publish() {
  config_t m;
  m.utime = wall_clock_us();
  m.seq = ++published_;
  m.instance_id = instance_id_;
  m.source = live_.config().controller.source;
  m.text = live_.text();
  m.sha256 = live_.sha256();
  m.changes = live_.accepted();
  m.change = live_.last_change();
  publisher_.publish(channels_.config, m);
}

void ConfigService::answer(int64_t seq, bool accepted, const std::string& reason) {
  config_answer_t m;
  m.utime = wall_clock_us();
  m.seq = seq;
  m.instance_id = instance_id_;
  m.accepted = accepted ? 1 : 0;
  m.reason = reason;
  m.sha256 = live_.sha256();
  m.accepted_changes = live_.accepted();
  m.refused_changes = live_.refused();
  publisher_.publish(channels_.config_answer, m);
}

void ConfigService::on_set(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
  if (auth_.check(channel, 0, rbuf->data, rbuf->data_size) != MessageAuth::Verdict::kValid) return;  // counted there
  if (set_msg_.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) {
    live_.count_refused();  // no seq to answer: counted
    loop_.count_refused_change();
    return;
  }
  const std::string source = channels_.config_set + " seq " + std::to_string(set_msg_.seq);
  LiveConfig::Proposal proposal = live_.propose(set_msg_.assignments, source);
  if (proposal.accepted && !loop_.offer_change(*proposal.law, proposal.sha256)) {
    proposal.accepted = false;
    proposal.reason = source + ": the previous change has not been taken by a control step yet (no sample has come "
                               "since): send this one again once samples flow";
  }
  if (!proposal.accepted) {
    live_.count_refused();
    loop_.count_refused_change();
    answer(set_msg_.seq, false, proposal.reason);
    return;
  }
  live_.commit(std::move(proposal), set_msg_.assignments);
  answer(set_msg_.seq, true, "");
  publish();
}

ControllerInputs::ControllerInputs(lcm::LCM& lcm, const Channels& channels, Handlers handlers, MessageAuth& auth,
                                   bool unsigned_estop)
    : lcm_(lcm),
      handlers_(std::move(handlers)),
      auth_(auth),
      unsigned_estop_(unsigned_estop),
      trajectory_msg_(std::make_unique<trajectory_t>()),
      trajectory_(std::make_unique<TrajectoryRequest>()) {
  subscriptions_[0] = lcm_.subscribe(channels.sensor, &ControllerInputs::on_sensor, this);
  subscriptions_[1] = lcm_.subscribe(channels.request, &ControllerInputs::on_request, this);
  subscriptions_[2] = lcm_.subscribe(channels.trajectory, &ControllerInputs::on_trajectory, this);
  // Only the newest sample matters; a deep queue would only add latency.
  subscriptions_[0]->setQueueCapacity(4);
  // A stop must never be lost in LCM's own queue (30 by default) behind a flood of
  // requests: they are handled in microseconds, so a deep queue costs no latency.
  subscriptions_[1]->setQueueCapacity(kRequestQueueCapacity);
  // Nor a refused trajectory uncounted (each is 10 kB: at most 10 MB wait).
  subscriptions_[2]->setQueueCapacity(kTrajectoryQueueCapacity);
}

ControllerInputs::~ControllerInputs() {
  for (lcm::Subscription* s : subscriptions_) {
    if (s != nullptr) lcm_.unsubscribe(s);
  }
}

// Channel slots of the controller's verified inputs (ConfigService's config_set_t is slot 0
// of the same MessageAuth: a sender's counters are tracked per slot).
namespace {
constexpr int kSensorSlot = 1, kRequestSlot = 2, kTrajectorySlot = 3;
}  // namespace

void ControllerInputs::on_sensor(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
  if (auth_.check(channel, kSensorSlot, rbuf->data, rbuf->data_size) != MessageAuth::Verdict::kValid) return;
  // sensor_t is fixed-size: decoding into the member allocates nothing.
  if (sensor_msg_.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) {
    handlers_.decode_failure(channel);
    return;
  }
  handlers_.sensor(from_lcm(sensor_msg_));
}

void ControllerInputs::on_request(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
  const MessageAuth::Verdict verdict = auth_.verify(channel, kRequestSlot, static_cast<const uint8_t*>(rbuf->data),
                                                    rbuf->data_size, MessageAuth::wall_clock_us());
  if (verdict != MessageAuth::Verdict::kValid && !(verdict == MessageAuth::Verdict::kUnsigned && unsigned_estop_)) {
    auth_.count(verdict);
    return;
  }
  if (request_msg_.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) {
    handlers_.decode_failure(channel);
    return;
  }
  if (verdict != MessageAuth::Verdict::kValid && request_msg_.action != request_t::ESTOP) {
    auth_.count(verdict);  // unsigned, and not the ESTOP the configuration lets through
    return;
  }
  handlers_.request(from_lcm(request_msg_));
}

void ControllerInputs::on_trajectory(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
  if (auth_.check(channel, kTrajectorySlot, rbuf->data, rbuf->data_size) != MessageAuth::Verdict::kValid) return;
  if (trajectory_msg_->decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) {
    handlers_.decode_failure(channel);
    return;
  }
  from_lcm(*trajectory_msg_, *trajectory_);
  handlers_.trajectory(*trajectory_);
}

}  // namespace amsmc
