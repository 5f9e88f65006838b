// `hullcap can-demo`: a known motion through the project's CAN encoder, to a
// candump log (the project's log writer) or a SocketCAN interface, with the
// exact values given to the encoder as a truth CSV. Used by the independent
// decoding test (python-can + canmatrix with the DBC) and on the emulated
// board (vcan0 recorded by can-utils' candump).
// `hullcap can-dbc`: writes the DBC of a configuration (the contract file
// data/can/hullcap.dbc is `hullcap can-dbc` with the defaults).

#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>

#include "command.hpp"
#include "hullcap/core/can_protocol.hpp"
#include "hullcap/hal/can_bus.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/file_io.hpp"

namespace hullcap::tools {
namespace {

constexpr double kPi = 3.14159265358979323846;

// A deterministic motion that sweeps every DOF through (almost) its whole
// range, with the exact bounds at frames 0 and 1 and one group with a DOF
// not available, so that the decoder sees the extremes of the scaling.
body::Pose demo_pose(long i, double t) {
  body::Pose p;
  for (int d = 0; d < body::kDofs; ++d) {
    const auto& info = body::kDofTable[static_cast<size_t>(d)];
    const double mid = 0.5 * (info.min + info.max);
    const double amp = 0.49 * (info.max - info.min);
    if (i == 0) p[d] = info.min;
    else if (i == 1) p[d] = info.max;
    else p[d] = mid + amp * std::sin(2 * kPi * (0.2 + 0.037 * d) * t + 0.7 * d);
  }
  return p;
}

void sleep_until_us(std::uint64_t target_us) { hal::sleep_until_ns(static_cast<std::int64_t>(target_us) * 1000); }
std::uint64_t monotonic_us() { return static_cast<std::uint64_t>(hal::monotonic_ns() / 1000); }

int run_can_demo(Args& args) {
  if (args.help_requested()) {
    std::printf(
        "usage: hullcap can-demo (--out LOG | --iface IFACE) [--truth CSV] [--frames N] [--rate HZ]\n"
        "                        [--fd] [--base-id ID] [--divider N] [--realtime]\n"
        "Encodes a known motion that sweeps every DOF through its range with hullcap's CAN\n"
        "encoder and writes it as a candump -l log (--out) or sends it on a SocketCAN\n"
        "interface (--iface, paced at --rate). --truth writes the values given to the\n"
        "encoder (deg / mm, as the DBC's physical units) for comparison with any decoder.\n"
        "Includes a heartbeat per second and one event frame.\n");
    return 0;
  }
  const auto out = args.value("out");
  const auto iface = args.value("iface");
  const auto truth = args.value("truth");
  const long frames = args.integer("frames", 1, 1000000).value_or(250);
  const double rate = args.number("rate", 1, 1000).value_or(25);
  const bool fd = args.flag("fd");
  const long base = args.integer("base-id", 0, 0x7EE).value_or(can::kDefaultBaseId);
  const long divider = args.integer("divider", 1, 100).value_or(1);
  const bool realtime = args.flag("realtime");
  if (!args.finish()) return usage_error(args, args.error());
  if (!out && !iface) return usage_error(args, "give --out LOG or --iface IFACE");
  if (out && iface) return usage_error(args, "give either --out or --iface, not both");

  can::ProtocolConfig config;
  config.fd = fd;
  config.base_id = static_cast<std::uint32_t>(base);
  config.output_divider = static_cast<int>(divider);
  if (Status st = can::validate(config); !st) return usage_error(args, st.error().text());

  Result<std::unique_ptr<hal::CanBus>> bus = out ? hal::open_candump_log(*out, "can0")
                                                 : hal::open_socketcan(*iface, hal::CanBusOptions{.fd = fd});
  if (!bus) return input_error(bus.error().text());

  std::string csv = "frame_counter,timestamp_s,tracking_state";
  for (const auto& s : can::dof_scaling()) csv.append(",").append(s.signal);
  csv += "\n";

  const std::uint64_t t0_us = 1765500000ull * 1000000ull;  // fixed epoch: deterministic logs
  const std::uint64_t period_us = static_cast<std::uint64_t>(1e6 / rate);
  const std::uint64_t start_mono = monotonic_us();
  can::OutputGate gate(config);
  std::array<can::CanFrame, can::kMaxGroupFrames> group;
  long sent_groups = 0;
  std::uint8_t counter = 0;
  ProgressBar bar("can-demo", frames);
  for (long i = 0; i < frames; ++i) {
    const std::uint64_t t_us = t0_us + static_cast<std::uint64_t>(i) * period_us;
    if (iface || realtime) sleep_until_us(start_mono + static_cast<std::uint64_t>(i) * period_us);
    if (i % static_cast<long>(rate) == 0) {
      can::CanFrame hb;
      can::Heartbeat h;
      h.node_state = can::NodeState::kOperational;
      h.tracking_state = can::TrackingState::kTracking;
      h.uptime_s = static_cast<std::uint32_t>(i / static_cast<long>(rate));
      can::encode_heartbeat(config, h, hb);
      hb.timestamp_us = out ? t_us : 0;
      (*bus)->send(hb);
    }
    if (!gate.on_frame()) continue;
    can::PoseSample s;
    s.frame_counter = counter++;
    s.timestamp_us = static_cast<std::uint64_t>(i) * period_us;
    s.state = can::TrackingState::kTracking;
    s.fit_quality = 0.9;
    s.cameras_ok = 0x1F;
    s.pose = demo_pose(i, static_cast<double>(i) / rate);
    const int n = can::encode_pose_group(config, s, group);
    for (int k = 0; k < n; ++k) group[static_cast<size_t>(k)].timestamp_us = out ? t_us + 10u * static_cast<unsigned>(k) : 0;
    const int r = (*bus)->send_cycle({group.data(), static_cast<size_t>(n)});
    if (r != n) continue;  // dropped: not in the truth either
    ++sent_groups;
    char buf[64];
    std::snprintf(buf, sizeof buf, "%u,%.4f,%d", s.frame_counter, static_cast<double>(s.timestamp_us / 100) * 1e-4,
                  static_cast<int>(s.state));
    csv += buf;
    for (int d = 0; d < body::kDofs; ++d) {
      const bool metre = body::kDofTable[static_cast<size_t>(d)].unit == body::DofUnit::kMetre;
      std::snprintf(buf, sizeof buf, ",%.9g", metre ? s.pose[d] * 1000.0 : s.pose[d] * 180.0 / kPi);
      csv += buf;
    }
    csv += "\n";
    if (i == frames / 2) {
      can::CanFrame ev;
      can::encode_event(config, can::Event{can::EventCode::kCameraFault, 2, s.frame_counter, 0, 1}, ev);
      ev.timestamp_us = out ? t_us + 100 : 0;
      (*bus)->send(ev);
    }
    bar.update(i + 1);
  }
  bar.finish();
  if (truth) {
    if (Status st = hal::write_file_atomic(*truth, csv); !st) return input_error(st.error().text());
  }
  const auto& c = (*bus)->counters();
  std::fprintf(stderr, "can-demo: %ld pose groups (%llu frames, %llu cycles dropped) to %s\n", sent_groups,
               static_cast<unsigned long long>(c.tx_frames), static_cast<unsigned long long>(c.tx_dropped_cycles),
               (*bus)->name().c_str());
  return c.tx_dropped_cycles == 0 ? 0 : 1;
}

int run_can_dbc(Args& args) {
  if (args.help_requested()) {
    std::printf("usage: hullcap can-dbc [--out FILE] [--base-id ID]\n"
                "Writes the DBC of hullcap's CAN protocol (stdout without --out).\n");
    return 0;
  }
  const auto out = args.value("out");
  const long base = args.integer("base-id", 0, 0x7EE).value_or(can::kDefaultBaseId);
  if (!args.finish()) return usage_error(args, args.error());
  can::ProtocolConfig config;
  config.base_id = static_cast<std::uint32_t>(base);
  const std::string dbc = can::make_dbc(config);
  if (!out) {
    std::fwrite(dbc.data(), 1, dbc.size(), stdout);
    return 0;
  }
  if (Status st = hal::write_file_atomic(*out, dbc); !st) return input_error(st.error().text());
  return 0;
}

}  // namespace

HULLCAP_COMMAND("can-demo", "encode a known motion to a CAN log or interface (+ truth CSV)", run_can_demo);
HULLCAP_COMMAND("can-dbc", "write the DBC file of the CAN protocol", run_can_dbc);

}  // namespace hullcap::tools
