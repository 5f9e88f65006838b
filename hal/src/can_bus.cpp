#include "hullcap/hal/can_bus.hpp"

#include <fcntl.h>
#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <utility>

#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/file_io.hpp"

namespace hullcap::hal {
namespace {

std::uint64_t realtime_us() { return static_cast<std::uint64_t>(realtime_ns() / 1000); }
std::uint64_t monotonic_ms() { return static_cast<std::uint64_t>(monotonic_ns() / 1000000); }

Error errno_error(const std::string& source, const char* what, int err) {
  return make_error(source, "", std::string(what) + ": " + std::strerror(err));
}

// CanFrame <-> the kernel's struct canfd_frame (a classic struct can_frame
// is its first CAN_MTU bytes with can_dlc in place of len).
int to_kernel(const CanFrame& f, canfd_frame& k) {
  std::memset(&k, 0, sizeof k);
  canid_t id = f.id & (f.extended() ? CAN_EFF_MASK : CAN_SFF_MASK);
  if (f.extended()) id |= CAN_EFF_FLAG;
  if (f.flags & can::kFlagRtr) id |= CAN_RTR_FLAG;
  if (f.error()) id = (f.id & CAN_ERR_MASK) | CAN_ERR_FLAG;
  k.can_id = id;
  if (f.fd()) {
    k.len = static_cast<__u8>(can::fd_round_up(f.len));
    if (f.flags & can::kFlagBrs) k.flags |= CANFD_BRS;
    std::memcpy(k.data, f.data.data(), f.len > 64 ? 64 : f.len);
    return CANFD_MTU;
  }
  k.len = f.len > 8 ? 8 : f.len;
  std::memcpy(k.data, f.data.data(), k.len);
  return CAN_MTU;
}

void from_kernel(const canfd_frame& k, int nbytes, CanFrame& f) {
  f = CanFrame{};
  if (k.can_id & CAN_ERR_FLAG) {
    f.flags |= can::kFlagError;
    f.id = k.can_id & CAN_ERR_MASK;
  } else if (k.can_id & CAN_EFF_FLAG) {
    f.flags |= can::kFlagExtended;
    f.id = k.can_id & CAN_EFF_MASK;
  } else {
    f.id = k.can_id & CAN_SFF_MASK;
  }
  if (k.can_id & CAN_RTR_FLAG) f.flags |= can::kFlagRtr;
  if (nbytes == CANFD_MTU) {
    f.flags |= can::kFlagFd;
    if (k.flags & CANFD_BRS) f.flags |= can::kFlagBrs;
    f.len = k.len > 64 ? 64 : k.len;
  } else {
    f.len = k.len > 8 ? 8 : k.len;
  }
  std::memcpy(f.data.data(), k.data, f.len);
}

// The frame read/write code shared by SocketCAN and the socketpair
// transport: the descriptor is either a PF_CAN raw socket or one end of an
// AF_UNIX SOCK_SEQPACKET pair carrying the same struct can(fd)_frame bytes.
class FdCanBus final : public CanBus {
 public:
  enum class Kind { kSocketCan, kSocketPair };

  FdCanBus(Kind kind, std::string iface, CanBusOptions options, int fd)
      : kind_(kind), iface_(std::move(iface)), options_(options), fd_(fd) {}
  ~FdCanBus() override {
    if (fd_ >= 0) ::close(fd_);
  }

  int send_cycle(std::span<const CanFrame> frames) override {
    if (frames.empty()) return 0;
    // The interface may be back before the owner's next poll_events() (a
    // slow processing turn): try the reopen here too, so that no cycle is
    // dropped once the interface is up again (emulated board, vcan0 down/up).
    if (state_ == BusState::kDown && kind_ == Kind::kSocketCan) reopen_if_due();
    if (state_ == BusState::kDown || state_ == BusState::kBusOff || fd_ < 0) {
      drop(frames.size());
      return state_ == BusState::kBusOff ? -ENETDOWN : -ENETDOWN;
    }
    size_t sent = 0;
    for (const CanFrame& f : frames) {
      canfd_frame k;
      const int mtu = to_kernel(f, k);
      if (mtu == CANFD_MTU && !options_.fd) {
        ++counters_.tx_errors;
        drop(frames.size() - sent);
        return -EINVAL;
      }
      int r = write_frame(k, mtu);
      if (r == -EAGAIN || r == -ENOBUFS) {
        ++counters_.tx_enobufs;
        // Wait a little for queue room; if there is none, the cycle is
        // stale by the time it could go: drop the rest of it.
        pollfd p{fd_, POLLOUT, 0};
        if (::poll(&p, 1, options_.tx_wait_ms) > 0 && (p.revents & POLLOUT)) r = write_frame(k, mtu);
      }
      // A raw socket keeps the interface's going down as a pending error
      // (sk_err) and reports it once, on the next send, even when the
      // interface is up again by then: one retry tells the two apart
      // (emulated board: a cycle after vcan0 down/up was dropped by it).
      if (r == -ENETDOWN && kind_ == Kind::kSocketCan) r = write_frame(k, mtu);
      if (r < 0) {
        if (r == -ENETDOWN || r == -ENODEV || r == -ENXIO || r == -EPIPE || r == -ECONNRESET) {
          go_down();
        } else if (r != -EAGAIN && r != -ENOBUFS) {
          ++counters_.tx_errors;
        }
        drop(frames.size() - sent);
        return sent > 0 ? static_cast<int>(sent) : r;
      }
      ++counters_.tx_frames;
      ++sent;
    }
    ++counters_.tx_cycles;
    return static_cast<int>(sent);
  }

  int receive(CanFrame& out, int timeout_ms) override {
    if (ring_count_ > 0) {
      out = ring_[ring_head_];
      ring_head_ = (ring_head_ + 1) % kRing;
      --ring_count_;
      return 1;
    }
    if (fd_ < 0) return -ENETDOWN;
    std::uint64_t deadline = timeout_ms > 0 ? monotonic_ms() + static_cast<std::uint64_t>(timeout_ms) : 0;
    for (;;) {
      CanFrame f;
      int r = read_frame(f);
      if (r == 1) {
        if (f.error()) continue;  // handled inside read_frame
        out = f;
        return 1;
      }
      if (r < 0 && r != -EAGAIN) return r;
      // nothing pending
      if (timeout_ms == 0) return 0;
      int wait = -1;
      if (timeout_ms > 0) {
        const std::uint64_t now = monotonic_ms();
        if (now >= deadline) return 0;
        wait = static_cast<int>(deadline - now);
      }
      pollfd p{fd_, POLLIN, 0};
      const int pr = ::poll(&p, 1, wait);
      if (pr == 0) return 0;
      if (pr < 0 && errno != EINTR) return -errno;
    }
  }

  void poll_events() override {
    // Drain what is pending: error frames update the state, data frames
    // wait in the ring for receive().
    while (fd_ >= 0 && ring_count_ < kRing) {
      CanFrame f;
      const int r = read_frame(f);
      if (r != 1) break;
      if (f.error()) continue;
      ring_[(ring_head_ + ring_count_) % kRing] = f;
      ++ring_count_;
    }
    if (state_ == BusState::kDown && kind_ == Kind::kSocketCan) reopen_if_due();
  }

  // At most one reopen attempt every 200 ms while the interface is down.
  void reopen_if_due() {
    const std::uint64_t now = monotonic_ms();
    if (now - last_reopen_ms_ >= 200) {
      last_reopen_ms_ = now;
      try_reopen();
    }
  }

  BusState state() const override { return state_; }
  const CanCounters& counters() const override { return counters_; }
  std::string name() const override {
    return (kind_ == Kind::kSocketCan ? "socketcan:" : "socketpair:") + iface_;
  }
  int fd() const override { return fd_; }

  Status open_socket() {
    int s = ::socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_RAW);
    if (s < 0) return errno_error(iface_, "cannot create a CAN socket", errno);
    auto fail = [&](const char* what) {
      const int e = errno;
      ::close(s);
      return errno_error(iface_, what, e);
    };
    if (options_.fd) {
      int on = 1;
      if (::setsockopt(s, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &on, sizeof on) != 0) return fail("CAN FD not supported");
    }
    can_err_mask_t err_mask = CAN_ERR_TX_TIMEOUT | CAN_ERR_BUSOFF | CAN_ERR_CRTL | CAN_ERR_RESTARTED | CAN_ERR_ACK |
                              CAN_ERR_BUSERROR | CAN_ERR_PROT;
    if (::setsockopt(s, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof err_mask) != 0)
      return fail("cannot subscribe to error frames");
    if (!options_.receive_all) {
      if (options_.rx_filter_id != 0) {
        can_filter flt{options_.rx_filter_id, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG};
        if (::setsockopt(s, SOL_CAN_RAW, CAN_RAW_FILTER, &flt, sizeof flt) != 0) return fail("cannot set the filter");
      } else if (::setsockopt(s, SOL_CAN_RAW, CAN_RAW_FILTER, nullptr, 0) != 0) {
        return fail("cannot drop the receive list");
      }
    }
    if (options_.receive_own) {
      int on = 1;
      if (::setsockopt(s, SOL_CAN_RAW, CAN_RAW_RECV_OWN_MSGS, &on, sizeof on) != 0)
        return fail("cannot enable own messages");
    }
    int on = 1;
    ::setsockopt(s, SOL_SOCKET, SO_TIMESTAMP, &on, sizeof on);  // best effort
    if (iface_.size() >= IFNAMSIZ) {
      ::close(s);
      return make_error(iface_, "", "interface name too long");
    }
    ifreq ifr{};
    std::strncpy(ifr.ifr_name, iface_.c_str(), IFNAMSIZ - 1);
    if (::ioctl(s, SIOCGIFINDEX, &ifr) != 0) return fail("no such CAN interface");
    sockaddr_can addr{};
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (::bind(s, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) return fail("cannot bind");
    if (::ioctl(s, SIOCGIFFLAGS, &ifr) == 0 && !(ifr.ifr_flags & IFF_UP)) state_ = BusState::kDown;
    if (options_.fd) {
      ifreq mtu{};
      std::strncpy(mtu.ifr_name, iface_.c_str(), IFNAMSIZ - 1);
      if (::ioctl(s, SIOCGIFMTU, &mtu) == 0 && mtu.ifr_mtu != CANFD_MTU) {
        ::close(s);
        return make_error(iface_, "", "interface is not CAN FD capable (mtu " + std::to_string(mtu.ifr_mtu) + ")");
      }
    }
    if (fd_ >= 0) ::close(fd_);
    fd_ = s;
    return {};
  }

  int inject_error(std::uint32_t error_class, std::span<const std::uint8_t, 8> data) {
    if (kind_ != Kind::kSocketPair) return -EINVAL;
    canfd_frame k{};
    k.can_id = (error_class & CAN_ERR_MASK) | CAN_ERR_FLAG;
    k.len = CAN_ERR_DLC;
    std::memcpy(k.data, data.data(), 8);
    return write_frame(k, CAN_MTU);
  }

 private:
  static constexpr size_t kRing = 64;

  void drop(size_t frames) {
    ++counters_.tx_dropped_cycles;
    counters_.tx_dropped_frames += frames;
  }

  void go_down() {
    if (state_ != BusState::kDown) state_ = BusState::kDown;
  }

  void recovered() {
    if (state_ == BusState::kBusOff || state_ == BusState::kDown) ++counters_.recoveries;
    state_ = BusState::kActive;
  }

  int write_frame(const canfd_frame& k, int mtu) {
    for (;;) {
      const ssize_t n = ::send(fd_, &k, static_cast<size_t>(mtu), MSG_DONTWAIT | MSG_NOSIGNAL);
      if (n == mtu) return 0;
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) return -errno;
      return -EIO;  // short write: not possible on these sockets
    }
  }

  // 1 = a frame (error frames already handled), -EAGAIN none, -errno.
  int read_frame(CanFrame& f) {
    canfd_frame k{};
    iovec iov{&k, sizeof k};
    alignas(cmsghdr) char control[CMSG_SPACE(sizeof(timeval))];
    msghdr msg{};
    msg.msg_iov = &iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control;
    msg.msg_controllen = sizeof control;
    ssize_t n;
    do {
      n = ::recvmsg(fd_, &msg, MSG_DONTWAIT);
    } while (n < 0 && errno == EINTR);
    if (n < 0) {
      const int e = errno;
      if (e == EAGAIN || e == EWOULDBLOCK) return -EAGAIN;
      if (e == ENETDOWN || e == ENODEV || e == ENXIO || e == ECONNRESET) go_down();
      return -e;
    }
    if (n == 0) {
      if (kind_ == Kind::kSocketPair) go_down();  // the peer closed
      return -EPIPE;
    }
    if (n != CAN_MTU && n != CANFD_MTU) return -EAGAIN;  // not a CAN frame: ignore
    from_kernel(k, static_cast<int>(n), f);
    f.timestamp_us = 0;
    for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c; c = CMSG_NXTHDR(&msg, c)) {
      if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_TIMESTAMP) {
        timeval tv;
        std::memcpy(&tv, CMSG_DATA(c), sizeof tv);
        f.timestamp_us = static_cast<std::uint64_t>(tv.tv_sec) * 1000000u + static_cast<std::uint64_t>(tv.tv_usec);
      }
    }
    if (f.timestamp_us == 0) f.timestamp_us = realtime_us();
    if (f.error()) {
      handle_error(f);
    } else {
      ++counters_.rx_frames;
      // Traffic from the bus: if we were bus-off, the controller is back.
      if (state_ == BusState::kBusOff) recovered();
    }
    return 1;
  }

  void handle_error(const CanFrame& f) {
    ++counters_.rx_error_frames;
    const std::uint32_t cls = f.id;
    if (cls & CAN_ERR_BUSOFF) {
      if (state_ != BusState::kBusOff) ++counters_.bus_off_events;
      state_ = BusState::kBusOff;
      return;
    }
    if (cls & CAN_ERR_RESTARTED) {
      recovered();
      return;
    }
    if (cls & CAN_ERR_CRTL) {
      const std::uint8_t c = f.data[1];
      if (c & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)) {
        if (state_ != BusState::kBusOff) state_ = BusState::kPassive;
      } else if (c & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)) {
        if (state_ != BusState::kBusOff) state_ = BusState::kWarning;
      } else if (c & CAN_ERR_CRTL_ACTIVE) {
        recovered();
      }
    }
  }

  void try_reopen() {
    // The interface went down or away: reopen by name; it counts as
    // recovered once the interface exists and is up again.
    const int old = fd_;
    fd_ = -1;
    const BusState before = state_;
    state_ = BusState::kActive;
    Status st = open_socket();
    if (!st) {
      fd_ = old;
      state_ = before;
      return;
    }
    if (old >= 0) ::close(old);
    // Counted once the interface is back and up (while it stays down the
    // fresh socket is kept, and the next attempt checks again).
    if (state_ == BusState::kActive) {
      ++counters_.reopens;
      ++counters_.recoveries;
    }
  }

  Kind kind_;
  std::string iface_;
  CanBusOptions options_;
  int fd_ = -1;
  BusState state_ = BusState::kActive;
  CanCounters counters_;
  std::uint64_t last_reopen_ms_ = 0;
  std::array<CanFrame, kRing> ring_{};
  size_t ring_head_ = 0, ring_count_ = 0;
};

class CandumpLogBus final : public CanBus {
 public:
  CandumpLogBus(std::string path, std::string iface, int fd) : path_(std::move(path)), iface_(std::move(iface)), fd_(fd) {}
  ~CandumpLogBus() override {
    if (fd_ >= 0) {
      ::fsync(fd_);
      ::close(fd_);
    }
  }
  int send_cycle(std::span<const CanFrame> frames) override {
    // One write per cycle so that a reader never sees half a line of it.
    char buf[16 * 200];
    size_t used = 0;
    size_t done = 0;
    const std::uint64_t now = realtime_us();
    for (const CanFrame& f0 : frames) {
      CanFrame f = f0;
      if (f.timestamp_us == 0) f.timestamp_us = now;
      if (sizeof buf - used < 200) {
        if (!flush(buf, used)) return fail(frames.size() - done);
        used = 0;
      }
      const int n = can::format_candump_line(f, iface_, buf + used, sizeof buf - used);
      if (n < 0) return fail(frames.size() - done);
      used += static_cast<size_t>(n);
      buf[used++] = '\n';
      ++done;
    }
    if (!flush(buf, used)) return fail(frames.size());
    counters_.tx_frames += frames.size();
    ++counters_.tx_cycles;
    return static_cast<int>(frames.size());
  }
  int receive(CanFrame&, int) override { return 0; }
  void poll_events() override {}
  BusState state() const override { return BusState::kActive; }
  const CanCounters& counters() const override { return counters_; }
  std::string name() const override { return "log:" + path_; }

 private:
  bool flush(const char* p, size_t n) {
    while (n > 0) {
      const ssize_t w = ::write(fd_, p, n);
      if (w < 0) {
        if (errno == EINTR) continue;
        return false;
      }
      p += w;
      n -= static_cast<size_t>(w);
    }
    return true;
  }
  int fail(size_t frames) {
    ++counters_.tx_errors;
    ++counters_.tx_dropped_cycles;
    counters_.tx_dropped_frames += frames;
    return -EIO;
  }
  std::string path_, iface_;
  int fd_;
  CanCounters counters_;
};

class TeeBus final : public CanBus {
 public:
  TeeBus(std::unique_ptr<CanBus> a, std::unique_ptr<CanBus> b) : a_(std::move(a)), b_(std::move(b)) {}
  int send_cycle(std::span<const CanFrame> frames) override {
    b_->send_cycle(frames);
    return a_->send_cycle(frames);
  }
  int receive(CanFrame& out, int timeout_ms) override { return a_->receive(out, timeout_ms); }
  void poll_events() override {
    a_->poll_events();
    b_->poll_events();
  }
  BusState state() const override { return a_->state(); }
  const CanCounters& counters() const override { return a_->counters(); }
  std::string name() const override { return a_->name() + "+" + b_->name(); }
  int fd() const override { return a_->fd(); }

 private:
  std::unique_ptr<CanBus> a_, b_;
};

}  // namespace

const char* bus_state_name(BusState s) {
  switch (s) {
    case BusState::kActive: return "error-active";
    case BusState::kWarning: return "error-warning";
    case BusState::kPassive: return "error-passive";
    case BusState::kBusOff: return "bus-off";
    case BusState::kDown: return "down";
  }
  return "unknown";
}

Result<std::unique_ptr<CanBus>> open_socketcan(const std::string& iface, const CanBusOptions& options) {
  auto bus = std::make_unique<FdCanBus>(FdCanBus::Kind::kSocketCan, iface, options, -1);
  if (Status st = bus->open_socket(); !st) return st.error();
  return std::unique_ptr<CanBus>(std::move(bus));
}

Result<std::unique_ptr<CanBus>> open_candump_log(const std::string& path, const std::string& iface_name, bool truncate) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC | (truncate ? O_TRUNC : O_APPEND), 0644);
  if (fd < 0) return errno_error(path, "cannot open the CAN log", errno);
  return std::unique_ptr<CanBus>(std::make_unique<CandumpLogBus>(path, iface_name, fd));
}

Result<CanBusPair> open_socketpair(const CanBusOptions& options, int sndbuf_bytes) {
  int sv[2];
  if (::socketpair(AF_UNIX, SOCK_SEQPACKET | SOCK_NONBLOCK | SOCK_CLOEXEC, 0, sv) != 0)
    return errno_error("socketpair", "cannot create", errno);
  for (int s : sv) {
    ::setsockopt(s, SOL_SOCKET, SO_SNDBUF, &sndbuf_bytes, sizeof sndbuf_bytes);
    int on = 1;
    ::setsockopt(s, SOL_SOCKET, SO_TIMESTAMP, &on, sizeof on);
  }
  CanBusPair pair;
  pair.a = std::make_unique<FdCanBus>(FdCanBus::Kind::kSocketPair, "a", options, sv[0]);
  pair.b = std::make_unique<FdCanBus>(FdCanBus::Kind::kSocketPair, "b", options, sv[1]);
  return pair;
}

int inject_error_frame(CanBus& endpoint, std::uint32_t error_class, std::span<const std::uint8_t, 8> data) {
  auto* bus = dynamic_cast<FdCanBus*>(&endpoint);
  if (!bus) return -EINVAL;
  return bus->inject_error(error_class, data);
}

std::unique_ptr<CanBus> open_tee(std::unique_ptr<CanBus> primary, std::unique_ptr<CanBus> secondary) {
  return std::make_unique<TeeBus>(std::move(primary), std::move(secondary));
}

Result<std::vector<CanFrame>> read_candump_log(const std::string& path) {
  auto text = read_file(path);
  if (!text) return text.error();
  std::vector<CanFrame> frames;
  std::string_view all = *text;
  long line_no = 0;
  size_t pos = 0;
  while (pos < all.size()) {
    size_t nl = all.find('\n', pos);
    if (nl == std::string_view::npos) nl = all.size();
    std::string_view line = all.substr(pos, nl - pos);
    pos = nl + 1;
    ++line_no;
    if (can::candump_line_is_blank(line)) continue;
    auto f = can::parse_candump_line(line, path, line_no);
    if (!f) return f.error();
    frames.push_back(*f);
  }
  return frames;
}

}  // namespace hullcap::hal
