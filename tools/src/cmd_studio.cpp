// `hullcap studio`: render a pose sequence in the virtual studio to a folder
// (frames as PNG and YUYV, silhouette and shadow masks, ground truth, a
// contact sheet). The folder is written as DIR.tmp and renamed at the end,
// so a failed run leaves no half-written DIR.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "command.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "hullcap/sim/studio.hpp"
#include "render_util.hpp"

namespace {

namespace fs = std::filesystem;
using hullcap::tools::Args;
using namespace hullcap;

constexpr const char* kHelp =
    "usage: hullcap studio (--sequence NAME | --motion FILE.bvh) --out DIR [options]\n"
    "Renders a pose sequence from every camera of a rig in the virtual studio.\n"
    "  --sequence NAME   a benchmark sequence of ../shared/benchmark/paper_sequences.json\n"
    "                    (linear_walk, circular_walk, run, gymnastic, bow, cartwheel)\n"
    "  --motion FILE     any CMU-style BVH file, centred in the active area\n"
    "  --start SECONDS   time in the clip where the window starts (sequence: its own start)\n"
    "  --frames N        number of frames at 25 fps (sequence: its own count; BVH: the whole clip)\n"
    "  --rig FILE        rig file (default: the project's paper-5cam rig)\n"
    "  --cameras LIST    render only these camera indices of the rig, e.g. 0,4\n"
    "  --seed N          noise seed (default 1); same seed, same bytes\n"
    "  --empty N         empty-scene frames per camera for background learning (default 200)\n"
    "  --noise SIGMA     sensor noise, std dev of Y in 8-bit units (default 2)\n"
    "  --no-shadows      no cast shadow\n"
    "  --drift           slow illumination drift (+-4 % over 20 s)\n"
    "  --height M        performer height in metres (default 1.80, the paper's dummy)\n"
    "  --shared DIR      the shared folder (default ../shared beside the source tree)\n"
    "  --out DIR         output folder (replaced if it holds an earlier studio output)\n"
    "Writes DIR/cam<k>/frame_NNNN.png|.yuyv, silhouette_NNNN.png, shadow_NNNN.png, empty.yuyv,\n"
    "DIR/ground_truth.csv (32 DOF per frame), mesh_vertices.f32 + mesh.json, rig.rig, studio.json,\n"
    "contact_sheet.png and contact_sheet_masks.png (docs/studio.md).\n";

std::string frame_name(const char* stem, int frame, const char* ext) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%s_%04d.%s", stem, frame, ext);
  return buf;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

int fail_and_clean(const fs::path& tmp, const std::string& message) {
  std::error_code ec;
  fs::remove_all(tmp, ec);
  return tools::input_error(message);
}

int run_studio(Args& args) {
  if (args.help_requested()) {
    std::printf("%s", kHelp);
    return 0;
  }
  const auto sequence = args.value("sequence");
  const auto motion_file = args.value("motion");
  const auto start = args.number("start", 0, 1e6);
  const auto frames = args.integer("frames", 1, 1000000);
  const auto rig_path = args.value("rig");
  const auto camera_list = args.int_list("cameras", 0, 63);
  const auto seed = args.integer("seed", 0, 0x7fffffffffffffffL);
  const auto empty = args.integer("empty", 0, 100000);
  const auto noise = args.number("noise", 0, 30);
  const bool no_shadows = args.flag("no-shadows");
  const bool drift = args.flag("drift");
  const auto height = args.number("height", 1.0, 2.5);
  const std::string shared = args.value_or("shared", tools::shared_dir());
  const auto out = args.value("out");
  if (!args.finish()) return tools::usage_error(args, args.error());
  if (sequence.has_value() == motion_file.has_value())
    return tools::usage_error(args, "give exactly one of --sequence NAME and --motion FILE.bvh (see --help)");
  if (!out || out->empty()) return tools::usage_error(args, "needs --out DIR");

  // Inputs first: nothing is written until they are all good.
  const std::string rig_file = rig_path ? *rig_path : hal::default_rig_path();
  auto rig = hal::load_rig_file(rig_file);
  if (!rig) return tools::input_error(rig.error().text());
  if (camera_list) {
    Rig subset = *rig;
    subset.cameras.clear();
    for (int c : *camera_list) {
      if (c >= static_cast<int>(rig->cameras.size()))
        return tools::usage_error(args, "--cameras " + std::to_string(c) + ": the rig " + rig_file + " has " +
                                            std::to_string(rig->cameras.size()) + " cameras");
      subset.cameras.push_back(rig->cameras[c]);
    }
    rig = std::move(subset);
  }

  sim::MotionOptions motion_options;
  if (height) motion_options.height_m = *height;
  motion_options.centre_x = 0.5 * (rig->active_volume.min.x() + rig->active_volume.max.x());
  motion_options.centre_y = 0.5 * (rig->active_volume.min.y() + rig->active_volume.max.y());
  Result<sim::GroundTruthMotion> motion = make_error("", "", "");
  if (sequence) {
    motion = sim::load_benchmark_sequence(*sequence, shared, motion_options);
    if (motion && (start || frames)) {
      // Another window of the sequence's clip.
      const std::string clip = (fs::path(shared) / "data" / "mocap" / motion->clip).string();
      const double s = start ? *start : motion->start_s;
      const int n = frames ? static_cast<int>(*frames) : static_cast<int>(motion->poses.size());
      const std::string name = motion->name, paper = motion->paper;
      motion = sim::load_bvh_motion(clip, s, n, motion_options);
      if (motion) {
        motion->name = name;
        motion->paper = paper;
      }
    }
  } else {
    motion = sim::load_bvh_motion(*motion_file, start ? std::optional<double>(*start) : std::nullopt,
                                  frames ? std::optional<int>(static_cast<int>(*frames)) : std::nullopt,
                                  motion_options);
  }
  if (!motion) return tools::input_error(motion.error().text());
  if (motion->poses.empty()) return tools::input_error(motion->name + ": the window holds no frames");

  const fs::path out_dir(*out);
  std::error_code ec;
  if (fs::exists(out_dir, ec) && !fs::exists(out_dir / "studio.json", ec) && !fs::is_empty(out_dir, ec))
    return tools::input_error(out_dir.string() +
                              ": exists and is not a studio output (no studio.json); refusing to replace it");

  sim::StudioOptions options;
  if (seed) options.seed = static_cast<std::uint64_t>(*seed);
  if (noise) {
    options.noise_sigma = *noise;
    options.chroma_noise_sigma = *noise * 0.75;
  }
  options.shadows = !no_shadows;
  options.illumination_drift = drift;
  options.frame_rate_hz = motion->fps;
  sim::Studio studio;
  if (auto st = studio.init(*rig, motion->shape, options); !st) return tools::input_error(st.error().text());

  const fs::path tmp = out_dir.string() + ".tmp";
  fs::remove_all(tmp, ec);
  fs::create_directories(tmp, ec);
  if (ec) return tools::input_error(tmp.string() + ": cannot create the folder: " + ec.message());
  const int cameras = studio.camera_count();
  const int frame_count = static_cast<int>(motion->poses.size());
  const int empty_count = empty ? static_cast<int>(*empty) : 200;
  for (int c = 0; c < cameras; ++c) {
    fs::create_directories(tmp / rig->cameras[c].name, ec);
    if (ec) return fail_and_clean(tmp, (tmp / rig->cameras[c].name).string() + ": " + ec.message());
  }

  // Contact sheet: up to 6 frames spread over the sequence, one row per camera.
  std::vector<int> sheet_frames;
  const int sheet_cols = std::min(6, frame_count);
  for (int k = 0; k < sheet_cols; ++k)
    sheet_frames.push_back(sheet_cols == 1 ? 0 : k * (frame_count - 1) / (sheet_cols - 1));
  std::vector<std::vector<cv::Mat>> sheet(cameras), sheet_masks(cameras);
  std::vector<std::vector<std::string>> sheet_labels(cameras);

  const body::BodyMesh& mesh = studio.mesh();
  std::vector<float> vertices_out;
  vertices_out.reserve(static_cast<std::size_t>(frame_count) * mesh.vertex_count * 3);
  std::vector<double> render_ms;
  std::vector<long> silhouette_sum(cameras, 0), shadow_sum(cameras, 0);

  tools::ProgressBar bar("studio " + motion->name, static_cast<long>(frame_count + empty_count) * cameras);
  long done = 0;
  std::vector<std::uint8_t> yuyv;
  for (int f = 0; f < frame_count; ++f) {
    const body::Pose& pose = motion->poses[f];
    studio.set_pose(pose);
    for (const Eigen::Vector3d& v : studio.posed_vertices())
      for (int k = 0; k < 3; ++k) vertices_out.push_back(static_cast<float>(v[k]));
    for (int c = 0; c < cameras; ++c) {
      const int w = studio.width(c), h = studio.height(c);
      yuyv.resize(studio.frame_bytes(c));
      cv::Mat silhouette(h, w, CV_8U), shadow(h, w, CV_8U);
      const MaskView sil_view{silhouette.ptr<std::uint8_t>(), w, h, static_cast<std::ptrdiff_t>(silhouette.step)};
      const MaskView sh_view{shadow.ptr<std::uint8_t>(), w, h, static_cast<std::ptrdiff_t>(shadow.step)};
      const auto t0 = std::chrono::steady_clock::now();
      const sim::RenderStats stats = studio.render(c, pose, f, yuyv.data(), sil_view, sh_view);
      render_ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      silhouette_sum[c] += stats.silhouette_pixels;
      shadow_sum[c] += stats.shadow_pixels;
      const fs::path dir = tmp / rig->cameras[c].name;
      const cv::Mat bgr = tools::yuyv_to_bgr(yuyv.data(), w, h);
      for (const Status& st : {tools::write_bytes((dir / frame_name("frame", f, "yuyv")).string(), yuyv.data(), yuyv.size()),
                               tools::write_png((dir / frame_name("frame", f, "png")).string(), bgr),
                               tools::write_png((dir / frame_name("silhouette", f, "png")).string(), silhouette),
                               tools::write_png((dir / frame_name("shadow", f, "png")).string(), shadow)})
        if (!st) return fail_and_clean(tmp, st.error().text());
      if (std::find(sheet_frames.begin(), sheet_frames.end(), f) != sheet_frames.end()) {
        cv::Mat annotated = bgr.clone();
        tools::draw_mask_outline(annotated, shadow, cv::Scalar(255, 0, 255));
        tools::draw_mask_outline(annotated, silhouette, cv::Scalar(0, 255, 0));
        sheet[c].push_back(annotated);
        cv::Mat masks = silhouette.clone();
        masks.setTo(110, shadow);
        sheet_masks[c].push_back(masks);
        char label[64];
        std::snprintf(label, sizeof label, "%s frame %d", rig->cameras[c].name.c_str(), f);
        sheet_labels[c].push_back(label);
      }
      bar.update(++done);
    }
  }
  // Empty-scene frames: one raw file per camera, frames back to back.
  for (int c = 0; c < cameras && empty_count > 0; ++c) {
    const fs::path path = tmp / rig->cameras[c].name / "empty.yuyv";
    std::FILE* file = std::fopen(path.c_str(), "wb");
    if (!file) return fail_and_clean(tmp, path.string() + ": cannot create the file");
    yuyv.resize(studio.frame_bytes(c));
    bool ok = true;
    for (int i = 0; i < empty_count && ok; ++i) {
      studio.render_empty(c, i, yuyv.data());
      ok = std::fwrite(yuyv.data(), 1, yuyv.size(), file) == yuyv.size();
      bar.update(++done);
    }
    if (std::fclose(file) != 0 || !ok) return fail_and_clean(tmp, path.string() + ": write failed (disk full?)");
  }
  bar.finish();

  // Ground truth.
  std::string csv = "frame,time_s";
  for (const auto& d : body::dof_table()) csv += "," + std::string(d.name);
  csv += "\n";
  for (int f = 0; f < frame_count; ++f) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%d,%.4f", f, f / motion->fps);
    csv += buf;
    for (int d = 0; d < body::kDofs; ++d) {
      std::snprintf(buf, sizeof buf, ",%.9g", motion->poses[f][d]);
      csv += buf;
    }
    csv += "\n";
  }
  JsonValue mesh_json = JsonValue::new_object();
  mesh_json.set("vertices_file", "mesh_vertices.f32");
  mesh_json.set("layout", "float32 little-endian, [frame][vertex][x, y, z], world frame, metres");
  mesh_json.set("frames", frame_count);
  mesh_json.set("vertex_count", mesh.vertex_count);
  mesh_json.set("triangle_count", mesh.triangle_count);
  JsonValue segment_names = JsonValue::new_array(), vertex_segment = JsonValue::new_array(),
            triangles = JsonValue::new_array(), triangle_segment = JsonValue::new_array();
  for (auto n : body::kSegmentNames) segment_names.push(std::string(n));
  for (int v = 0; v < mesh.vertex_count; ++v) vertex_segment.push(static_cast<int>(mesh.vertex_segment[v]));
  for (int t = 0; t < mesh.triangle_count; ++t) {
    JsonValue tri = JsonValue::new_array();
    for (int k = 0; k < 3; ++k) tri.push(static_cast<int>(mesh.triangles[t][k]));
    triangles.push(std::move(tri));
    triangle_segment.push(static_cast<int>(mesh.triangle_segment[t]));
  }
  mesh_json.set("segments", std::move(segment_names));
  mesh_json.set("vertex_segment", std::move(vertex_segment));
  mesh_json.set("triangle_segment", std::move(triangle_segment));
  mesh_json.set("triangles", std::move(triangles));

  const double ms_per_camera_frame = median(render_ms);
  JsonValue summary = JsonValue::new_object();
  summary.set("format", "hullcap studio output 1");
  summary.set("sequence", motion->name);
  summary.set("clip", motion->clip);
  summary.set("start_s", motion->start_s);
  summary.set("paper", motion->paper);
  summary.set("fps", motion->fps);
  summary.set("frames", frame_count);
  summary.set("empty_frames", empty_count);
  summary.set("seed", static_cast<double>(options.seed));
  summary.set("noise_sigma", options.noise_sigma);
  summary.set("chroma_noise_sigma", options.chroma_noise_sigma);
  summary.set("shadows", options.shadows);
  summary.set("illumination_drift", options.illumination_drift);
  summary.set("ambient", options.ambient);
  summary.set("performer_height_m", motion->shape.height);
  summary.set("retarget_mean_mm", motion->retarget_mean_mm);
  summary.set("retarget_max_mm", motion->retarget_max_mm);
  summary.set("rig", rig_file);
  summary.set("pose_units", "root_x, root_y, root_z in metres; every other DOF in radians (docs/body-model.md)");
  summary.set("yuyv", "YUYV 4:2:2, BT.601 limited range, width*height*2 bytes per frame, no row padding");
  summary.set("median_render_ms_per_camera_frame", ms_per_camera_frame);
  JsonValue cams = JsonValue::new_array();
  for (int c = 0; c < cameras; ++c) {
    JsonValue cam = JsonValue::new_object();
    cam.set("name", rig->cameras[c].name);
    cam.set("width", studio.width(c));
    cam.set("height", studio.height(c));
    cam.set("mean_silhouette_pixels", static_cast<double>(silhouette_sum[c]) / frame_count);
    cam.set("mean_shadow_pixels", static_cast<double>(shadow_sum[c]) / frame_count);
    cams.push(std::move(cam));
  }
  summary.set("cameras", std::move(cams));

  const cv::Mat sheet_image = tools::contact_sheet(sheet, 213, 160, sheet_labels);
  const cv::Mat sheet_masks_image = tools::contact_sheet(sheet_masks, 213, 160, sheet_labels);
  const std::string mesh_text = format_json(mesh_json, 0) + "\n", rig_text = format_rig(*rig);
  for (const Status& st :
       {tools::write_bytes((tmp / "ground_truth.csv").string(), csv.data(), csv.size()),
        tools::write_bytes((tmp / "mesh_vertices.f32").string(), vertices_out.data(), vertices_out.size() * sizeof(float)),
        tools::write_bytes((tmp / "mesh.json").string(), mesh_text.data(), mesh_text.size()),
        tools::write_bytes((tmp / "rig.rig").string(), rig_text.data(), rig_text.size()),
        tools::write_png((tmp / "contact_sheet.png").string(), sheet_image),
        tools::write_png((tmp / "contact_sheet_masks.png").string(), sheet_masks_image)})
    if (!st) return fail_and_clean(tmp, st.error().text());
  // studio.json last: its presence marks a complete output.
  const std::string summary_text = format_json(summary) + "\n";
  if (auto st = tools::write_bytes((tmp / "studio.json").string(), summary_text.data(), summary_text.size()); !st)
    return fail_and_clean(tmp, st.error().text());

  fs::remove_all(out_dir, ec);
  if (ec) return fail_and_clean(tmp, out_dir.string() + ": cannot replace the earlier output: " + ec.message());
  fs::rename(tmp, out_dir, ec);
  if (ec) return fail_and_clean(tmp, out_dir.string() + ": cannot move the output into place: " + ec.message());

  std::printf("studio: %s (%s from %.2f s, %d frames at %g fps) x %d cameras, seed %llu -> %s/\n",
              motion->name.c_str(), motion->clip.c_str(), motion->start_s, frame_count, motion->fps, cameras,
              static_cast<unsigned long long>(options.seed), out_dir.c_str());
  std::printf("  %s/<camera>/frame_NNNN.png|.yuyv   camera frames (PNG to look at, YUYV 4:2:2 as cameras deliver)\n",
              out_dir.c_str());
  std::printf("  %s/<camera>/silhouette_NNNN.png, shadow_NNNN.png   exact masks (255 = performer / cast shadow)\n",
              out_dir.c_str());
  if (empty_count > 0)
    std::printf("  %s/<camera>/empty.yuyv   %d empty-scene frames back to back (background learning)\n",
                out_dir.c_str(), empty_count);
  std::printf("  %s/ground_truth.csv   the 32 DOF per frame (metres, radians)\n", out_dir.c_str());
  std::printf("  %s/mesh_vertices.f32 + mesh.json   posed mesh vertices per frame (%d vertices, %d triangles)\n",
              out_dir.c_str(), mesh.vertex_count, mesh.triangle_count);
  std::printf("  %s/contact_sheet.png, contact_sheet_masks.png   overview; studio.json: settings and figures\n",
              out_dir.c_str());
  std::printf("  cameras: ");
  for (int c = 0; c < cameras; ++c) std::printf("%s%s", c ? ", " : "", rig->cameras[c].name.c_str());
  std::printf("; render %.2f ms per camera-frame (median, %dx%d)\n", ms_per_camera_frame, studio.width(0),
              studio.height(0));
  return 0;
}

}  // namespace

HULLCAP_COMMAND("studio", "render a sequence in the virtual studio (frames, masks, ground truth)", run_studio);
