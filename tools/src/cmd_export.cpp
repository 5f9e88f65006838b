// `hullcap export`: a motion (for now the studio's ground truth: a benchmark
// sequence or a retargeted BVH) as BVH of the 32-DOF model and as CSV of
// named joint angles. The writers live in core (motion_export.hpp) so that
// decode and eval can export recovered motion the same way.
#include <algorithm>
#include <cstdio>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <vector>

#include "command.hpp"
#include "hullcap/core/motion_export.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "render_util.hpp"

namespace {

using hullcap::tools::Args;

constexpr const char* kHelp =
    "usage: hullcap export (--sequence NAME | --motion FILE.bvh [--start SECONDS] [--frames N])\n"
    "                      [--bvh OUT.bvh] [--csv OUT.csv] [--height METRES] [--shared DIR]\n"
    "Writes the ground-truth motion of the 32-DOF body model (retargeted from CMU motion, 25 fps):\n"
    "  --bvh OUT     BVH of the model (Y up, centimetres, one channel per DOF; opens in Blender/assimp)\n"
    "  --csv OUT     CSV: frame, time_s, then every DOF by name, positions in mm, angles in degrees\n"
    "  --sequence    a benchmark sequence of ../shared/benchmark/paper_sequences.json\n"
    "  --motion      any CMU-style BVH (MotionBuilder- or Daz-friendly), centred in the active area\n"
    "  --start/--frames  window of --motion: seconds into the clip, frame count at 25 fps (default: all)\n"
    "  --height      performer height in metres (default 1.80, the paper's dummy)\n"
    "  --sheet OUT.png  a picture of the motion: the model's mesh from the side and the front,\n"
    "                for --sheet-frames N frames spread over the sequence (default 8)\n"
    "At least one of --bvh, --csv. Errors: one line naming the file and the reason, exit status 2;\n"
    "files are written atomically (never half-written).\n"
    "See docs/body-model.md for the DOF table and the BVH channel layout.\n";

// One orthographic view of the posed mesh: triangles painted far to near,
// coloured per segment and shaded by their normal's angle to the view.
void draw_view(cv::Mat& img, const hullcap::body::BodyMesh& mesh, const std::vector<Eigen::Vector3d>& v,
               const Eigen::Vector3d& right, const Eigen::Vector3d& toward_viewer, double centre, double pixels_per_m) {
  static const cv::Scalar kColours[hullcap::body::kSegments] = {
      {60, 60, 200},  {200, 120, 40}, {150, 190, 230}, {40, 170, 40},  {40, 200, 200}, {150, 190, 230},
      {200, 60, 160}, {200, 200, 60}, {150, 190, 230}, {40, 90, 150},  {80, 140, 220}, {60, 60, 60},
      {150, 60, 40},  {220, 140, 80}, {60, 60, 60}};
  std::vector<std::pair<double, int>> order;
  order.reserve(static_cast<std::size_t>(mesh.triangle_count));
  for (int t = 0; t < mesh.triangle_count; ++t) {
    const auto& tri = mesh.triangles[t];
    order.push_back({(v[tri[0]] + v[tri[1]] + v[tri[2]]).dot(toward_viewer), t});
  }
  std::sort(order.begin(), order.end());
  const double w = img.cols, h = img.rows;
  for (const auto& [depth, t] : order) {
    const auto& tri = mesh.triangles[t];
    const Eigen::Vector3d n = (v[tri[1]] - v[tri[0]]).cross(v[tri[2]] - v[tri[0]]);
    if (n.norm() < 1e-12) continue;
    const double lambert = std::max(0.0, n.normalized().dot(toward_viewer));
    cv::Point pts[3];
    for (int k = 0; k < 3; ++k) {
      const Eigen::Vector3d& p = v[tri[k]];
      pts[k] = cv::Point(static_cast<int>(w / 2 + (p.dot(right) - centre) * pixels_per_m),
                         static_cast<int>(h - 10 - p.z() * pixels_per_m));
    }
    const cv::Scalar c = kColours[mesh.triangle_segment[t]] * (0.35 + 0.65 * lambert);
    cv::fillConvexPoly(img, pts, 3, c, cv::LINE_AA);
  }
  cv::line(img, cv::Point(0, static_cast<int>(h - 10)), cv::Point(img.cols, static_cast<int>(h - 10)),
           cv::Scalar(120, 120, 120));
}

hullcap::Status write_sheet(const std::string& path, const hullcap::sim::GroundTruthMotion& gt, int count) {
  static hullcap::body::BodyMesh mesh;
  hullcap::body::build_mesh(gt.shape, mesh);
  std::vector<Eigen::Vector3d> v(static_cast<std::size_t>(mesh.vertex_count));
  const int n = static_cast<int>(gt.poses.size());
  count = std::min(count, n);
  std::vector<std::vector<cv::Mat>> rows(2);
  std::vector<std::vector<std::string>> labels(2);
  for (int i = 0; i < count; ++i) {
    const int f = count == 1 ? 0 : static_cast<int>(std::lround(static_cast<double>(i) * (n - 1) / (count - 1)));
    hullcap::body::Skeleton sk;
    hullcap::body::forward_kinematics(gt.shape, gt.poses[static_cast<std::size_t>(f)], sk);
    hullcap::body::pose_mesh(mesh, sk, v);
    const double ppm = 480 / 2.4;
    // Side view from the performer's right (forward = image right), front view.
    cv::Mat side(480, 600, CV_8UC3, cv::Scalar(235, 235, 235)), front(480, 600, CV_8UC3, cv::Scalar(235, 235, 235));
    draw_view(side, mesh, v, Eigen::Vector3d::UnitX(), -Eigen::Vector3d::UnitY(), 0.0, ppm);
    draw_view(front, mesh, v, Eigen::Vector3d::UnitY(), Eigen::Vector3d::UnitX(), 0.0, ppm);
    char label[96];
    std::snprintf(label, sizeof label, "frame %d (%.2f s) side", f, f / gt.fps);
    rows[0].push_back(side);
    labels[0].push_back(label);
    std::snprintf(label, sizeof label, "frame %d front", f);
    rows[1].push_back(front);
    labels[1].push_back(label);
  }
  return hullcap::tools::write_png(path, hullcap::tools::contact_sheet(rows, 300, 240, labels));
}

int run_export(Args& args) {
  if (args.help_requested()) {
    std::printf("%s", kHelp);
    return 0;
  }
  const auto sequence = args.value("sequence");
  const auto motion = args.value("motion");
  const auto start = args.number("start", 0.0, 1e6);
  const auto frames = args.integer("frames", 1, 1000000);
  const auto height = args.number("height", 1.0, 2.5);
  const auto bvh_out = args.value("bvh");
  const auto csv_out = args.value("csv");
  const auto sheet_out = args.value("sheet");
  const auto sheet_frames = args.integer("sheet-frames", 1, 24);
  const std::string shared = args.value_or("shared", hullcap::tools::shared_dir());
  if (!args.finish()) return hullcap::tools::usage_error(args, args.error());
  if (!args.positional().empty()) return hullcap::tools::usage_error(args, "unexpected argument '" + args.positional()[0] + "'");
  if (sequence.has_value() == motion.has_value())
    return hullcap::tools::usage_error(args, "give exactly one of --sequence NAME or --motion FILE.bvh");
  if (sequence && (start || frames))
    return hullcap::tools::usage_error(args, "--start/--frames apply to --motion (a sequence has its own window)");
  if (!bvh_out && !csv_out && !sheet_out)
    return hullcap::tools::usage_error(args, "nothing to write: give --bvh OUT, --csv OUT and/or --sheet OUT.png");

  hullcap::sim::MotionOptions options;
  if (height) options.height_m = *height;
  auto gt = sequence ? hullcap::sim::load_benchmark_sequence(*sequence, shared, options)
                     : hullcap::sim::load_bvh_motion(*motion, start, frames ? std::optional<int>(static_cast<int>(*frames))
                                                                           : std::nullopt,
                                                     options);
  if (!gt) return hullcap::tools::input_error(gt.error().text());

  // Both texts first, then the writes (each atomic).
  std::string bvh_text, csv_text;
  if (bvh_out) bvh_text = hullcap::motion_export::format_model_bvh(gt->shape, gt->poses, gt->fps);
  if (csv_out) csv_text = hullcap::motion_export::format_joint_csv(gt->poses, gt->fps);
  if (bvh_out) {
    if (auto s = hullcap::hal::write_file_atomic(*bvh_out, bvh_text); !s) return hullcap::tools::input_error(s.error().text());
    std::printf("wrote %s (BVH, %zu frames at %g fps, %d joints)\n", bvh_out->c_str(), gt->poses.size(), gt->fps,
                hullcap::body::kSegments);
  }
  if (csv_out) {
    if (auto s = hullcap::hal::write_file_atomic(*csv_out, csv_text); !s) return hullcap::tools::input_error(s.error().text());
    std::printf("wrote %s (CSV, %zu rows, %d DOF: mm and degrees)\n", csv_out->c_str(), gt->poses.size(),
                hullcap::body::kDofs);
  }
  if (sheet_out) {
    if (auto s = write_sheet(*sheet_out, *gt, sheet_frames ? static_cast<int>(*sheet_frames) : 8); !s)
      return hullcap::tools::input_error(s.error().text());
    std::printf("wrote %s (the model from the side and the front)\n", sheet_out->c_str());
  }
  std::printf("motion: %s (%s from %.2f s), performer %.2f m; retarget loss vs the CMU joints %.1f mm mean, %.1f mm max\n",
              gt->name.c_str(), gt->clip.c_str(), gt->start_s, gt->shape.height, gt->retarget_mean_mm,
              gt->retarget_max_mm);
  return 0;
}

}  // namespace

HULLCAP_COMMAND("export", "write a motion as BVH of the body model and CSV of joint angles", run_export);
