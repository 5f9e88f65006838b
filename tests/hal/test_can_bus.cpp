// CAN transports: the socketpair transport runs the same struct can_frame /
// canfd_frame read/write code as SocketCAN, so these tests exercise the
// frame conversion, queue-full dropping, error-frame state machine (bus-off,
// restart, warning/passive) and peer loss. The candump log writer is read
// back. Real SocketCAN (vcan) runs in the emulated-board test.
#include <catch2/catch.hpp>

#include <linux/can/error.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <string>

#include "hullcap/core/can_protocol.hpp"
#include "hullcap/hal/can_bus.hpp"

using namespace hullcap;
using hullcap::can::CanFrame;

namespace {

can::PoseSample sample(int i) {
  can::PoseSample s;
  s.frame_counter = static_cast<std::uint8_t>(i);
  s.timestamp_us = 40000ull * static_cast<unsigned>(i);
  s.state = can::TrackingState::kTracking;
  for (int d = 0; d < body::kDofs; ++d) s.pose[d] = 0.01 * d + 0.001 * i;
  return s;
}

constexpr std::array<std::uint8_t, 8> kNoData{};

}  // namespace

TEST_CASE("socketpair transport carries classic and FD frames unchanged") {
  for (bool fd : {false, true}) {
    auto pair = hal::open_socketpair(hal::CanBusOptions{.fd = fd});
    REQUIRE(pair.ok());
    can::ProtocolConfig c;
    c.fd = fd;
    std::array<CanFrame, can::kMaxGroupFrames> frames;
    const int n = can::encode_pose_group(c, sample(3), frames);
    REQUIRE(pair->a->send_cycle({frames.data(), static_cast<size_t>(n)}) == n);
    can::GroupDecoder dec(c);
    int got = 0;
    CanFrame rx;
    while (pair->b->receive(rx, 100) == 1) {
      CHECK(rx.id == frames[static_cast<size_t>(got)].id);
      CHECK(rx.len == frames[static_cast<size_t>(got)].len);
      CHECK(rx.fd() == fd);
      CHECK(rx.data == frames[static_cast<size_t>(got)].data);
      CHECK(rx.timestamp_us > 0);
      ++got;
      if (dec.feed(rx)) break;
    }
    CHECK(got == n);
    CHECK(dec.complete_groups() == 1);
    CHECK(pair->a->counters().tx_frames == static_cast<std::uint64_t>(n));
    CHECK(pair->b->counters().rx_frames == static_cast<std::uint64_t>(n));
  }
}

TEST_CASE("an FD frame on a classic-only bus is refused, not truncated") {
  auto pair = hal::open_socketpair(hal::CanBusOptions{.fd = false});
  REQUIRE(pair.ok());
  CanFrame f;
  f.id = 0x110;
  f.flags = can::kFlagFd;
  f.len = 64;
  CHECK(pair->a->send(f) == -EINVAL);
  CHECK(pair->a->counters().tx_dropped_cycles == 1);
}

TEST_CASE("a full transmit queue drops whole stale cycles and counts them, never blocks") {
  auto pair = hal::open_socketpair(hal::CanBusOptions{.tx_wait_ms = 1}, 4096);
  REQUIRE(pair.ok());
  can::ProtocolConfig c;
  std::array<CanFrame, can::kMaxGroupFrames> frames;
  long sent_frames = 0;
  for (int i = 0; i < 400; ++i) {
    const int n = can::encode_pose_group(c, sample(i), frames);
    const int r = pair->a->send_cycle({frames.data(), static_cast<size_t>(n)});
    if (r > 0) sent_frames += r;
  }
  const auto& k = pair->a->counters();
  CHECK(k.tx_dropped_cycles > 0);
  CHECK(k.tx_enobufs > 0);
  CHECK(k.tx_frames == static_cast<std::uint64_t>(sent_frames));
  CHECK(k.tx_cycles + k.tx_dropped_cycles == 400);
  // Everything that was accepted arrives, in order; the receiver sees only
  // whole groups except where a cycle was cut midway (counted as dropped).
  can::GroupDecoder dec(c);
  CanFrame rx;
  long received = 0;
  while (pair->b->receive(rx, 0) == 1) {
    ++received;
    dec.feed(rx);
  }
  CHECK(received == sent_frames);
  CHECK(dec.complete_groups() == static_cast<long>(k.tx_cycles));
  // after draining, sending works again
  const int n = can::encode_pose_group(c, sample(401), frames);
  CHECK(pair->a->send_cycle({frames.data(), static_cast<size_t>(n)}) == n);
}

TEST_CASE("error frames drive the bus state: warning, passive, bus-off (cycles dropped), restart") {
  auto pair = hal::open_socketpair();
  REQUIRE(pair.ok());
  hal::CanBus& bus = *pair->a;
  CHECK(bus.state() == hal::BusState::kActive);

  std::array<std::uint8_t, 8> ctrl{};
  ctrl[1] = CAN_ERR_CRTL_TX_WARNING;
  REQUIRE(hal::inject_error_frame(*pair->b, CAN_ERR_CRTL, ctrl) == 0);
  bus.poll_events();
  CHECK(bus.state() == hal::BusState::kWarning);
  ctrl[1] = CAN_ERR_CRTL_TX_PASSIVE;
  REQUIRE(hal::inject_error_frame(*pair->b, CAN_ERR_CRTL, ctrl) == 0);
  bus.poll_events();
  CHECK(bus.state() == hal::BusState::kPassive);

  REQUIRE(hal::inject_error_frame(*pair->b, CAN_ERR_BUSOFF, kNoData) == 0);
  bus.poll_events();
  CHECK(bus.state() == hal::BusState::kBusOff);
  CHECK(bus.counters().bus_off_events == 1);
  CHECK(bus.counters().rx_error_frames == 3);
  can::ProtocolConfig c;
  std::array<CanFrame, can::kMaxGroupFrames> frames;
  const int n = can::encode_pose_group(c, sample(1), frames);
  CHECK(bus.send_cycle({frames.data(), static_cast<size_t>(n)}) < 0);
  CHECK(bus.counters().tx_dropped_cycles == 1);
  CHECK(bus.counters().tx_dropped_frames == static_cast<std::uint64_t>(n));

  REQUIRE(hal::inject_error_frame(*pair->b, CAN_ERR_RESTARTED, kNoData) == 0);
  bus.poll_events();
  CHECK(bus.state() == hal::BusState::kActive);
  CHECK(bus.counters().recoveries == 1);
  CHECK(bus.send_cycle({frames.data(), static_cast<size_t>(n)}) == n);

  // error frames are consumed, never handed out as data
  CanFrame rx;
  CHECK(bus.receive(rx, 0) == 0);
}

TEST_CASE("a bus-off is also left when traffic arrives again") {
  auto pair = hal::open_socketpair();
  REQUIRE(pair.ok());
  REQUIRE(hal::inject_error_frame(*pair->b, CAN_ERR_BUSOFF, kNoData) == 0);
  pair->a->poll_events();
  REQUIRE(pair->a->state() == hal::BusState::kBusOff);
  CanFrame sync;
  sync.id = 0x080;
  REQUIRE(pair->b->send(sync) == 1);
  CanFrame rx;
  REQUIRE(pair->a->receive(rx, 100) == 1);
  CHECK(rx.id == 0x080);
  CHECK(pair->a->state() == hal::BusState::kActive);
}

TEST_CASE("the peer going away puts the bus down; sends are dropped and counted") {
  auto pair = hal::open_socketpair();
  REQUIRE(pair.ok());
  pair->b.reset();
  CanFrame f;
  f.id = 0x100;
  f.len = 8;
  CHECK(pair->a->send(f) < 0);
  CHECK(pair->a->state() == hal::BusState::kDown);
  CHECK(pair->a->send(f) < 0);
  CHECK(pair->a->counters().tx_dropped_cycles == 2);
}

TEST_CASE("the candump log writer writes what can-utils writes, and reads back") {
  const std::string path = std::string(HULLCAP_TEST_TMP) + "/test_can_bus.log";
  can::ProtocolConfig c;
  std::array<CanFrame, can::kMaxGroupFrames> frames;
  const int n = can::encode_pose_group(c, sample(5), frames);
  for (int k = 0; k < n; ++k) frames[static_cast<size_t>(k)].timestamp_us = 1670000000000000ull + static_cast<unsigned>(k);
  {
    auto log = hal::open_candump_log(path, "can0");
    REQUIRE(log.ok());
    REQUIRE((*log)->send_cycle({frames.data(), static_cast<size_t>(n)}) == n);
  }
  auto back = hal::read_candump_log(path);
  REQUIRE(back.ok());
  REQUIRE(back->size() == static_cast<size_t>(n));
  for (int k = 0; k < n; ++k) {
    CHECK((*back)[static_cast<size_t>(k)].id == frames[static_cast<size_t>(k)].id);
    CHECK((*back)[static_cast<size_t>(k)].data == frames[static_cast<size_t>(k)].data);
    CHECK((*back)[static_cast<size_t>(k)].timestamp_us == frames[static_cast<size_t>(k)].timestamp_us);
  }
  // a malformed log is an error naming the file and the line
  const std::string bad = std::string(HULLCAP_TEST_TMP) + "/test_can_bus_bad.log";
  {
    auto log = hal::open_candump_log(bad, "can0");
    REQUIRE(log.ok());
    REQUIRE((*log)->send(frames[0]) == 1);
  }
  FILE* fp = std::fopen(bad.c_str(), "a");
  REQUIRE(fp);
  std::fputs("(1670000000.000001) can0 12#00\n", fp);
  std::fclose(fp);
  auto r = hal::read_candump_log(bad);
  REQUIRE_FALSE(r.ok());
  CHECK(r.error().text().find("test_can_bus_bad.log:line 2: identifier must have 3") != std::string::npos);
}

TEST_CASE("opening a CAN interface that does not exist is a clear error") {
  auto bus = hal::open_socketcan("nosuchcan9");
  REQUIRE_FALSE(bus.ok());
  CHECK(bus.error().text().find("nosuchcan9") == 0);
}
