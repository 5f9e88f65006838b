#include "calib_set.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "hullcap/hal/file_io.hpp"

namespace hullcap::tools {

namespace fs = std::filesystem;

namespace {

Result<Target> load_target(const std::string& path) {
  auto text = hal::read_file(path);
  if (!text) return text.error();
  return parse_target(*text, path);
}

std::vector<std::string> pngs_in(const std::string& dir) {
  std::vector<std::string> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_regular_file() && e.path().extension() == ".png") out.push_back(e.path().string());
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<std::string> subdirs(const std::string& dir) {
  std::vector<std::string> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_directory()) out.push_back(e.path().filename().string());
  std::sort(out.begin(), out.end());
  return out;
}

int camera_index(const Rig& rig, const std::string& name) {
  for (size_t i = 0; i < rig.cameras.size(); ++i)
    if (rig.cameras[i].name == name) return static_cast<int>(i);
  return -1;
}

Result<cv::Mat> load_grey(const std::string& path, const Camera& cam) {
  cv::Mat img = cv::imread(path, cv::IMREAD_GRAYSCALE);
  if (img.empty()) return make_error(path, "", "cannot read the image (not a PNG/JPEG?)");
  if (img.cols != cam.intrinsics.width || img.rows != cam.intrinsics.height)
    return make_error(path, "", "image is " + std::to_string(img.cols) + "x" + std::to_string(img.rows) +
                                    " but the rig's camera '" + cam.name + "' is " + std::to_string(cam.intrinsics.width) +
                                    "x" + std::to_string(cam.intrinsics.height) + ": wrong rig or wrong folder");
  return img;
}

void write_overlay(const std::string& path, const cv::Mat& grey, const Detection& d, const Camera& cam,
                   const Target& target, const Eigen::Isometry3d& world_T_target) {
  cv::Mat bgr;
  cv::cvtColor(grey, bgr, cv::COLOR_GRAY2BGR);
  for (size_t k = 0; k < d.px.size(); ++k) {
    cv::circle(bgr, cv::Point2d(d.px[k].x(), d.px[k].y()), 4, cv::Scalar(0, 200, 0), 1, cv::LINE_AA);
    Eigen::Vector2d px;
    if (cam.project(world_T_target * target.point(d.point_index[k]), px))
      cv::drawMarker(bgr, cv::Point2d(px.x(), px.y()), cv::Scalar(0, 0, 255), cv::MARKER_CROSS, 6, 1, cv::LINE_AA);
  }
  cv::imwrite(path, bgr);
}

}  // namespace

Result<CalibrationReport> run_calibration(const std::string& set_dir, const Rig& rig_in,
                                          const CalibrationOptions& options) {
  CalibrationReport rep;
  rep.rig = rig_in;
  const size_t nc = rig_in.cameras.size();
  rep.cameras.resize(nc);
  for (size_t c = 0; c < nc; ++c) rep.cameras[c].name = rig_in.cameras[c].name;
  if (!fs::is_directory(set_dir)) return make_error(set_dir, "", "no such calibration set folder");

  // Load everything first: a bad file stops the run before any work.
  const std::string idir = set_dir + "/intrinsics";
  Target board;
  std::vector<std::vector<std::string>> intr_files(nc);
  if (fs::is_directory(idir)) {
    auto b = load_target(idir + "/board.target");
    if (!b) return b.error();
    board = *b;
    for (const auto& cam : subdirs(idir)) {
      const int ci = camera_index(rig_in, cam);
      if (ci < 0) return make_error(idir + "/" + cam, "", "no camera '" + cam + "' in the rig '" + rig_in.name + "'");
      intr_files[static_cast<size_t>(ci)] = pngs_in(idir + "/" + cam);
    }
  }
  const std::string edir = set_dir + "/extrinsics";
  struct ShotFiles {
    std::string name;
    Target target;
    std::vector<std::string> files;  // per camera ("" = none)
  };
  std::vector<ShotFiles> shot_files;
  for (const auto& shot : subdirs(edir)) {
    ShotFiles sf;
    sf.name = shot;
    auto t = load_target(edir + "/" + shot + "/target");
    if (!t) return t.error();
    sf.target = *t;
    sf.files.assign(nc, "");
    for (const auto& f : pngs_in(edir + "/" + shot)) {
      const std::string cam = fs::path(f).stem().string();
      const int ci = camera_index(rig_in, cam);
      if (ci < 0) return make_error(f, "", "no camera '" + cam + "' in the rig '" + rig_in.name + "'");
      sf.files[static_cast<size_t>(ci)] = f;
    }
    shot_files.push_back(std::move(sf));
  }
  if (shot_files.empty()) return make_error(edir, "", "no shots (expected extrinsics/<shot>/target and <camera>.png)");

  long total = 0;
  for (const auto& f : intr_files) total += static_cast<long>(f.size());
  total += static_cast<long>(nc * shot_files.size());
  total += 2;  // the two solves
  ProgressBar bar("calibrate", options.progress ? total : 0);
  long done = 0;

  // Intrinsics.
  std::vector<Camera> cams = rig_in.cameras;
  double sq = 0;
  int nviews = 0;
  for (size_t c = 0; c < nc; ++c) {
    if (intr_files[c].empty()) {
      rep.warnings.push_back(cams[c].name + ": no intrinsics views, keeping the rig's intrinsics");
      continue;
    }
    std::vector<Detection> views;
    for (const auto& f : intr_files[c]) {
      auto img = load_grey(f, cams[c]);
      if (!img) return img.error();
      Detection d = detect_target(*img, board);
      if (d.px.empty()) rep.warnings.push_back(f + ": no target detected (view skipped)");
      views.push_back(std::move(d));
      bar.update(++done);
    }
    auto r = calibrate_intrinsics(cams[c].name, cams[c].intrinsics, board, views, options.intrinsics);
    if (!r) return r.error();
    cams[c].intrinsics = r->intrinsics;
    rep.cameras[c].intrinsics = *r;
    rep.cameras[c].intrinsics_calibrated = true;
    rep.warnings.insert(rep.warnings.end(), r->warnings.begin(), r->warnings.end());
    sq += r->rms_px * r->rms_px * r->views_used;
    nviews += r->views_used;
  }
  rep.intrinsics_rms_px_overall = nviews ? std::sqrt(sq / nviews) : 0.0;
  bar.update(++done);

  // Extrinsics.
  std::vector<Shot> shots;
  std::vector<std::vector<cv::Mat>> shot_images;
  for (const auto& sf : shot_files) {
    Shot s;
    s.name = sf.name;
    s.target = sf.target;
    s.per_camera.resize(nc);
    shot_images.emplace_back(nc);
    for (size_t c = 0; c < nc; ++c) {
      if (!sf.files[c].empty()) {
        auto img = load_grey(sf.files[c], cams[c]);
        if (!img) return img.error();
        s.per_camera[c] = detect_target(*img, s.target);
        if (s.per_camera[c].px.size() >= static_cast<size_t>(options.extrinsics.min_points))
          rep.cameras[c].shots_seen.push_back(sf.name);
        shot_images.back()[c] = *img;
      }
      bar.update(++done);
    }
    shots.push_back(std::move(s));
  }
  ExtrinsicsOptions eo = options.extrinsics;
  eo.intrinsics_sigma.clear();
  for (size_t c = 0; c < nc; ++c) {
    const Intrinsics& k = cams[c].intrinsics;
    eo.intrinsics_sigma.push_back(rep.cameras[c].intrinsics_calibrated && rep.cameras[c].intrinsics.sigma.minCoeff() > 0
                                      ? rep.cameras[c].intrinsics.sigma
                                      : Eigen::Vector4d(0.02 * k.fx, 0.02 * k.fy, 10, 10));
  }
  auto ext = calibrate_extrinsics(cams, shots, eo);
  if (!ext) return ext.error();
  bar.update(++done);
  bar.finish();
  for (size_t c = 0; c < nc; ++c) {
    cams[c].world_T_camera = ext->world_T_camera[c];
    cams[c].intrinsics = ext->intrinsics[c];
    rep.cameras[c].extrinsics_rms_px = ext->rms_px[c];
    rep.cameras[c].extrinsics_points = ext->points[c];
  }
  rep.warnings.insert(rep.warnings.end(), ext->warnings.begin(), ext->warnings.end());
  rep.extrinsics_initial_rms_px = ext->initial_rms_px;
  rep.extrinsics_rms_px_overall = ext->rms_px_overall;
  rep.refinement_iterations = ext->iterations;
  rep.rig.cameras = cams;

  if (!options.overlay_dir.empty()) {
    if (auto s = hal::make_directories(options.overlay_dir); !s) return s.error();
    for (size_t s = 0; s < shots.size(); ++s)
      for (size_t c = 0; c < nc; ++c)
        if (!shot_images[s][c].empty())
          write_overlay(options.overlay_dir + "/" + shots[s].name + "_" + cams[c].name + ".png", shot_images[s][c],
                        shots[s].per_camera[c], cams[c], shots[s].target, ext->world_T_target[s]);
  }
  return rep;
}

JsonValue report_to_json(const CalibrationReport& rep) {
  JsonValue j = JsonValue::new_object();
  j.set("rig", rep.rig.name);
  j.set("intrinsics_rms_px", rep.intrinsics_rms_px_overall);
  j.set("extrinsics_initial_rms_px", rep.extrinsics_initial_rms_px);
  j.set("extrinsics_rms_px", rep.extrinsics_rms_px_overall);
  j.set("refinement_iterations", rep.refinement_iterations);
  JsonValue cams = JsonValue::new_array();
  for (size_t c = 0; c < rep.cameras.size(); ++c) {
    const CameraReport& cr = rep.cameras[c];
    const Intrinsics& k = rep.rig.cameras[c].intrinsics;
    JsonValue o = JsonValue::new_object();
    o.set("name", cr.name);
    o.set("intrinsics_calibrated", cr.intrinsics_calibrated);
    o.set("intrinsics_rms_px", cr.intrinsics.rms_px);
    o.set("views_used", cr.intrinsics.views_used);
    o.set("views_total", cr.intrinsics.views_total);
    o.set("coverage", cr.intrinsics.coverage);
    o.set("extrinsics_rms_px", cr.extrinsics_rms_px);
    o.set("extrinsics_points", cr.extrinsics_points);
    o.set("fx", k.fx);
    o.set("fy", k.fy);
    o.set("cx", k.cx);
    o.set("cy", k.cy);
    JsonValue shots = JsonValue::new_array();
    for (const auto& s : cr.shots_seen) shots.push(s);
    o.set("shots_seen", std::move(shots));
    cams.push(std::move(o));
  }
  j.set("cameras", std::move(cams));
  JsonValue w = JsonValue::new_array();
  for (const auto& s : rep.warnings) w.push(s);
  j.set("warnings", std::move(w));
  return j;
}

void print_report(const CalibrationReport& rep) {
  std::printf("%-8s %6s %9s %9s %8s %8s %9s %6s %9s %7s\n", "camera", "views", "intr rms", "fx", "cx", "cy",
              "coverage", "points", "extr rms", "shots");
  for (size_t c = 0; c < rep.cameras.size(); ++c) {
    const CameraReport& cr = rep.cameras[c];
    const Intrinsics& k = rep.rig.cameras[c].intrinsics;
    std::printf("%-8s %3d/%-2d %7.3fpx %9.3f %8.3f %8.3f %8.0f%% %6d %7.3fpx %7zu\n", cr.name.c_str(),
                cr.intrinsics.views_used, cr.intrinsics.views_total, cr.intrinsics.rms_px, k.fx, k.cx, k.cy,
                100 * cr.intrinsics.coverage, cr.extrinsics_points, cr.extrinsics_rms_px, cr.shots_seen.size());
  }
  std::printf("overall: intrinsics rms %.3f px; extrinsics rms %.3f px (%.3f px before the joint refinement, %d iterations)\n",
              rep.intrinsics_rms_px_overall, rep.extrinsics_rms_px_overall, rep.extrinsics_initial_rms_px,
              rep.refinement_iterations);
  for (const auto& w : rep.warnings) std::fprintf(stderr, "warning: %s\n", w.c_str());
}

}  // namespace hullcap::tools
