// `hullcap calibrate`: camera calibration from ChArUco targets (issue 8), and
// its studio round trip (--studio-check).
#include <stdlib.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <string>

#include "calib_set.hpp"
#include "calib_studio.hpp"
#include "command.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/rig_file.hpp"

namespace {

using namespace hullcap;
using namespace hullcap::tools;

constexpr const char* kHelp =
    "usage: hullcap calibrate --set DIR --rig IN.rig --out OUT.rig [--json REPORT.json] [--overlay DIR]\n"
    "                         [--fix-tangential] [--estimate-k3]\n"
    "       hullcap calibrate --studio-check [--json OUT.json] [--rig TRUTH.rig] [--cameras a,b] [--views N]\n"
    "                         [--supersample N] [--noise SIGMA] [--seed N] [--keep DIR] [--out OUT.rig]\n"
    "       hullcap calibrate --write-studio-set DIR [--rig TRUTH.rig] [--cameras a,b] [--views N] [--supersample N]\n"
    "                         [--noise SIGMA] [--seed N]\n"
    "\n"
    "Calibrates every camera of a rig from pictures of ChArUco targets (docs/calibration.md):\n"
    "  intrinsics per camera from DIR/intrinsics/<camera>/*.png (the board in DIR/intrinsics/board.target);\n"
    "  extrinsics in one world frame from the shots DIR/extrinsics/<shot>/<camera>.png, each with its\n"
    "  DIR/extrinsics/<shot>/target: a target with 'placement world' (the floor board) defines floor and\n"
    "  origin, 'placement free' targets (the non-coplanar calibration object) are located by the solver;\n"
    "  then a joint refinement of all camera poses. Writes the rig file (atomically) and prints the\n"
    "  reprojection error per camera and overall, with warnings about coverage and view counts.\n"
    "  --rig: the rig to calibrate (camera names, image sizes, starting intrinsics).\n"
    "  --overlay DIR: PNGs of the detected corners (green) and the reprojected target (red).\n"
    "--studio-check renders the targets through the truth rig (default: the project's rig) with exact\n"
    "  ground truth, calibrates from the pictures alone, and reports the worst camera's focal_err_pct,\n"
    "  principal_err_px, position_err_mm and rotation_err_deg (goals 0.5 %, 2 px, 5 mm, 0.2 deg);\n"
    "  exit 1 when a goal is missed. --views: intrinsics views per camera (default 20).\n"
    "  --keep DIR keeps the rendered calibration set.\n"
    "Exit status: 0 ok, 1 goals missed, 2 bad input (one-line error, nothing written).\n";

std::vector<std::string> split_names(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

Result<Rig> select_cameras(Rig rig, const std::optional<std::string>& names, const std::string& source) {
  if (!names) return rig;
  std::vector<Camera> picked;
  for (const auto& n : split_names(*names)) {
    bool found = false;
    for (const auto& c : rig.cameras)
      if (c.name == n) {
        picked.push_back(c);
        found = true;
      }
    if (!found) return make_error("--cameras", "", "no camera '" + n + "' in " + source);
  }
  if (picked.empty()) return make_error("--cameras", "", "no cameras named");
  rig.cameras = picked;
  return rig;
}

// What the solver is told about the rig in the studio check: names and image
// sizes, intrinsics a few percent off, no poses (nothing of the truth leaks).
Rig nominal_rig(const Rig& truth) {
  Rig r = truth;
  r.name = truth.name + "-calibrated";
  for (auto& c : r.cameras) {
    Intrinsics& k = c.intrinsics;
    k.fx *= 1.03;
    k.fy *= 1.03;
    k.cx = k.width / 2.0 + 8;
    k.cy = k.height / 2.0 - 6;
    k.k1 = k.k2 = k.p1 = k.p2 = k.k3 = 0;
    c.world_T_camera = Eigen::Isometry3d::Identity();
  }
  return r;
}

std::string make_temp_dir() {
  std::string base = "/tmp";
  if (const char* t = std::getenv("TMPDIR"); t && *t) base = t;
  std::string templ = base + "/hullcap-calib-XXXXXX";
  std::vector<char> buf(templ.begin(), templ.end());
  buf.push_back('\0');
  if (!::mkdtemp(buf.data())) return {};
  return buf.data();
}

int studio_check(Args& args) {
  const std::string rig_path = args.value_or("rig", hal::default_rig_path());
  const auto cameras = args.value("cameras");
  StudioRenderOptions ro;
  ro.views = static_cast<int>(args.integer("views", 3, 200).value_or(20));
  ro.supersample = static_cast<int>(args.integer("supersample", 1, 8).value_or(3));
  ro.noise_sigma = args.number("noise", 0, 20).value_or(1.5);
  ro.seed = static_cast<unsigned long>(args.integer("seed", 0, 1L << 40).value_or(1));
  const auto keep = args.value("keep");
  const auto json_out = args.value("json");
  const auto rig_out = args.value("out");
  if (!args.finish()) return usage_error(args, args.error());

  auto loaded = hal::load_rig_file(rig_path);
  if (!loaded) return input_error(loaded.error().text());
  auto truth = select_cameras(*loaded, cameras, rig_path);
  if (!truth) return input_error(truth.error().text());

  const std::string set_dir = keep ? *keep : make_temp_dir();
  if (set_dir.empty()) return input_error("calibrate: cannot create a temporary folder");
  std::printf("studio check: rig %s (%zu cameras), %d intrinsics views per camera, set in %s\n",
              truth->name.c_str(), truth->cameras.size(), ro.views, set_dir.c_str());
  std::fflush(stdout);
  if (auto s = write_studio_set(*truth, set_dir, ro); !s) return input_error(s.error().text());

  CalibrationOptions co;
  auto rep = run_calibration(set_dir, nominal_rig(*truth), co);
  if (!keep) {
    std::error_code ec;
    std::filesystem::remove_all(set_dir, ec);
  }
  if (!rep) {
    std::fprintf(stderr, "%s\n", rep.error().text().c_str());
    return 1;  // our own rendered set failed to calibrate: the work failed
  }
  print_report(*rep);
  const auto errors = compare_rigs(*truth, rep->rig);
  CameraError worst;
  worst.name = "worst";
  std::printf("\n%-8s %14s %16s %15s %16s\n", "camera", "focal err %", "principal err px", "position err mm",
              "rotation err deg");
  JsonValue per = JsonValue::new_array();
  for (const auto& e : errors) {
    std::printf("%-8s %14.4f %16.3f %15.3f %16.4f\n", e.name.c_str(), e.focal_err_pct, e.principal_err_px,
                e.position_err_mm, e.rotation_err_deg);
    worst.focal_err_pct = std::max(worst.focal_err_pct, e.focal_err_pct);
    worst.principal_err_px = std::max(worst.principal_err_px, e.principal_err_px);
    worst.position_err_mm = std::max(worst.position_err_mm, e.position_err_mm);
    worst.rotation_err_deg = std::max(worst.rotation_err_deg, e.rotation_err_deg);
    JsonValue o = JsonValue::new_object();
    o.set("name", e.name);
    o.set("focal_err_pct", e.focal_err_pct);
    o.set("principal_err_px", e.principal_err_px);
    o.set("position_err_mm", e.position_err_mm);
    o.set("rotation_err_deg", e.rotation_err_deg);
    per.push(std::move(o));
  }
  const bool pass = worst.focal_err_pct < 0.5 && worst.principal_err_px < 2.0 && worst.position_err_mm < 5.0 &&
                    worst.rotation_err_deg < 0.2;
  std::printf("%-8s %14.4f %16.3f %15.3f %16.4f   goals < 0.5 %%, 2 px, 5 mm, 0.2 deg: %s\n", "worst",
              worst.focal_err_pct, worst.principal_err_px, worst.position_err_mm, worst.rotation_err_deg,
              pass ? "met" : "MISSED");
  if (json_out) {
    JsonValue j = JsonValue::new_object();
    j.set("focal_err_pct", worst.focal_err_pct);
    j.set("principal_err_px", worst.principal_err_px);
    j.set("position_err_mm", worst.position_err_mm);
    j.set("rotation_err_deg", worst.rotation_err_deg);
    j.set("goals_met", pass);
    j.set("views_per_camera", ro.views);
    j.set("supersample", ro.supersample);
    j.set("noise_sigma", ro.noise_sigma);
    j.set("seed", static_cast<double>(ro.seed));
    j.set("cameras", std::move(per));
    j.set("calibration", report_to_json(*rep));
    if (auto s = hal::write_file_atomic(*json_out, format_json(j) + "\n"); !s) return input_error(s.error().text());
  }
  if (rig_out)
    if (auto s = hal::save_rig_file(*rig_out, rep->rig); !s) return input_error(s.error().text());
  return pass ? 0 : 1;
}

int run_calibrate(Args& args) {
  if (args.help_requested()) {
    std::printf("%s", kHelp);
    return 0;
  }
  if (args.flag("studio-check")) return studio_check(args);
  if (auto dir = args.value("write-studio-set")) {
    const std::string rig_path = args.value_or("rig", hal::default_rig_path());
    const auto cameras = args.value("cameras");
    StudioRenderOptions ro;
    ro.views = static_cast<int>(args.integer("views", 3, 200).value_or(20));
    ro.supersample = static_cast<int>(args.integer("supersample", 1, 8).value_or(3));
    ro.noise_sigma = args.number("noise", 0, 20).value_or(1.5);
    ro.seed = static_cast<unsigned long>(args.integer("seed", 0, 1L << 40).value_or(1));
    if (!args.finish()) return usage_error(args, args.error());
    auto loaded = hal::load_rig_file(rig_path);
    if (!loaded) return input_error(loaded.error().text());
    auto truth = select_cameras(*loaded, cameras, rig_path);
    if (!truth) return input_error(truth.error().text());
    if (auto s = write_studio_set(*truth, *dir, ro); !s) return input_error(s.error().text());
    std::printf("wrote the calibration set %s\n", dir->c_str());
    return 0;
  }
  if (args.failed()) return usage_error(args, args.error());
  const auto set = args.value("set");
  const auto rig_path = args.value("rig");
  const auto out = args.value("out");
  const auto json_out = args.value("json");
  CalibrationOptions co;
  co.overlay_dir = args.value_or("overlay", "");
  co.intrinsics.fix_tangential = args.flag("fix-tangential");
  co.intrinsics.fix_k3 = !args.flag("estimate-k3");
  if (!args.finish()) return usage_error(args, args.error());
  if (!args.positional().empty()) return usage_error(args, "unexpected argument '" + args.positional()[0] + "' (see --help)");
  if (!set || !rig_path || !out) return usage_error(args, "needs --set DIR --rig IN.rig --out OUT.rig (or --studio-check; see --help)");
  auto rig = hal::load_rig_file(*rig_path);
  if (!rig) return input_error(rig.error().text());
  auto rep = run_calibration(*set, *rig, co);
  if (!rep) return input_error(rep.error().text());
  print_report(*rep);
  // Everything computed: now write, each file atomically.
  if (auto s = hal::save_rig_file(*out, rep->rig); !s) return input_error(s.error().text());
  if (json_out)
    if (auto s = hal::write_file_atomic(*json_out, format_json(report_to_json(*rep)) + "\n"); !s)
      return input_error(s.error().text());
  std::printf("wrote %s\n", out->c_str());
  return 0;
}

}  // namespace

HULLCAP_COMMAND("calibrate", "calibrate the cameras from ChArUco targets; --studio-check round trip", run_calibrate);
