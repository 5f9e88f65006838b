// `hullcap render`: pictures of what the box sees, like the paper's Figs. 10
// and 11: per frame the camera image with the silhouette outline and the
// model projected on it, the voxel volume, and the model alone; a contact
// sheet and an MP4 for the sequence; and plots of the background model's
// thresholds (to find noisy pixels in a real room).
//
// Input: a folder written by `hullcap studio` (frames, masks, rig.rig,
// ground_truth.csv, empty.yuyv). Poses drawn: the ground truth, or any CSV
// of the same layout (--poses, e.g. fitted poses from an evaluation).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "command.hpp"
#include "hullcap/core/body_model.hpp"
#include "hullcap/core/carve.hpp"
#include "hullcap/core/silhouette.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "render_util.hpp"

namespace {

namespace fs = std::filesystem;
using hullcap::tools::Args;
using namespace hullcap;

constexpr const char* kHelp =
    "usage: hullcap render --studio DIR --out OUT [options]\n"
    "Pictures like the paper's Figs. 10/11 from a `hullcap studio` folder: per frame the camera\n"
    "image with the silhouette outline and the model projected on it | the voxel volume | the\n"
    "model alone; a contact sheet and an MP4 of the sequence; background-threshold plots.\n"
    "  --studio DIR       folder written by `hullcap studio`\n"
    "  --camera K         camera index in that folder's rig (default 0)\n"
    "  --frames LIST      frame numbers, e.g. 0,10,20 (default: every frame)\n"
    "  --poses FILE.csv   poses to draw (columns frame,time_s and the 32 DOF names; default:\n"
    "                     DIR/ground_truth.csv)\n"
    "  --masks KIND       extracted (default when DIR has empty.yuyv: the box's background model\n"
    "                     learned from the empty frames) or truth (the studio's exact masks)\n"
    "  --voxel-size M     voxel edge for the volume panel (default 0.03)\n"
    "  --no-video         no MP4\n"
    "Writes OUT/frame_NNNN.png, OUT/contact_sheet.png, OUT/sequence.mp4 and\n"
    "OUT/thresholds_<camera>.png (T_Y, T_U, T_V per pixel; when DIR has empty.yuyv).\n";

// ---- poses CSV ------------------------------------------------------------

Result<std::map<int, body::Pose>> read_poses_csv(const std::string& path) {
  auto text = hal::read_file(path);
  if (!text) return text.error();
  std::istringstream in(*text);
  std::string line;
  int line_no = 0;
  std::vector<int> column_dof;  // column -> DOF index, -1 frame, -2 ignored
  int frame_column = -1;
  std::map<int, body::Pose> poses;
  auto split = [](const std::string& s) {
    std::vector<std::string> out;
    std::string item;
    std::istringstream ss(s);
    while (std::getline(ss, item, ',')) {
      while (!item.empty() && (item.back() == '\r' || item.back() == ' ')) item.pop_back();
      out.push_back(item);
    }
    return out;
  };
  while (std::getline(in, line)) {
    ++line_no;
    if (line.empty() || line[0] == '#') continue;
    const auto cells = split(line);
    if (column_dof.empty()) {
      std::vector<bool> seen(body::kDofs, false);
      for (std::size_t c = 0; c < cells.size(); ++c) {
        int dof = -2;
        if (cells[c] == "frame") {
          frame_column = static_cast<int>(c);
          dof = -1;
        }
        for (int d = 0; d < body::kDofs; ++d)
          if (cells[c] == body::dof_table()[d].name) {
            dof = d;
            seen[d] = true;
          }
        column_dof.push_back(dof);
      }
      if (frame_column < 0) return make_error(path, "line " + std::to_string(line_no), "no 'frame' column in the header");
      for (int d = 0; d < body::kDofs; ++d)
        if (!seen[d])
          return make_error(path, "line " + std::to_string(line_no),
                            "no column '" + std::string(body::dof_table()[d].name) + "' in the header");
      continue;
    }
    if (cells.size() != column_dof.size())
      return make_error(path, "line " + std::to_string(line_no),
                        "expected " + std::to_string(column_dof.size()) + " fields, found " + std::to_string(cells.size()));
    body::Pose pose = body::Pose::Zero();
    int frame = 0;
    for (std::size_t c = 0; c < cells.size(); ++c) {
      if (column_dof[c] == -2) continue;
      char* end = nullptr;
      const double v = std::strtod(cells[c].c_str(), &end);
      if (cells[c].empty() || *end != '\0' || !std::isfinite(v))
        return make_error(path, "line " + std::to_string(line_no) + " column " + std::to_string(c + 1),
                          "'" + cells[c] + "' is not a number");
      if (column_dof[c] == -1) frame = static_cast<int>(v);
      else pose[column_dof[c]] = v;
    }
    poses[frame] = pose;
  }
  if (column_dof.empty()) return make_error(path, "", "empty file (no header)");
  return poses;
}

// ---- drawing ----------------------------------------------------------------

// Maps full-image pixels into the zoomed crop.
struct View {
  cv::Rect crop;
  double scale = 1;
  cv::Point2d to_canvas(const Eigen::Vector2d& px) const {
    return {(px.x() - crop.x + 0.5) * scale, (px.y() - crop.y + 0.5) * scale};
  }
  cv::Size size() const {
    return {static_cast<int>(std::lround(crop.width * scale)), static_cast<int>(std::lround(crop.height * scale))};
  }
};

struct Polygon {
  double depth;
  std::vector<cv::Point> points;
  cv::Scalar colour;
};

void fill_polygons(cv::Mat& canvas, std::vector<Polygon>& polys) {
  std::sort(polys.begin(), polys.end(), [](const Polygon& a, const Polygon& b) { return a.depth > b.depth; });
  for (const Polygon& p : polys) cv::fillConvexPoly(canvas, p.points, p.colour, cv::LINE_AA, 4);
}

cv::Point shifted(const cv::Point2d& p) { return {static_cast<int>(std::lround(p.x * 16)), static_cast<int>(std::lround(p.y * 16))}; }

// The shaded mesh seen by the camera (painter's algorithm, back faces culled).
std::vector<Polygon> mesh_polygons(const Camera& cam, const View& view, const body::BodyMesh& mesh,
                                   const std::vector<Eigen::Vector3d>& vertices) {
  static const cv::Scalar kSegmentColour[body::kSegments] = {
      {60, 140, 200}, {200, 120, 60}, {120, 170, 230}, {80, 180, 80}, {60, 200, 200}, {40, 120, 200},
      {80, 80, 220},  {200, 80, 200}, {40, 120, 200}, {200, 200, 60}, {160, 100, 40}, {90, 90, 90},
      {100, 60, 200}, {60, 160, 160}, {90, 90, 90}};
  const Eigen::Vector3d eye = cam.center_world();
  const Eigen::Vector3d light = Eigen::Vector3d(0.3, 0.2, 1.0).normalized();
  std::vector<Polygon> polys;
  polys.reserve(mesh.triangle_count);
  for (int t = 0; t < mesh.triangle_count; ++t) {
    const auto& tri = mesh.triangles[t];
    const Eigen::Vector3d &a = vertices[tri[0]], &b = vertices[tri[1]], &c = vertices[tri[2]];
    const Eigen::Vector3d n = (b - a).cross(c - a).normalized();
    const Eigen::Vector3d centre = (a + b + c) / 3.0;
    if (n.dot(centre - eye) >= 0) continue;  // back face
    Polygon p;
    bool ok = true;
    for (int k = 0; k < 3 && ok; ++k) {
      Eigen::Vector2d px;
      ok = cam.project(vertices[tri[k]], px);
      p.points.push_back(shifted(view.to_canvas(px)));
    }
    if (!ok) continue;
    const double shade = 0.45 + 0.55 * std::max(0.0, n.dot(light)) + 0.15 * std::max(0.0, -n.dot((centre - eye).normalized()));
    p.colour = kSegmentColour[mesh.triangle_segment[t]] * std::min(1.0, shade);
    p.depth = (centre - eye).norm();
    polys.push_back(std::move(p));
  }
  return polys;
}

// The voxel volume as cubes (faces towards the camera), coloured by part.
std::vector<Polygon> voxel_polygons(const Camera& cam, const View& view, const VoxelSet& voxels, double size) {
  const Eigen::Vector3d eye = cam.center_world();
  static const int kFaces[6][4] = {{0, 2, 6, 4}, {1, 5, 7, 3}, {0, 4, 5, 1}, {2, 3, 7, 6}, {0, 1, 3, 2}, {4, 6, 7, 5}};
  static const Eigen::Vector3d kNormals[6] = {{-1, 0, 0}, {1, 0, 0}, {0, -1, 0}, {0, 1, 0}, {0, 0, -1}, {0, 0, 1}};
  const Eigen::Vector3d light = Eigen::Vector3d(0.3, 0.2, 1.0).normalized();
  std::vector<Polygon> polys;
  const auto centres = voxels.centers();
  const auto parts = voxels.parts();
  for (std::size_t i = 0; i < centres.size(); ++i) {
    const Eigen::Vector3d c = centres[i].cast<double>();
    Eigen::Vector2d corner_px[8];
    bool ok = true;
    for (int k = 0; k < 8 && ok; ++k) {
      const Eigen::Vector3d corner = c + 0.5 * size * Eigen::Vector3d((k & 1) ? 1 : -1, (k & 2) ? 1 : -1, (k & 4) ? 1 : -1);
      ok = cam.project(corner, corner_px[k]);
    }
    if (!ok) continue;
    const bool main_part = parts.empty() || parts[i] == 0;
    const cv::Scalar base = main_part ? cv::Scalar(210, 190, 160) : cv::Scalar(60, 60, 230);
    for (int f = 0; f < 6; ++f) {
      const Eigen::Vector3d face_centre = c + 0.5 * size * kNormals[f];
      if (kNormals[f].dot(face_centre - eye) >= 0) continue;
      Polygon p;
      for (int k = 0; k < 4; ++k) p.points.push_back(shifted(view.to_canvas(corner_px[kFaces[f][k]])));
      p.colour = base * (0.35 + 0.65 * std::max(0.0, kNormals[f].dot(light)) + 0.2);
      p.depth = (face_centre - eye).norm();
      polys.push_back(std::move(p));
    }
  }
  return polys;
}

cv::Mat heat_map(const std::vector<float>& values, int w, int h, float vmax, const std::string& title) {
  cv::Mat grey(h, w, CV_8U);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      grey.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>(std::clamp(values[y * w + x] / vmax * 255.0f, 0.0f, 255.0f));
  cv::Mat colour;
  cv::applyColorMap(grey, colour, cv::COLORMAP_VIRIDIS);
  // Colour bar along the bottom with its scale.
  cv::Mat bar(36, w, CV_8UC3, cv::Scalar(255, 255, 255));
  cv::Mat ramp(1, 256, CV_8U);
  for (int i = 0; i < 256; ++i) ramp.at<std::uint8_t>(0, i) = static_cast<std::uint8_t>(i);
  cv::Mat ramp_colour;
  cv::applyColorMap(ramp, ramp_colour, cv::COLORMAP_VIRIDIS);
  cv::resize(ramp_colour, ramp_colour, cv::Size(w - 80, 12), 0, 0, cv::INTER_NEAREST);
  ramp_colour.copyTo(bar(cv::Rect(40, 4, w - 80, 12)));
  char lo[32], hi[32];
  std::snprintf(lo, sizeof lo, "0");
  std::snprintf(hi, sizeof hi, "%.0f", vmax);
  cv::putText(bar, lo, {40, 32}, cv::FONT_HERSHEY_SIMPLEX, 0.4, {0, 0, 0}, 1, cv::LINE_AA);
  cv::putText(bar, hi, {w - 60, 32}, cv::FONT_HERSHEY_SIMPLEX, 0.4, {0, 0, 0}, 1, cv::LINE_AA);
  cv::putText(bar, title, {w / 2 - 120, 32}, cv::FONT_HERSHEY_SIMPLEX, 0.4, {0, 0, 0}, 1, cv::LINE_AA);
  cv::Mat out;
  cv::vconcat(colour, bar, out);
  return out;
}

std::string frame_name(const char* stem, int frame, const char* ext) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%s_%04d.%s", stem, frame, ext);
  return buf;
}

int run_render(Args& args) {
  if (args.help_requested()) {
    std::printf("%s", kHelp);
    return 0;
  }
  const auto studio_dir = args.value("studio");
  const auto camera_index = args.integer("camera", 0, 63);
  const auto frame_list = args.int_list("frames", 0, 1000000);
  const auto poses_path = args.value("poses");
  const auto masks_kind = args.value("masks");
  const auto voxel_size = args.number("voxel-size", 0.01, 0.2);
  const bool no_video = args.flag("no-video");
  const auto out = args.value("out");
  if (!args.finish()) return tools::usage_error(args, args.error());
  if (!studio_dir) return tools::usage_error(args, "needs --studio DIR (a folder written by hullcap studio)");
  if (!out) return tools::usage_error(args, "needs --out OUT");
  if (masks_kind && *masks_kind != "extracted" && *masks_kind != "truth")
    return tools::usage_error(args, "--masks '" + *masks_kind + "': expected extracted or truth");

  const fs::path dir(*studio_dir);
  if (!fs::exists(dir / "studio.json"))
    return tools::input_error(dir.string() + ": not a studio output folder (no studio.json)");
  auto rig = hal::load_rig_file((dir / "rig.rig").string());
  if (!rig) return tools::input_error(rig.error().text());
  const int cam_index = camera_index ? static_cast<int>(*camera_index) : 0;
  if (cam_index >= static_cast<int>(rig->cameras.size()))
    return tools::usage_error(args, "--camera " + std::to_string(cam_index) + ": the rig in " + dir.string() +
                                        " has " + std::to_string(rig->cameras.size()) + " cameras");
  const Camera& cam = rig->cameras[cam_index];
  const int w = cam.intrinsics.width, h = cam.intrinsics.height;
  auto truth = read_poses_csv((dir / "ground_truth.csv").string());
  if (!truth) return tools::input_error(truth.error().text());
  auto drawn = poses_path ? read_poses_csv(*poses_path) : truth;
  if (!drawn) return tools::input_error(drawn.error().text());

  std::vector<int> frames;
  if (frame_list) frames = *frame_list;
  else
    for (const auto& [f, pose] : *truth) frames.push_back(f);
  for (int f : frames) {
    if (!truth->count(f))
      return tools::usage_error(args, "--frames: frame " + std::to_string(f) + " is not in " + dir.string());
    if (!fs::exists(dir / cam.name / frame_name("frame", f, "yuyv")))
      return tools::input_error((dir / cam.name / frame_name("frame", f, "yuyv")).string() + ": missing");
  }
  if (frames.empty()) return tools::input_error(dir.string() + ": no frames");

  // Silhouettes: the box's background model (learned from the empty frames)
  // or the studio's exact masks.
  const bool have_empty = fs::exists(dir / rig->cameras[0].name / "empty.yuyv");
  const bool extracted = masks_kind ? *masks_kind == "extracted" : have_empty;
  if (extracted && !have_empty)
    return tools::input_error(dir.string() + ": --masks extracted needs <camera>/empty.yuyv (studio --empty N)");
  const int cameras = static_cast<int>(rig->cameras.size());
  std::vector<BackgroundModel> models(cameras);
  std::vector<cv::Mat> thresholds_png;
  if (have_empty) {
    for (int c = 0; c < cameras; ++c) {
      const Camera& k = rig->cameras[c];
      const std::size_t bytes = static_cast<std::size_t>(k.intrinsics.width) * k.intrinsics.height * 2;
      auto empty = hal::read_file((dir / k.name / "empty.yuyv").string());
      if (!empty) return tools::input_error(empty.error().text());
      if (empty->size() < bytes || empty->size() % bytes != 0)
        return tools::input_error((dir / k.name / "empty.yuyv").string() + ": size is not a whole number of frames");
      if (auto st = models[c].init(k.intrinsics.width, k.intrinsics.height, {}); !st)
        return tools::input_error(st.error().text());
      if (auto st = use_floor_shadow_region(models[c], k, rig->active_volume, kShadowFloorMarginM); !st)
        return tools::input_error(st.error().text());
      models[c].begin_learning();
      for (std::size_t off = 0; off < empty->size(); off += bytes) {
        const YuyvView view{reinterpret_cast<const std::uint8_t*>(empty->data() + off), k.intrinsics.width,
                            k.intrinsics.height, 2 * k.intrinsics.width};
        if (auto st = models[c].learn(view); !st) return tools::input_error(st.error().text());
      }
      if (auto st = models[c].finish_learning(); !st) return tools::input_error(st.error().text());
    }
  }

  std::error_code ec;
  const fs::path out_dir(*out);
  const fs::path tmp = out_dir.string() + ".tmp";
  fs::remove_all(tmp, ec);
  fs::create_directories(tmp, ec);
  if (ec) return tools::input_error(tmp.string() + ": " + ec.message());
  auto fail = [&](const std::string& message) {
    fs::remove_all(tmp, ec);
    return tools::input_error(message);
  };

  // Threshold plots per camera: T_Y and the larger of T_U, T_V per pixel.
  if (have_empty) {
    for (int c = 0; c < cameras; ++c) {
      const Camera& k = rig->cameras[c];
      const int kw = k.intrinsics.width, kh = k.intrinsics.height;
      const auto& thr = models[c].threshold_q2();  // T_c * 4
      std::vector<float> ty(static_cast<std::size_t>(kw) * kh), tc(ty.size());
      for (int i = 0; i < kw * kh; ++i) {
        const int pair = i / 2;
        ty[i] = thr[2 * i] / 4.0f;
        tc[i] = std::max(thr[4 * pair + 1], thr[4 * pair + 3]) / 4.0f;
      }
      const float vmax = 16.0f;
      cv::Mat a = heat_map(ty, kw, kh, vmax, k.name + ": T_Y (8-bit levels)");
      cv::Mat b = heat_map(tc, kw, kh, vmax, k.name + ": max(T_U, T_V)");
      cv::Mat both;
      cv::hconcat(a, b, both);
      if (auto st = tools::write_png((tmp / ("thresholds_" + k.name + ".png")).string(), both); !st)
        return fail(st.error().text());
    }
  }

  // Volume intersection from every camera's silhouette.
  Carver carver;
  CarveConfig carve_config;
  carve_config.voxel_size_m = voxel_size ? *voxel_size : 0.03;
  carve_config.output = VoxelOutput::kBoundary;
  VoxelSet voxels;
  const bool can_carve = cameras >= 2;
  if (can_carve) {
    if (auto st = carver.init(*rig, carve_config); !st) return fail(st.error().text());
    if (auto st = voxels.init(carver.recommended_capacity()); !st) return fail(st.error().text());
  }

  body::BodyShape shape = body::default_body_shape();
  body::BodyMesh mesh;
  body::build_mesh(shape, mesh);
  body::Skeleton skeleton;
  std::vector<Eigen::Vector3d> vertices(mesh.vertex_count);

  // First pass: silhouettes per frame (every camera for carving) and the crop.
  struct FrameData {
    int frame;
    cv::Mat image;                 // camera cam_index, BGR
    std::vector<cv::Mat> masks;    // per camera
  };
  std::vector<FrameData> data;
  cv::Rect bbox;
  tools::ProgressBar bar("render", static_cast<long>(frames.size()) * 2);
  long done = 0;
  // Extraction runs over the frames in order (the model adapts as it goes).
  std::vector<int> ordered = frames;
  std::sort(ordered.begin(), ordered.end());
  for (int f : ordered) {
    FrameData fd;
    fd.frame = f;
    fd.masks.resize(cameras);
    for (int c = 0; c < cameras; ++c) {
      const Camera& k = rig->cameras[c];
      const fs::path dir_c = dir / k.name;
      if (extracted) {
        auto bytes = hal::read_file((dir_c / frame_name("frame", f, "yuyv")).string());
        if (!bytes) return fail(bytes.error().text());
        if (bytes->size() != static_cast<std::size_t>(k.intrinsics.width) * k.intrinsics.height * 2)
          return fail((dir_c / frame_name("frame", f, "yuyv")).string() + ": not a " + std::to_string(k.intrinsics.width) +
                      "x" + std::to_string(k.intrinsics.height) + " YUYV frame");
        const YuyvView view{reinterpret_cast<const std::uint8_t*>(bytes->data()), k.intrinsics.width,
                            k.intrinsics.height, 2 * k.intrinsics.width};
        cv::Mat mask(k.intrinsics.height, k.intrinsics.width, CV_8U);
        if (auto st = models[c].classify(view, {mask.ptr<std::uint8_t>(), mask.cols, mask.rows, static_cast<std::ptrdiff_t>(mask.step)});
            !st)
          return fail(st.error().text());
        mask.setTo(kBackground, mask == kDoubtful);  // the outline and the bounding box: foreground only
        fd.masks[c] = mask;
        if (c == cam_index) fd.image = tools::yuyv_to_bgr(view.data, view.width, view.height);
      } else {
        fd.masks[c] = cv::imread((dir_c / frame_name("silhouette", f, "png")).string(), cv::IMREAD_GRAYSCALE);
        if (fd.masks[c].empty() || fd.masks[c].cols != k.intrinsics.width || fd.masks[c].rows != k.intrinsics.height)
          return fail((dir_c / frame_name("silhouette", f, "png")).string() + ": missing or of the wrong size");
        if (c == cam_index) {
          auto bytes = hal::read_file((dir_c / frame_name("frame", f, "yuyv")).string());
          if (!bytes || bytes->size() != static_cast<std::size_t>(w) * h * 2)
            return fail((dir_c / frame_name("frame", f, "yuyv")).string() + ": missing or not a YUYV frame");
          fd.image = tools::yuyv_to_bgr(reinterpret_cast<const std::uint8_t*>(bytes->data()), w, h);
        }
      }
    }
    const cv::Rect r = cv::boundingRect(fd.masks[cam_index]);
    if (r.area() > 0) bbox = bbox.area() > 0 ? (bbox | r) : r;
    data.push_back(std::move(fd));
    bar.update(++done);
  }
  // The crop: the performer's box over the frames, with a margin, 4:3.
  if (bbox.area() == 0) bbox = cv::Rect(0, 0, w, h);
  {
    const int margin = std::max(12, bbox.height / 8);
    int ch = bbox.height + 2 * margin, cw = std::max(bbox.width + 2 * margin, ch * 3 / 4);
    ch = std::max(ch, cw * 4 / 3);
    cw = std::min(cw, w);
    ch = std::min(ch, h);
    const int cx = bbox.x + bbox.width / 2, cy = bbox.y + bbox.height / 2;
    bbox = cv::Rect(std::clamp(cx - cw / 2, 0, w - cw), std::clamp(cy - ch / 2, 0, h - ch), cw, ch);
  }
  View view;
  view.crop = bbox;
  view.scale = 480.0 / bbox.height;
  const cv::Size panel = view.size();

  std::vector<cv::Mat> sheet_cells;
  std::vector<std::string> sheet_labels;
  cv::VideoWriter video;
  std::string video_note = "no video (--no-video)";
  if (!no_video) {
    const cv::Size video_size(panel.width * 3 + 8, panel.height);
    video.open((tmp / "sequence.mp4").string(), cv::VideoWriter::fourcc('m', 'p', '4', 'v'), 25.0, video_size);
    video_note = video.isOpened() ? "sequence.mp4" : "no video (OpenCV's MP4 writer is not available here)";
  }
  const std::size_t sheet_every = std::max<std::size_t>(1, data.size() / 6);
  for (std::size_t i = 0; i < data.size(); ++i) {
    const FrameData& fd = data[i];
    const auto pose_it = drawn->find(fd.frame);
    // (a) the camera image, silhouette outline, the model projected on it.
    cv::Mat image;
    cv::resize(fd.image(view.crop), image, panel, 0, 0, cv::INTER_LINEAR);
    cv::Mat model_alone(panel, CV_8UC3, cv::Scalar(245, 245, 245));
    if (pose_it != drawn->end()) {
      body::forward_kinematics(shape, pose_it->second, skeleton);
      body::pose_mesh(mesh, skeleton, vertices);
      auto polys = mesh_polygons(cam, view, mesh, vertices);
      cv::Mat overlay = image.clone();
      fill_polygons(overlay, polys);
      cv::addWeighted(image, 0.5, overlay, 0.5, 0, image);
      fill_polygons(model_alone, polys);
    }
    cv::Mat mask_zoom;
    cv::resize(fd.masks[cam_index](view.crop), mask_zoom, panel, 0, 0, cv::INTER_NEAREST);
    tools::draw_mask_outline(image, mask_zoom, cv::Scalar(0, 255, 0));
    // (b) the voxel volume.
    cv::Mat volume(panel, CV_8UC3, cv::Scalar(40, 40, 40));
    std::string volume_label = "volume: needs 2+ cameras";
    if (can_carve) {
      std::vector<ConstMaskView> views;
      for (const cv::Mat& m : fd.masks)
        views.push_back({m.ptr<std::uint8_t>(), m.cols, m.rows, static_cast<std::ptrdiff_t>(m.step)});
      const std::uint32_t enabled = cameras >= 32 ? 0xffffffffu : ((1u << cameras) - 1u);
      if (auto st = carver.carve(views, enabled, voxels); !st) return fail(st.error().text());
      auto polys = voxel_polygons(cam, view, voxels, carver.voxel_size());
      fill_polygons(volume, polys);
      char label[96];
      std::snprintf(label, sizeof label, "volume: %zu boundary voxels\n%.0f mm, %d part%s", voxels.size(),
                    carver.voxel_size() * 1000, voxels.part_count(), voxels.part_count() == 1 ? "" : "s");
      volume_label = label;
    }
    char title[96];
    std::snprintf(title, sizeof title, "%s frame %d\n%s silhouette, %s model", cam.name.c_str(), fd.frame,
                  extracted ? "extracted" : "true", poses_path ? "given" : "true");
    auto label = [](cv::Mat& m, const std::string& text) {
      std::istringstream lines(text);
      std::string line;
      for (int y = 18; std::getline(lines, line); y += 18) {
        cv::putText(m, line, {8, y}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {0, 0, 0}, 3, cv::LINE_AA);
        cv::putText(m, line, {8, y}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {255, 255, 255}, 1, cv::LINE_AA);
      }
    };
    label(image, title);
    label(volume, volume_label);
    label(model_alone, "model");
    cv::Mat gap(panel.height, 4, CV_8UC3, cv::Scalar(20, 20, 20));
    cv::Mat row;
    cv::hconcat(std::vector<cv::Mat>{image, gap, volume, gap, model_alone}, row);
    if (auto st = tools::write_png((tmp / frame_name("frame", fd.frame, "png")).string(), row); !st)
      return fail(st.error().text());
    if (video.isOpened()) video.write(row);
    if (i % sheet_every == 0 && sheet_cells.size() < 6) {
      sheet_cells.push_back(row);
      sheet_labels.push_back("");
    }
    bar.update(++done);
  }
  bar.finish();
  if (video.isOpened()) video.release();
  std::vector<std::vector<cv::Mat>> rows;
  for (const cv::Mat& m : sheet_cells) rows.push_back({m});
  const cv::Mat sheet = tools::contact_sheet(rows, panel.width * 3 / 2, panel.height / 2);
  if (auto st = tools::write_png((tmp / "contact_sheet.png").string(), sheet); !st) return fail(st.error().text());

  fs::remove_all(out_dir, ec);
  fs::rename(tmp, out_dir, ec);
  if (ec) return fail(out_dir.string() + ": cannot move the output into place: " + ec.message());
  std::printf("render: %zu frames of %s (%s) -> %s/\n", data.size(), dir.c_str(), cam.name.c_str(), out_dir.c_str());
  std::printf("  %s/frame_NNNN.png   camera image + %s silhouette outline + model | voxel volume | model alone\n",
              out_dir.c_str(), extracted ? "extracted" : "true");
  std::printf("  %s/contact_sheet.png; %s\n", out_dir.c_str(), video_note.c_str());
  if (have_empty)
    std::printf("  %s/thresholds_<camera>.png   background thresholds T_Y and max(T_U, T_V) per pixel\n",
                out_dir.c_str());
  return 0;
}

}  // namespace

HULLCAP_COMMAND("render", "pictures of what the box sees (image + silhouette + model, voxels, model; thresholds)",
                run_render);
