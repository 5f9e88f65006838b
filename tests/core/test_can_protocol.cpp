// The CAN protocol: scaling from the DOF table, encode/decode round trips
// within the quantization step, group reassembly, divider/SYNC gate, bus
// load figures, candump lines, and the committed DBC equals make_dbc().
#include <catch2/catch.hpp>

#include <cmath>
#include <fstream>
#include <random>
#include <sstream>

#include "hullcap/core/can_protocol.hpp"

using namespace hullcap;
using namespace hullcap::can;

namespace {

body::Pose random_pose(std::mt19937& rng) {
  body::Pose p;
  for (int d = 0; d < body::kDofs; ++d) {
    const auto& info = body::kDofTable[static_cast<size_t>(d)];
    std::uniform_real_distribution<double> u(info.min, info.max);
    p[d] = u(rng);
  }
  return p;
}

double half_step_si(int d) {
  const auto& info = body::kDofTable[static_cast<size_t>(d)];
  return info.unit == body::DofUnit::kMetre ? 0.0005 : 0.005 * 3.14159265358979323846 / 180.0;
}

}  // namespace

TEST_CASE("every DOF range fits a signed 16-bit value at the bus scaling") {
  for (int d = 0; d < body::kDofs; ++d) {
    const DofScaling& s = dof_scaling()[static_cast<size_t>(d)];
    CHECK(s.signal == body::kDofTable[static_cast<size_t>(d)].name);
    CHECK(std::abs(s.min_physical / s.factor) < 32767);
    CHECK(std::abs(s.max_physical / s.factor) < 32767);
    const auto& info = body::kDofTable[static_cast<size_t>(d)];
    // the bounds themselves survive the round trip
    CHECK(std::abs(raw_to_dof(d, dof_to_raw(d, info.min)) - info.min) <= half_step_si(d) * 1.0001);
    CHECK(std::abs(raw_to_dof(d, dof_to_raw(d, info.max)) - info.max) <= half_step_si(d) * 1.0001);
  }
  CHECK(dof_scaling()[body::kRootX].unit == "mm");
  CHECK(dof_scaling()[body::kKneeLFlexion].unit == "deg");
}

TEST_CASE("a pose group round-trips within half a quantization step (classic and FD)") {
  std::mt19937 rng(7);
  for (bool fd : {false, true}) {
    ProtocolConfig c;
    c.fd = fd;
    c.base_id = 0x300;
    GroupDecoder dec(c);
    for (int i = 0; i < 200; ++i) {
      PoseSample s;
      s.frame_counter = static_cast<std::uint8_t>(i);
      s.timestamp_us = 1000000ull * 3600 + 40000ull * static_cast<unsigned>(i);
      s.state = TrackingState::kTracking;
      s.fit_quality = 0.87;
      s.cameras_ok = 0x1F;
      s.pose = random_pose(rng);
      std::array<CanFrame, kMaxGroupFrames> frames;
      const int n = encode_pose_group(c, s, frames);
      REQUIRE(n == (fd ? 2 : 9));
      bool done = false;
      for (int k = 0; k < n; ++k) {
        CHECK(frames[static_cast<size_t>(k)].len == (fd && k == 1 ? 64 : 8));
        done = dec.feed(frames[static_cast<size_t>(k)]);
        CHECK(done == (k == n - 1));
      }
      REQUIRE(done);
      const DecodedGroup& g = dec.group();
      CHECK(g.status.frame_counter == s.frame_counter);
      CHECK(g.status.timestamp_ticks == static_cast<std::uint32_t>(s.timestamp_us / 100));
      CHECK(g.status.state == TrackingState::kTracking);
      CHECK(g.status.fit_quality == Approx(0.87).margin(0.0026));
      CHECK(g.status.cameras_ok == 0x1F);
      for (int d = 0; d < body::kDofs; ++d) CHECK(std::abs(g.pose[d] - s.pose[d]) <= half_step_si(d) * 1.0001);
    }
    CHECK(dec.complete_groups() == 200);
    CHECK(dec.lost_groups() == 0);
    CHECK(dec.incomplete_groups() == 0);
  }
}

TEST_CASE("wire layout: little-endian int16, ids from the base, not-available code") {
  ProtocolConfig c;
  PoseSample s;
  s.pose.setZero();
  s.pose[body::kRootX] = 1.234;                                  // 1234 mm
  s.pose[body::kPelvisRotation] = -90.0 * body::kDeg;            // -9000
  s.pose[body::kRootY] = std::nan("");
  std::array<CanFrame, kMaxGroupFrames> f;
  REQUIRE(encode_pose_group(c, s, f) == 9);
  CHECK(f[0].id == 0x100);
  CHECK(f[1].id == 0x101);
  CHECK(f[8].id == 0x108);
  CHECK(f[1].data[0] == (1234 & 0xFF));
  CHECK(f[1].data[1] == (1234 >> 8));
  CHECK(f[1].data[2] == 0x00);  // -32768 = 0x8000
  CHECK(f[1].data[3] == 0x80);
  const std::uint16_t rot = static_cast<std::uint16_t>(-9000);
  CHECK(f[1].data[6] == (rot & 0xFF));
  CHECK(f[1].data[7] == (rot >> 8));
  GroupDecoder dec(c);
  for (int k = 0; k < 9; ++k) dec.feed(f[static_cast<size_t>(k)]);
  CHECK(std::isnan(dec.group().pose[body::kRootY]));
  // saturation instead of wrap-around
  CHECK(dof_to_raw(body::kRootX, 100.0) == 32767);
  CHECK(dof_to_raw(body::kRootX, -100.0) == -32767);
  s.pose_valid = false;
  REQUIRE(encode_pose_group(c, s, f) == 9);
  CHECK(f[4].data[0] == 0x00);
  CHECK(f[4].data[1] == 0x80);
}

TEST_CASE("the decoder counts lost and incomplete groups and rejects malformed frames") {
  ProtocolConfig c;
  GroupDecoder dec(c);
  std::array<CanFrame, kMaxGroupFrames> f;
  PoseSample s;
  for (int i : {0, 1, 4}) {  // 2 and 3 lost
    s.frame_counter = static_cast<std::uint8_t>(i);
    encode_pose_group(c, s, f);
    for (auto& fr : f) dec.feed(fr);
  }
  CHECK(dec.complete_groups() == 3);
  CHECK(dec.lost_groups() == 2);
  s.frame_counter = 5;
  encode_pose_group(c, s, f);
  for (int k = 0; k < 5; ++k) dec.feed(f[static_cast<size_t>(k)]);  // cut short
  s.frame_counter = 6;
  encode_pose_group(c, s, f);
  f[3].len = 6;  // malformed: short
  for (auto& fr : f) dec.feed(fr);
  CHECK(dec.incomplete_groups() == 1);
  CHECK(dec.malformed_frames() == 1);
  CHECK(dec.complete_groups() == 3);
  CanFrame bad_status = f[0];
  bad_status.data[5] = 99;  // unknown tracking state
  CHECK_FALSE(decode_status(bad_status).ok());
}

TEST_CASE("heartbeat and event frames round-trip") {
  ProtocolConfig c;
  c.base_id = 0x200;
  CanFrame f;
  Heartbeat hb{NodeState::kPreOperational, TrackingState::kLost, 77, 123456};
  encode_heartbeat(c, hb, f);
  CHECK(f.id == 0x20A);
  CHECK(f.data[0] == 0x7F);
  auto h = decode_heartbeat(f);
  REQUIRE(h.ok());
  CHECK(h->tx_dropped_cycles == 77);
  CHECK(h->uptime_s == 123456);
  CHECK(h->tracking_state == TrackingState::kLost);
  Event ev{EventCode::kCameraFault, 3, 17, 0, 0xDEADBEEF};
  encode_event(c, ev, f);
  CHECK(f.id == 0x209);
  auto e = decode_event(f);
  REQUIRE(e.ok());
  CHECK(e->code == EventCode::kCameraFault);
  CHECK(e->arg == 3);
  CHECK(e->detail == 0xDEADBEEF);
  CHECK(classify(c, f) == MessageKind::kEvent);
}

TEST_CASE("output divider and SYNC trigger") {
  ProtocolConfig c;
  c.output_divider = 3;
  OutputGate g(c);
  std::string pattern;
  for (int i = 0; i < 9; ++i) pattern += g.on_frame() ? 'x' : '.';
  CHECK(pattern == "x..x..x..");
  CHECK_FALSE(g.on_sync());
  c.sync_trigger = true;
  c.output_divider = 2;
  OutputGate s(c);
  CHECK_FALSE(s.on_frame());
  pattern.clear();
  for (int i = 0; i < 6; ++i) pattern += s.on_sync() ? 'x' : '.';
  CHECK(pattern == "x.x.x.");
  CanFrame sync;
  sync.id = 0x080;
  CHECK(classify(c, sync) == MessageKind::kSync);
}

TEST_CASE("configuration validation names the field") {
  ProtocolConfig c;
  CHECK(validate(c).ok());
  c.base_id = 0x7F0;
  auto st = validate(c);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().where == "base_id");
  c = ProtocolConfig{};
  c.sync_trigger = true;
  c.sync_id = 0x105;
  CHECK_FALSE(validate(c).ok());
  c = ProtocolConfig{};
  c.bitrate = 2000000;
  CHECK_FALSE(validate(c).ok());
  c = ProtocolConfig{};
  c.heartbeat_ms = 10001;
  st = validate(c);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().where == "heartbeat_ms");
}

TEST_CASE("the DBC states the heartbeat's configured period") {
  ProtocolConfig c;
  c.heartbeat_ms = 250;
  const std::string dbc = make_dbc(c);
  CHECK(dbc.find("BA_ \"GenMsgCycleTime\" BO_ " + std::to_string(heartbeat_id(c)) + " 250;") != std::string::npos);
  CHECK(make_dbc(ProtocolConfig{}).find("BA_ \"GenMsgCycleTime\" BO_ " + std::to_string(heartbeat_id(c)) + " 1000;") !=
        std::string::npos);
}

TEST_CASE("worst-case bus load matches the reference figures") {
  CHECK(classic_frame_bits_worst(8) == 135);
  CHECK(classic_frame_bits_worst(0) == 55);  // 34 stuffable bits + 8 stuff bits + 13
  ProtocolConfig c;
  // pose stream alone: 9 frames x 135 bits; facts sheet: 6.1 % at 25 Hz, 24.3 % at 100 Hz (500k)
  const double hb = 135.0 / 500000.0;
  CHECK(bus_load(c, 25) - hb == Approx(0.06075).margin(1e-6));
  CHECK(bus_load(c, 100) - hb == Approx(0.243).margin(1e-6));
  c.bitrate = 1000000;
  CHECK(bus_load(c, 100) - 135.0 / 1e6 == Approx(0.1215).margin(1e-6));
  // FD with BRS at 2 Mbit/s is cheaper than classic at the same nominal rate
  ProtocolConfig fd;
  fd.fd = true;
  CHECK(bus_load(fd, 100) < bus_load(ProtocolConfig{}, 100));
}

TEST_CASE("candump lines: format, parse, reject malformed") {
  CanFrame f;
  f.id = 0x123;
  f.len = 4;
  f.data[0] = 0xDE;
  f.data[1] = 0xAD;
  f.data[2] = 0xBE;
  f.data[3] = 0xEF;
  f.timestamp_us = 1670000000123456ull;
  CHECK(format_candump_line(f, "can0") == "(1670000000.123456) can0 123#DEADBEEF");
  auto p = parse_candump_line("(1670000000.123456) can0 123#DEADBEEF", "t.log", 1);
  REQUIRE(p.ok());
  CHECK(p->id == 0x123);
  CHECK(p->len == 4);
  CHECK(p->data[3] == 0xEF);
  CHECK(p->timestamp_us == f.timestamp_us);

  CanFrame x;
  x.id = 0x1ABCDE;
  x.flags = kFlagExtended;
  x.len = 0;
  CHECK(format_candump_line(x, "vcan0") == "(0000000000.000000) vcan0 001ABCDE#");
  CanFrame fd;
  fd.id = 0x110;
  fd.flags = kFlagFd | kFlagBrs;
  fd.len = 12;
  const std::string line = format_candump_line(fd, "can1");
  CHECK(line == "(0000000000.000000) can1 110##1000000000000000000000000");
  auto q = parse_candump_line(line, "t.log", 2);
  REQUIRE(q.ok());
  CHECK(q->fd());
  CHECK((q->flags & kFlagBrs));
  CHECK(q->len == 12);
  CanFrame e;
  e.flags = kFlagError;
  e.id = 0x40;  // CAN_ERR_BUSOFF
  e.len = 8;
  auto r = parse_candump_line(format_candump_line(e, "can0"), "t.log", 3);
  REQUIRE(r.ok());
  CHECK(r->error());
  CHECK(r->id == 0x40);

  for (const char* bad : {"", "1670000000.1 can0 123#00", "(1.5) can0 123#0", "(1.000001) can0 1234#00",
                          "(1.000001) can0 123#0", "(1.000001) can0 123#001122334455667788", "(1.000001) can0 800#00",
                          "(1.000001) can0 123", "(1.000001) can0 12G#00", "(1.000001) can0 123##100112233445566778899",
                          "(1.000001) can0 123#zz", "(1.000001)"}) {
    auto b = parse_candump_line(bad, "bad.log", 9);
    CHECK_FALSE(b.ok());
    if (!b.ok()) CHECK(b.error().text().rfind("bad.log:line 9: ", 0) == 0);
  }
  CHECK(candump_line_is_blank("   "));
  CHECK(candump_line_is_blank("# comment"));
}

TEST_CASE("the committed DBC is make_dbc() of the default configuration") {
  const std::string path = std::string(HULLCAP_SOURCE_DIR) + "/data/can/hullcap.dbc";
  std::ifstream in(path, std::ios::binary);
  REQUIRE(in.good());
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string dbc = make_dbc(ProtocolConfig{});
  CHECK(ss.str() == dbc);  // regenerate with: hullcap can-dbc --out data/can/hullcap.dbc
  // every DOF is a signal with the stated scaling
  for (int d = 0; d < body::kDofs; ++d) {
    const std::string name(body::kDofTable[static_cast<size_t>(d)].name);
    CHECK(dbc.find(" SG_ " + name + " : ") != std::string::npos);
  }
  CHECK(dbc.find("VAL_ 256 tracking_state ") != std::string::npos);
  CHECK(dbc.find("BO_ 272 HullcapPoseFD: 64 Hullcap") != std::string::npos);
}
