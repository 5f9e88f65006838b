// `hullcap decode LOG | --iface can0`: hullcap's CAN stream back into joint
// angles, for people (a table) and for other programs (CSV of named joint
// angles with units).

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "command.hpp"
#include "hullcap/core/can_protocol.hpp"
#include "hullcap/core/motion_export.hpp"
#include "hullcap/hal/can_bus.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/file_io.hpp"

namespace hullcap::tools {
namespace {

std::uint64_t monotonic_ms() { return static_cast<std::uint64_t>(hal::monotonic_ns() / 1000000); }

std::string csv_header() {
  std::string h = "frame_counter,timestamp_s,tracking_state,fit_quality_pct,cameras_ok";
  for (const auto& s : can::dof_scaling()) h.append(",").append(s.signal).append("_").append(s.unit);
  return h + "\n";
}

std::string csv_row(const can::DecodedGroup& g) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "%u,%.4f,%s,%.1f,%u", g.status.frame_counter, g.status.timestamp_ticks * can::kTimestampTickS,
                std::string(can::tracking_state_name(g.status.state)).c_str(), g.status.fit_quality * 100.0,
                g.status.cameras_ok);
  std::string row = buf;
  for (int d = 0; d < body::kDofs; ++d) {
    const double v = can::raw_to_physical(d, g.raw[static_cast<size_t>(d)]);
    if (std::isnan(v)) row += ",";
    else {
      std::snprintf(buf, sizeof buf, ",%.2f", v);
      row += buf;
    }
  }
  return row + "\n";
}

// A few joints people look at first, in one line per pose.
constexpr int kShown[] = {body::kRootX,         body::kRootY,         body::kRootZ,        body::kPelvisRotation,
                          body::kHipLFlexion,   body::kKneeLFlexion,  body::kHipRFlexion,  body::kKneeRFlexion,
                          body::kShoulderLFlexion, body::kElbowLFlexion, body::kShoulderRFlexion, body::kElbowRFlexion};

void print_header(bool all) {
  std::printf("%5s %11s %-12s %5s %4s", "count", "time_s", "state", "fit%", "cams");
  if (all) {
    std::printf("\n");
    return;
  }
  for (int d : kShown) {
    std::string n(can::dof_scaling()[static_cast<size_t>(d)].signal);
    std::printf(" %9.9s", n.c_str());
  }
  std::printf("\n");
}

void print_group(const can::DecodedGroup& g, bool all) {
  std::printf("%5u %11.4f %-12s %5.1f  %02x", g.status.frame_counter, g.status.timestamp_ticks * can::kTimestampTickS,
              std::string(can::tracking_state_name(g.status.state)).c_str(), g.status.fit_quality * 100, g.status.cameras_ok);
  if (all) {
    std::printf("\n");
    for (int d = 0; d < body::kDofs; ++d) {
      const auto& s = can::dof_scaling()[static_cast<size_t>(d)];
      const double v = can::raw_to_physical(d, g.raw[static_cast<size_t>(d)]);
      std::printf("    %-24s %9.2f %s\n", std::string(s.signal).c_str(), v, std::string(s.unit).c_str());
    }
    return;
  }
  for (int d : kShown) std::printf(" %9.2f", can::raw_to_physical(d, g.raw[static_cast<size_t>(d)]));
  std::printf("\n");
}

int run_decode(Args& args) {
  if (args.help_requested()) {
    std::printf(
        "usage: hullcap decode LOG | --iface IFACE [--seconds N] [--csv OUT] [--bvh OUT]\n"
        "                      [--base-id ID] [--all] [--quiet]\n"
        "Decodes hullcap's CAN messages (data/can/hullcap.dbc) from a candump -l log or a\n"
        "live SocketCAN interface: one line per pose with the main joint angles (deg) and\n"
        "root position (mm) (--all: every DOF), a summary (groups, lost, incomplete,\n"
        "malformed frames, heartbeats, events) at the end. --csv writes every DOF with its\n"
        "unit in the column name; --bvh writes the motion as BVH (the 32-DOF model, one\n"
        "channel per DOF, core/motion_export.hpp) for a performer of --height metres\n"
        "(default 1.80: the shape is not on the bus); frame rate from the timestamps;\n"
        "a DOF not available keeps its previous value.\n");
    return 0;
  }
  const auto iface = args.value("iface");
  const auto csv_path = args.value("csv");
  const auto bvh_path = args.value("bvh");
  const double seconds = args.number("seconds", 0.1, 86400).value_or(10);
  const long base = args.integer("base-id", 0, 0x7EE).value_or(can::kDefaultBaseId);
  const bool all = args.flag("all");
  const bool quiet = args.flag("quiet");
  const double height = args.number("height", 1.0, 2.5).value_or(1.80);
  if (!args.finish()) return usage_error(args, args.error());
  if (iface && !args.positional().empty()) return usage_error(args, "give a LOG file or --iface, not both");
  if (!iface && args.positional().size() != 1) return usage_error(args, "give one LOG file (or --iface IFACE)");

  can::ProtocolConfig config;
  config.base_id = static_cast<std::uint32_t>(base);
  can::GroupDecoder decoder(config);
  std::string csv = csv_header();
  long printed = 0;
  std::vector<body::Pose> poses;
  std::vector<std::uint32_t> ticks;
  auto on_frame = [&](const can::CanFrame& f) {
    if (!decoder.feed(f)) {
      if (decoder.events() > 0 && can::classify(config, f) == can::MessageKind::kEvent && !quiet) {
        const can::Event& ev = decoder.last_event();
        std::printf("  event %s arg %u detail %u (group %u)\n", std::string(can::event_name(ev.code)).c_str(), ev.arg,
                    ev.detail, ev.frame_counter);
      }
      return;
    }
    if (!quiet) {
      if (printed++ % 25 == 0) print_header(all);
      print_group(decoder.group(), all);
    }
    csv += csv_row(decoder.group());
    if (bvh_path) {
      body::Pose p = decoder.group().pose;
      for (int d = 0; d < body::kDofs; ++d)
        if (std::isnan(p[d])) p[d] = poses.empty() ? 0.0 : poses.back()[d];
      poses.push_back(p);
      ticks.push_back(decoder.group().status.timestamp_ticks);
    }
  };

  long frames = 0;
  if (iface) {
    auto bus = hal::open_socketcan(*iface, hal::CanBusOptions{.fd = true});
    if (!bus) bus = hal::open_socketcan(*iface, hal::CanBusOptions{});
    if (!bus) return input_error(bus.error().text());
    const std::uint64_t end = monotonic_ms() + static_cast<std::uint64_t>(seconds * 1000);
    while (monotonic_ms() < end) {
      can::CanFrame f;
      const int r = (*bus)->receive(f, 100);
      if (r < 0) return input_error((*bus)->name() + ": receive failed");
      if (r == 1) {
        ++frames;
        on_frame(f);
      }
    }
  } else {
    auto log = hal::read_candump_log(args.positional()[0]);
    if (!log) return input_error(log.error().text());
    for (const can::CanFrame& f : *log) {
      ++frames;
      on_frame(f);
    }
  }
  std::fprintf(stderr,
               "decode: %ld frames, %ld pose groups, %ld lost (counter gaps), %ld incomplete, %ld malformed frames, "
               "%ld heartbeats, %ld events\n",
               frames, decoder.complete_groups(), decoder.lost_groups(), decoder.incomplete_groups(),
               decoder.malformed_frames(), decoder.heartbeats(), decoder.events());
  if (csv_path) {
    if (Status st = hal::write_file_atomic(*csv_path, csv); !st) return input_error(st.error().text());
  }
  if (bvh_path) {
    if (poses.empty()) return input_error(std::string(iface ? *iface : args.positional()[0]) + ": no complete pose group to export");
    // frame rate: the median interval of the device timestamps
    double fps = 25.0;
    std::vector<std::uint32_t> dt;
    for (size_t i = 1; i < ticks.size(); ++i) dt.push_back(ticks[i] - ticks[i - 1]);
    if (!dt.empty()) {
      std::nth_element(dt.begin(), dt.begin() + static_cast<long>(dt.size() / 2), dt.end());
      const double median_s = dt[dt.size() / 2] * can::kTimestampTickS;
      if (median_s > 0.001 && median_s < 10) fps = 1.0 / median_s;
    }
    const std::string text = motion_export::format_model_bvh(body::default_body_shape(height), poses, fps);
    if (Status st = hal::write_file_atomic(*bvh_path, text); !st) return input_error(st.error().text());
    std::fprintf(stderr, "decode: %zu poses at %.2f fps written to %s\n", poses.size(), fps, bvh_path->c_str());
  }
  return 0;
}

}  // namespace

HULLCAP_COMMAND("decode", "decode hullcap's CAN stream (log or interface) into joint angles", run_decode);

}  // namespace hullcap::tools
