// `hullcap rig`: import the paper's JSON rig into the project's format, show
// a rig file, or check one.
#include <cmath>
#include <cstdio>
#include <string>

#include "command.hpp"
#include "hullcap/hal/rig_file.hpp"

namespace {

using hullcap::tools::Args;

constexpr const char* kHelp =
    "usage: hullcap rig import RIG.json|RIG.rig --out OUT.rig   convert to the project's rig format\n"
    "       hullcap rig show [RIG]                              print the cameras of a rig\n"
    "       hullcap rig check RIG                               parse only; exit 0 when valid\n"
    "RIG defaults to the project's rig (data/rigs/paper-5cam.rig; see docs/rig-format.md).\n"
    "Errors name the file, the line and the reason, exit status 2; nothing is written on error.\n";

void show(const hullcap::Rig& rig, const std::string& path) {
  constexpr double kDeg = 180.0 / 3.14159265358979323846;
  std::printf("rig %s (%s): %zu cameras, %.6g fps, active volume [%.6g %.6g %.6g] .. [%.6g %.6g %.6g] m\n",
              rig.name.c_str(), path.c_str(), rig.cameras.size(), rig.frame_rate_hz, rig.active_volume.min.x(),
              rig.active_volume.min.y(), rig.active_volume.min.z(), rig.active_volume.max.x(),
              rig.active_volume.max.y(), rig.active_volume.max.z());
  std::printf("%-8s %9s %9s %9s %8s %8s %8s %8s %22s %20s %6s\n", "camera", "size", "fx", "fy", "cx", "cy", "k1",
              "k2", "position (m)", "looks along", "hfov");
  for (const auto& c : rig.cameras) {
    const auto& k = c.intrinsics;
    const Eigen::Vector3d p = c.center_world();
    const Eigen::Vector3d z = c.world_T_camera.linear().col(2);
    const double hfov = 2 * std::atan(k.width / 2.0 / k.fx) * kDeg;
    std::printf("%-8s %4dx%-4d %9.3f %9.3f %8.3f %8.3f %8.4f %8.4f %7.3f %6.3f %6.3f %6.3f %6.3f %6.3f %5.1f°\n",
                c.name.c_str(), k.width, k.height, k.fx, k.fy, k.cx, k.cy, k.k1, k.k2, p.x(), p.y(), p.z(), z.x(),
                z.y(), z.z(), hfov);
  }
}

int run_rig(Args& args) {
  if (args.help_requested()) {
    std::printf("%s", kHelp);
    return 0;
  }
  const auto out = args.value("out");
  if (!args.finish()) return hullcap::tools::usage_error(args, args.error());
  const auto& pos = args.positional();
  if (pos.empty()) return hullcap::tools::usage_error(args, "needs an action: import, show or check (see --help)");
  const std::string& action = pos[0];
  if (action == "import") {
    if (pos.size() != 2) return hullcap::tools::usage_error(args, "import needs exactly one input file");
    if (!out) return hullcap::tools::usage_error(args, "import needs --out OUT.rig");
    auto rig = hullcap::hal::load_rig_file(pos[1]);
    if (!rig) return hullcap::tools::input_error(rig.error().text());
    if (auto s = hullcap::hal::save_rig_file(*out, *rig); !s) return hullcap::tools::input_error(s.error().text());
    std::printf("wrote %s (%zu cameras)\n", out->c_str(), rig->cameras.size());
    return 0;
  }
  if (action == "show" || action == "check") {
    if (out) return hullcap::tools::usage_error(args, action + " takes no --out");
    if (pos.size() > 2) return hullcap::tools::usage_error(args, action + " takes one rig file");
    if (action == "check" && pos.size() != 2) return hullcap::tools::usage_error(args, "check needs a rig file");
    const std::string path = pos.size() == 2 ? pos[1] : hullcap::hal::default_rig_path();
    auto rig = hullcap::hal::load_rig_file(path);
    if (!rig) return hullcap::tools::input_error(rig.error().text());
    if (action == "show")
      show(*rig, path);
    else
      std::printf("%s: ok (%zu cameras)\n", path.c_str(), rig->cameras.size());
    return 0;
  }
  return hullcap::tools::usage_error(args, "unknown action '" + action + "' (import, show or check)");
}

}  // namespace

HULLCAP_COMMAND("rig", "import, show or check camera rig files", run_rig);
