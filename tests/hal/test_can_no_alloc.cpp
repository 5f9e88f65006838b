// The CAN output path allocates nothing per cycle (architecture rule "fixed
// memory"): gate, encoder, heartbeat/event encoders, and send_cycle on the
// socketpair transport (= the SocketCAN code) and on the candump log writer,
// counted over 1000 cycles with the global allocation hooks.
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>

#include <array>
#include <string>

#include "hullcap/core/can_protocol.hpp"
#include "hullcap/hal/can_bus.hpp"

using namespace hullcap;

TEST_CASE("encoding and sending 1000 pose cycles allocates nothing") {
  REQUIRE(alloc::hooks_installed());
  auto pair = hal::open_socketpair({}, 1 << 20);
  REQUIRE(pair.ok());
  auto log = hal::open_candump_log(std::string(HULLCAP_TEST_TMP) + "/test_can_no_alloc.log");
  REQUIRE(log.ok());
  can::ProtocolConfig config;
  config.output_divider = 2;
  can::OutputGate gate(config);
  std::array<can::CanFrame, can::kMaxGroupFrames> frames;
  can::CanFrame rx, hb, ev;
  can::PoseSample s;
  s.state = can::TrackingState::kTracking;
  long sent = 0, received = 0;
  alloc::Scope scope;
  for (int i = 0; i < 1000; ++i) {
    s.frame_counter = static_cast<std::uint8_t>(i);
    s.timestamp_us = 40000ull * static_cast<unsigned>(i);
    for (int d = 0; d < body::kDofs; ++d) s.pose[d] = 0.001 * (i % 100) * (d % 3);
    if (i % 25 == 0) {
      can::encode_heartbeat(config, can::Heartbeat{}, hb);
      (*log)->send(hb);
    }
    if (i % 100 == 0) can::encode_event(config, can::Event{can::EventCode::kOverrun, 0, s.frame_counter, 0, 1}, ev);
    if (!gate.on_frame()) continue;
    const int n = can::encode_pose_group(config, s, frames);
    sent += pair->a->send_cycle({frames.data(), static_cast<size_t>(n)});
    (*log)->send_cycle({frames.data(), static_cast<size_t>(n)});
    pair->a->poll_events();
    while (pair->b->receive(rx, 0) == 1) ++received;
  }
  const auto allocations = scope.count();
  CHECK(allocations == 0);
  CHECK(sent == 500 * 9);
  CHECK(received == sent);
}
