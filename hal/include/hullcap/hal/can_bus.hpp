#pragma once
// CAN transports. One small interface (AP_HAL style), three backends:
//   - SocketCAN raw (open_socketcan("can0" | "vcan0", options)): non-blocking
//     socket + poll; a cycle that cannot be queued (ENOBUFS / EAGAIN after a
//     short POLLOUT wait) is dropped as a whole and counted; error frames
//     subscribed (CAN_RAW_ERR_FILTER) and decoded into BusState; bus-off
//     reported and recovered (CAN_ERR_RESTARTED, or traffic again); interface
//     down / removed detected and the socket reopened; CAN FD when asked.
//   - candump `-l` log writer (open_candump_log(path, "can0")): every sent
//     frame becomes a can-utils log line; receive() returns nothing.
//   - socketpair test transport (open_socketpair()): two connected endpoints
//     over AF_UNIX SOCK_SEQPACKET that run the very same struct can_frame /
//     canfd_frame read/write code as SocketCAN (error frames injected by the
//     peer exercise the same error decoding).
//   - fan-out (open_tee(a, b)): send to both (hullcapd: bus + log).
//
// Usage (firmware):
//   auto bus = hal::open_socketcan("can0", {.fd = false});
//   if (!bus) { LOG(...) << bus.error().text(); }
//   (*bus)->send_cycle(frames);        // never blocks longer than tx_wait_ms
//   hal::CanFrame rx;
//   while ((*bus)->receive(rx, 0) > 0) { ... SYNC ... }
//   (*bus)->poll_events();             // error frames, reopen when down
// No exceptions; negative errno or Status.

#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "hullcap/core/can_protocol.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::hal {

using can::CanFrame;

enum class BusState : std::uint8_t {
  kActive,       // error active: all well
  kWarning,      // error counters above 96
  kPassive,      // error passive
  kBusOff,       // controller off the bus (until restarted)
  kDown,         // interface down or gone; reopening
};
const char* bus_state_name(BusState s);

struct CanCounters {
  std::uint64_t tx_frames = 0;          // frames handed to the kernel / written
  std::uint64_t tx_cycles = 0;          // whole cycles sent
  std::uint64_t tx_dropped_cycles = 0;  // cycles dropped (queue full, bus-off, down)
  std::uint64_t tx_dropped_frames = 0;
  std::uint64_t tx_enobufs = 0;         // ENOBUFS / EAGAIN seen
  std::uint64_t tx_errors = 0;          // other write errors
  std::uint64_t rx_frames = 0;          // data frames received
  std::uint64_t rx_error_frames = 0;    // error frames received
  std::uint64_t bus_off_events = 0;
  std::uint64_t recoveries = 0;         // bus-off or down -> active again
  std::uint64_t reopens = 0;            // socket reopened after the interface went away
};

struct CanBusOptions {
  bool fd = false;             // CAN_RAW_FD_FRAMES (mtu 72)
  int tx_wait_ms = 2;          // how long send_cycle may wait for queue room
  bool receive_own = false;    // CAN_RAW_RECV_OWN_MSGS (tests)
  bool receive_all = true;     // false: transmit-only (empty CAN_RAW_FILTER)
  std::uint32_t rx_filter_id = 0;    // with receive_all false and rx_filter_id != 0:
                                     // receive only this id (e.g. SYNC 0x080)
};

class CanBus {
 public:
  virtual ~CanBus() = default;
  // Sends a cycle (a pose group) as a whole or not at all: if the first
  // frame cannot be queued within tx_wait_ms, or the bus is off / down, the
  // cycle is dropped and counted. Returns frames sent (>= 0) or -errno
  // (a cycle cut short midway counts its remaining frames as dropped).
  virtual int send_cycle(std::span<const CanFrame> frames) = 0;
  int send(const CanFrame& f) { return send_cycle({&f, 1}); }
  // One received data frame: 1 = got one, 0 = none within timeout_ms
  // (0 = do not wait), -errno on error. Error frames are consumed here
  // (state and counters updated) and not returned.
  virtual int receive(CanFrame& out, int timeout_ms) = 0;
  // Reads pending error frames and reopens a vanished interface (call
  // about once per cycle; cheap).
  virtual void poll_events() = 0;
  virtual BusState state() const = 0;
  virtual const CanCounters& counters() const = 0;
  virtual std::string name() const = 0;  // "socketcan:can0", "log:/path"
  // The file descriptor to poll() on for receive, -1 if none.
  virtual int fd() const { return -1; }
};

Result<std::unique_ptr<CanBus>> open_socketcan(const std::string& iface, const CanBusOptions& options = {});

// Appends (or truncates, with truncate=true) a candump -l log. Each line is
// flushed to the kernel per cycle; frames with timestamp_us == 0 get the
// realtime clock.
Result<std::unique_ptr<CanBus>> open_candump_log(const std::string& path, const std::string& iface_name = "can0",
                                                 bool truncate = true);

struct CanBusPair {
  std::unique_ptr<CanBus> a;
  std::unique_ptr<CanBus> b;
};
// Two connected endpoints; frames sent on one are received on the other.
// Socket buffers are small (sndbuf_bytes) so that a test can fill the queue.
Result<CanBusPair> open_socketpair(const CanBusOptions& options = {}, int sndbuf_bytes = 4096);

// Writes a raw SocketCAN error frame (CAN_ERR_FLAG | class bits, data) into
// a socketpair endpoint so the peer sees it as the kernel would send it.
// Only for the socketpair transport; returns -EINVAL for others.
int inject_error_frame(CanBus& endpoint, std::uint32_t error_class, std::span<const std::uint8_t, 8> data);

// Sends to both; state/counters of the first (the real bus).
std::unique_ptr<CanBus> open_tee(std::unique_ptr<CanBus> primary, std::unique_ptr<CanBus> secondary);

// Reads a whole candump log; bad lines are an error naming line and reason.
Result<std::vector<CanFrame>> read_candump_log(const std::string& path);

}  // namespace hullcap::hal
