// Calibration (issue 8): target files, the target renderer against its own
// ground truth, a reduced studio round trip, and bad input.
#include <catch2/catch.hpp>

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>

#include "calib_render.hpp"
#include "calib_solve.hpp"
#include "calib_studio.hpp"
#include "calib_target.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/hal/file_io.hpp"
#include "run_command.hpp"
#include "hullcap/hal/rig_file.hpp"

namespace fs = std::filesystem;
using namespace hullcap;
using namespace hullcap::tools;

namespace {

using hullcap::test::run;
using Run = hullcap::test::CommandRun;

using hullcap::test::slurp;

const std::string kHullcap = std::string(HULLCAP_BIN_DIR) + "/hullcap";
std::string tmp(const std::string& name) { return std::string(HULLCAP_TEST_TMP) + "/calib_" + name; }

// Text with the first `from` replaced by `to` (built by appending: GCC 12
// warns falsely on std::string::replace at -O3).
std::string replaced(const std::string& text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  REQUIRE(at != std::string::npos);
  std::string out = text.substr(0, at);
  out += to;
  out += text.substr(at + from.size());
  return out;
}

Rig paper_rig() {
  auto rig = hal::load_rig_file(std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig");
  REQUIRE(rig.ok());
  return *rig;
}

}  // namespace

TEST_CASE("target files round trip, and wrong point counts and bad boards are one-line errors with the line") {
  const StudioTargets st = studio_targets();
  for (const Target* t : {&st.intrinsics_board, &st.floor_board, &st.tower}) {
    const std::string text = format_target(*t);
    auto back = parse_target(text, "t.target");
    REQUIRE(back.ok());
    CHECK(back->faces.size() == t->faces.size());
    CHECK(back->point_count() == t->point_count());
    CHECK(back->world_placed == t->world_placed);
    CHECK(format_target(*back) == text);
  }
  CHECK(st.tower.point_count() == 4 * 12 + 49);
  CHECK_FALSE(st.tower.coplanar());
  CHECK(st.floor_board.coplanar());

  const std::string good = format_target(st.intrinsics_board);
  // One point missing: the face's line is named, with both counts.
  std::string missing = good;
  const auto at = missing.find("point 47 ");
  REQUIRE(at != std::string::npos);
  missing.erase(at, missing.find('\n', at) - at + 1);
  auto r = parse_target(missing, "t.target");
  REQUIRE_FALSE(r.ok());
  CHECK(r.error().text() == "t.target:line 7: face 'board' lists 47 points, its 9x7 ChArUco board has 48 corners");
  // One point too many.
  auto extra = parse_target(good + "point 48 0 0 0\n", "t.target");
  REQUIRE_FALSE(extra.ok());
  CHECK(extra.error().text().find("point id 48 is outside face 'board' (0..47); wrong point count") != std::string::npos);
  std::string expected_where = "line ";
  expected_where += std::to_string(7 + 48 + 1);
  CHECK(extra.error().where == expected_where);
  auto dict = parse_target(replaced(good, "DICT_4X4_250", "DICT_9X9_1"), "t.target");
  REQUIRE_FALSE(dict.ok());
  CHECK(dict.error().text() == "t.target:line 7: unknown dictionary 'DICT_9X9_1' (DICT_4X4_50 .. DICT_6X6_1000)");
  auto num = parse_target(replaced(good, "point 3 ", "point 3 x"), "t.target");
  REQUIRE_FALSE(num.ok());
  CHECK(num.error().text().find("expected 'point ID X Y Z' (metres)") != std::string::npos);
  auto hdr = parse_target("hullcap-target 2\n", "t.target");
  REQUIRE_FALSE(hdr.ok());
  CHECK(hdr.error().text() == "t.target:line 1: unsupported target format version 2 (this build reads 1)");
}

TEST_CASE("rendered board: detected corners agree with the ground-truth projection") {
  const Rig rig = paper_rig();
  const Camera& cam = rig.cameras[0];
  Camera local = cam;
  local.world_T_camera = Eigen::Isometry3d::Identity();
  const StudioTargets st = studio_targets();
  const BoardSpec& b = st.intrinsics_board.faces[0].board;
  // Board 1.1 m ahead, tilted 30 degrees, slightly off-centre.
  Eigen::Isometry3d camera_T_board = Eigen::Isometry3d::Identity();
  camera_T_board.linear() = (Eigen::AngleAxisd(0.52, Eigen::Vector3d::UnitY()) * Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitZ())).toRotationMatrix();
  camera_T_board.translation() = Eigen::Vector3d(0.05, -0.02, 1.1) - camera_T_board.linear() * Eigen::Vector3d(b.squares_x * b.square_m / 2, b.squares_y * b.square_m / 2, 0);
  auto faces = render_faces(st.intrinsics_board, camera_T_board, 80);
  REQUIRE(faces.ok());
  RenderOptions ro;
  ro.floor = false;
  const cv::Mat img = render_view(local, make_ray_table(local, 3), *faces, ro);
  cv::imwrite(tmp("render_board.png"), img);
  const Detection d = detect_target(img, st.intrinsics_board);
  CHECK(d.px.size() >= 40);
  double sq = 0, worst = 0;
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (size_t i = 0; i < d.px.size(); ++i) {
    Eigen::Vector2d truth;
    REQUIRE(local.project(camera_T_board * board_corners(b)[static_cast<size_t>(d.corner_id[i])], truth));
    const Eigen::Vector2d e = d.px[i] - truth;
    sq += e.squaredNorm();
    worst = std::max(worst, e.norm());
    mean += e;
  }
  mean /= static_cast<double>(d.px.size());
  INFO("rms " << std::sqrt(sq / d.px.size()) << " worst " << worst << " mean " << mean.transpose());
  CHECK(std::sqrt(sq / d.px.size()) < 0.15);
  CHECK(worst < 0.5);
  CHECK(mean.norm() < 0.05);  // no bias (OpenCV's own interpolation alone is off by ~0.5 px)
}

TEST_CASE("studio round trip, reduced (cam0 + top, 12 views, 2x2 supersampling, seed 1): every goal met") {
  const std::string json = tmp("studio.json");
  const std::string out = tmp("studio.rig");
  std::remove(json.c_str());
  std::remove(out.c_str());
  Run r = run(kHullcap + " calibrate --studio-check --cameras cam0,top --views 12 --supersample 2 --seed 1 --json " + json +
              " --out " + out);
  INFO(r.output);
  CHECK(r.status == 0);
  auto doc = parse_json(slurp(json), json);
  REQUIRE(doc.ok());
  for (const char* key : {"focal_err_pct", "principal_err_px", "position_err_mm", "rotation_err_deg"}) {
    REQUIRE(doc->find(key));
    CHECK(doc->find(key)->is_number());
  }
  CHECK(doc->find("focal_err_pct")->number() < 0.5);
  CHECK(doc->find("principal_err_px")->number() < 2.0);
  CHECK(doc->find("position_err_mm")->number() < 5.0);
  CHECK(doc->find("rotation_err_deg")->number() < 0.2);
  auto rig = hal::load_rig_file(out);
  REQUIRE(rig.ok());
  CHECK(rig->cameras.size() == 2);
}

TEST_CASE("calibrate: bad input gives one-line errors, exit 2, and writes nothing") {
  // Catch runs the case once per SECTION: render the set only the first time.
  const std::string set = tmp("set");
  static bool rendered = false;
  if (!rendered) {
    fs::remove_all(set);
    Run w = run(kHullcap + " calibrate --write-studio-set " + set + " --cameras cam0,top --views 4 --supersample 1");
    INFO(w.output);
    REQUIRE(w.status == 0);
    rendered = true;
  }
  Rig two = paper_rig();
  two.cameras = {two.cameras[0], two.cameras[4]};
  const std::string rig_path = tmp("two.rig");
  REQUIRE(hal::save_rig_file(rig_path, two).ok());
  const std::string out = tmp("never.rig");
  std::remove(out.c_str());
  auto calibrate = [&](const std::string& set_dir, const std::string& rig) {
    return run(kHullcap + " calibrate --set " + set_dir + " --rig " + rig + " --out " + out);
  };
  auto copy_set = [&](const std::string& name) {
    const std::string dst = tmp(name);
    fs::remove_all(dst);
    fs::copy(set, dst, fs::copy_options::recursive);
    return dst;
  };

  SECTION("a target file with the wrong point count") {
    const std::string bad = copy_set("set_points");
    const std::string target = bad + "/extrinsics/object_1/target";
    std::string text = slurp(target);
    const auto at = text.find("point 5 ");
    text.erase(at, text.find('\n', at) - at + 1);
    REQUIRE(hal::write_file_atomic(target, text).ok());
    Run r = calibrate(bad, rig_path);
    CHECK(r.status == 2);
    CHECK(r.output.find(target + ":line ") == 0);
    CHECK(r.output.find("lists 11 points, its 4x5 ChArUco board has 12 corners") != std::string::npos);
    CHECK(std::count(r.output.begin(), r.output.end(), '\n') == 1);
  }
  SECTION("a rig that contradicts the images") {
    Rig wrong = two;
    wrong.cameras[0].intrinsics.width = 800;
    wrong.cameras[0].intrinsics.height = 600;
    const std::string wrong_path = tmp("wrong.rig");
    REQUIRE(hal::save_rig_file(wrong_path, wrong).ok());
    Run r = calibrate(set, wrong_path);
    CHECK(r.status == 2);
    CHECK(r.output.find("image is 640x480 but the rig's camera 'cam0' is 800x600") != std::string::npos);
    // And a rig without a camera the set has pictures of.
    Rig one = two;
    one.cameras.pop_back();
    REQUIRE(hal::save_rig_file(wrong_path, one).ok());
    Run r2 = calibrate(set, wrong_path);
    CHECK(r2.status == 2);
    CHECK(r2.output.find("no camera 'top' in the rig") != std::string::npos);
  }
  SECTION("images with no detectable target") {
    const std::string bad = copy_set("set_blank");
    const cv::Mat blank(480, 640, CV_8U, cv::Scalar(128));
    for (const auto& e : fs::directory_iterator(bad + "/intrinsics/cam0")) cv::imwrite(e.path().string(), blank);
    Run r = calibrate(bad, rig_path);
    CHECK(r.status == 2);
    CHECK(r.output.find("cam0:intrinsics: only 0 of 4 views show the board") != std::string::npos);
  }
  SECTION("a camera that sees no target in any shot") {
    const std::string bad = copy_set("set_unseen");
    const cv::Mat blank(480, 640, CV_8U, cv::Scalar(128));
    for (const auto& e : fs::directory_iterator(bad + "/extrinsics"))
      if (fs::exists(e.path() / "top.png")) cv::imwrite((e.path() / "top.png").string(), blank);
    Run r = calibrate(bad, rig_path);
    CHECK(r.status == 2);
    CHECK(r.output.find("top:extrinsics: the camera sees no calibration target in any shot") != std::string::npos);
  }
  SECTION("missing options and unknown options") {
    CHECK(run(kHullcap + " calibrate --set " + set).status == 2);
    CHECK(run(kHullcap + " calibrate --bogus").status == 2);
    CHECK(run(kHullcap + " calibrate --help").status == 0);
  }
  CHECK_FALSE(fs::exists(out));
}

TEST_CASE("calibrate from a rendered set writes the rig and reports per camera") {
  // The same set as the bad-input case, calibrated for real: 4 views is
  // below the recommended count, which must be warned about.
  const std::string set = tmp("set_ok");
  fs::remove_all(set);
  REQUIRE(run(kHullcap + " calibrate --write-studio-set " + set + " --cameras cam0,top --views 4 --supersample 1").status == 0);
  Rig two = paper_rig();
  two.cameras = {two.cameras[0], two.cameras[4]};
  const std::string rig_path = tmp("two_ok.rig");
  REQUIRE(hal::save_rig_file(rig_path, two).ok());
  const std::string out = tmp("ok.rig"), json = tmp("ok.json");
  std::remove(out.c_str());
  Run r = run(kHullcap + " calibrate --set " + set + " --rig " + rig_path + " --out " + out + " --json " + json);
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK(r.output.find("warning: cam0: only 4 usable views (10 or more recommended)") != std::string::npos);
  CHECK(r.output.find("overall: intrinsics rms") != std::string::npos);
  auto rig = hal::load_rig_file(out);
  REQUIRE(rig.ok());
  auto doc = parse_json(slurp(json), json);
  REQUIRE(doc.ok());
  REQUIRE(doc->find("cameras"));
  CHECK(doc->find("cameras")->size() == 2);
  CHECK(doc->find("extrinsics_rms_px")->number() < 0.5);
  // 4 views without supersampling: a test of the file path, not of the
  // accuracy (that is the studio round trip above); still within 10 cm.
  const auto errors = compare_rigs(two, *rig);
  REQUIRE(errors.size() == 2);
  for (const auto& e : errors) CHECK(e.position_err_mm < 100.0);
}
