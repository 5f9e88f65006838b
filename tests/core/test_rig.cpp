// The project's rig format: round trip, the paper import, and bad input that
// gets one-line errors naming the source, line and reason.
#include <catch2/catch.hpp>

#include <cmath>
#include <fstream>
#include <sstream>
#include <string>

#include "hullcap/core/rig.hpp"

using hullcap::Rig;

namespace {

std::string read_text(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

Rig paper_rig() {
  const std::string path = std::string(HULLCAP_SHARED_DIR) + "/benchmark/paper_rig.json";
  auto rig = hullcap::import_paper_rig_json(read_text(path), path);
  REQUIRE(rig.ok());
  return *rig;
}

// Replaces the first occurrence of `from` (which must exist) by `to`.
std::string edit(std::string text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  REQUIRE(at != std::string::npos);
  return text.replace(at, from.size(), to);
}

int line_of(const std::string& text, const std::string& needle) {
  const auto at = text.find(needle);
  REQUIRE(at != std::string::npos);
  int line = 1;
  for (size_t i = 0; i < at; ++i) line += text[i] == '\n';
  return line;
}

}  // namespace

TEST_CASE("paper rig import: look_at cameras, fx from hfov, principal offsets, k1 k2") {
  const Rig rig = paper_rig();
  CHECK(rig.name == "paper-5cam");
  REQUIRE(rig.cameras.size() == 5);
  CHECK(rig.frame_rate_hz == 25.0);
  CHECK(rig.active_volume.min == Eigen::Vector3d(-2, -2, 0));
  CHECK(rig.active_volume.max == Eigen::Vector3d(2, 2, 2.2));
  const auto& c0 = rig.cameras[0];
  CHECK(c0.name == "cam0");
  CHECK(c0.intrinsics.width == 640);
  CHECK(c0.intrinsics.height == 480);
  CHECK(c0.intrinsics.fx == Approx(320.0 / std::tan(32.5 * M_PI / 180.0)).epsilon(1e-12));
  CHECK(c0.intrinsics.fy == c0.intrinsics.fx);
  CHECK(c0.intrinsics.cx == 323.0);
  CHECK(c0.intrinsics.cy == 238.0);
  CHECK(c0.intrinsics.k1 == -0.08);
  CHECK(c0.intrinsics.k2 == 0.01);
  CHECK(c0.center_world() == Eigen::Vector3d(4.5, 4.5, 1.5));
  // cam0 looks at (0, 0, 1): that point lands on the principal point.
  Eigen::Vector2d px;
  REQUIRE(c0.project({0, 0, 1}, px));
  CHECK((px - Eigen::Vector2d(323, 238)).norm() < 1e-9);
  const auto& top = rig.cameras[4];
  CHECK(top.name == "top");
  CHECK(top.intrinsics.fx == Approx(320.0 / std::tan(40.0 * M_PI / 180.0)).epsilon(1e-12));
  CHECK(top.world_T_camera.linear().col(2).z() == Approx(-1.0));
  // Image-up of the top camera is world +y: a point at +y is above the centre.
  REQUIRE(top.project({0, 1, 0}, px));
  CHECK(px.y() < 240 - 50);
  // Every corner of the active volume is inside every image.
  for (const auto& c : rig.cameras)
    for (int corner = 0; corner < 8; ++corner) {
      const Eigen::Vector3d p((corner & 1) ? 2 : -2, (corner & 2) ? 2 : -2, (corner & 4) ? 2.2 : 0);
      REQUIRE(c.project(p, px));
      CHECK(c.in_image(px));
    }
}

TEST_CASE("rig format round trip is exact") {
  Rig rig = paper_rig();
  // Something with every field non-trivial.
  rig.cameras[1].intrinsics.p1 = 1.25e-3;
  rig.cameras[1].intrinsics.p2 = -7e-4;
  rig.cameras[1].intrinsics.k3 = 0.003;
  rig.cameras[1].intrinsics.fy = 501.123456789;
  const std::string text = hullcap::format_rig(rig);
  CHECK(text.rfind("hullcap-rig 1\n", 0) == 0);
  CHECK(text.find("units length=m image=px") != std::string::npos);
  auto back = hullcap::parse_rig(text, "round.rig");
  REQUIRE(back.ok());
  CHECK(back->name == rig.name);
  CHECK(back->frame_rate_hz == rig.frame_rate_hz);
  CHECK(back->active_volume.min == rig.active_volume.min);
  CHECK(back->active_volume.max == rig.active_volume.max);
  REQUIRE(back->cameras.size() == rig.cameras.size());
  for (size_t i = 0; i < rig.cameras.size(); ++i) {
    const auto& a = rig.cameras[i];
    const auto& b = back->cameras[i];
    CHECK(a.name == b.name);
    CHECK(a.intrinsics.width == b.intrinsics.width);
    CHECK(a.intrinsics.height == b.intrinsics.height);
    CHECK(a.intrinsics.fx == b.intrinsics.fx);
    CHECK(a.intrinsics.fy == b.intrinsics.fy);
    CHECK(a.intrinsics.cx == b.intrinsics.cx);
    CHECK(a.intrinsics.cy == b.intrinsics.cy);
    CHECK(a.intrinsics.k1 == b.intrinsics.k1);
    CHECK(a.intrinsics.k2 == b.intrinsics.k2);
    CHECK(a.intrinsics.p1 == b.intrinsics.p1);
    CHECK(a.intrinsics.p2 == b.intrinsics.p2);
    CHECK(a.intrinsics.k3 == b.intrinsics.k3);
    CHECK(a.world_T_camera.translation() == b.world_T_camera.translation());
    CHECK((a.world_T_camera.linear() - b.world_T_camera.linear()).cwiseAbs().maxCoeff() < 1e-15);
  }
  // Formatting again gives the same text (stable files in git).
  CHECK(hullcap::format_rig(*back) == text);
}

TEST_CASE("the project's default rig equals the import of the paper's JSON") {
  const std::string path = std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig";
  auto ours = hullcap::parse_rig(read_text(path), path);
  REQUIRE(ours.ok());
  CHECK(hullcap::format_rig(*ours) == hullcap::format_rig(paper_rig()));
}

TEST_CASE("comments, blank lines and CRLF are accepted") {
  std::string text = hullcap::format_rig(paper_rig());
  text = edit(text, "name paper-5cam\n", "\n# a comment\nname paper-5cam   # trailing comment\n\n");
  std::string crlf;
  for (char c : text) {
    if (c == '\n') crlf += '\r';
    crlf += c;
  }
  auto rig = hullcap::parse_rig(crlf, "crlf.rig");
  REQUIRE(rig.ok());
  CHECK(rig->cameras.size() == 5);
}

TEST_CASE("malformed rig text gives one-line errors with the line and the reason") {
  const std::string good = hullcap::format_rig(paper_rig());
  struct Case {
    std::string text;
    std::string needle_line;  // text on the line the error must name ("" = no check)
    std::string reason_part;
  };
  const int focal_line = line_of(good, "  focal");
  const std::string first_focal = good.substr(good.find("  focal"), good.find('\n', good.find("  focal")) - good.find("  focal"));
  std::vector<Case> cases = {
      {"", "", "empty file"},
      {edit(good, "hullcap-rig 1", "hullcap-rig 2"), "hullcap-rig", "unsupported rig format version 2"},
      {edit(good, "hullcap-rig 1", "rig 1"), "rig 1", "not a hullcap rig file"},
      {edit(good, "units length=m image=px", "units length=mm image=px"), "units", "units must be"},
      {edit(good, first_focal, "  focal 502.2 abc"), "", "'abc' is not a finite number"},
      {edit(good, first_focal, "  focal 502.2"), "", "'focal' needs 2 numbers, found 1"},
      {edit(good, first_focal, "  focal -5 5"), "", "must be positive"},
      {edit(good, first_focal, "  focals 5 5"), "", "unknown camera key 'focals'"},
      {edit(good, first_focal, first_focal + "\n" + first_focal), "", "'focal' given twice"},
      {edit(good, first_focal + "\n", ""), "camera cam0", "camera 'cam0' has no 'focal' line"},
      {edit(good, "camera cam1", "camera cam0"), "", "camera 'cam0' is defined twice"},
      {edit(good, "  world_R_camera ", "  world_R_camera 2 0 0 0 1 0 0 0 1 #"), "", "is not a rotation"},
      {edit(good, "  world_R_camera ", "  world_R_camera -1 0 0 0 1 0 0 0 1 #"), "", "is a reflection"},
      {edit(good, "  size 640 480", "  size 640.5 480"), "", "whole numbers"},
      {edit(good, "active_volume -2", "active_volume 3"), "active_volume", "every min must be below its max"},
      {good.substr(0, good.find("camera cam0")), "", "no cameras"},
      {edit(good, "frame_rate_hz 25\n", ""), "", "no 'frame_rate_hz' line"},
      {edit(good, "frame_rate_hz 25", "frame_rate 25"), "frame_rate 25", "unknown key 'frame_rate'"},
      {edit(good, "  distortion -0.08 0.01 0 0 0", "  distortion -0.08 0.01 0 0 nan"), "", "'nan' is not a finite number"},
  };
  (void)focal_line;
  for (const auto& c : cases) {
    auto rig = hullcap::parse_rig(c.text, "bad.rig");
    INFO("expected reason: " << c.reason_part);
    REQUIRE_FALSE(rig.ok());
    const std::string msg = rig.error().text();
    INFO("error: " << msg);
    CHECK(msg.find('\n') == std::string::npos);
    CHECK(msg.rfind("bad.rig:", 0) == 0);
    CHECK(msg.find(c.reason_part) != std::string::npos);
    if (!c.text.empty()) CHECK(rig.error().where.rfind("line ", 0) == 0);
    if (!c.needle_line.empty()) CHECK(rig.error().where == "line " + std::to_string(line_of(c.text, c.needle_line)));
  }
}

TEST_CASE("error line numbers point at the offending line") {
  const std::string good = hullcap::format_rig(paper_rig());
  const std::string bad = edit(good, "  principal 323 238", "  principal 323 x238");
  auto rig = hullcap::parse_rig(bad, "bad.rig");
  REQUIRE_FALSE(rig.ok());
  CHECK(rig.error().where == "line " + std::to_string(line_of(bad, "x238")));
}

TEST_CASE("malformed paper JSON gives errors naming the place") {
  const std::string path = std::string(HULLCAP_SHARED_DIR) + "/benchmark/paper_rig.json";
  const std::string good = read_text(path);
  auto missing = hullcap::import_paper_rig_json(edit(good, "\"hfov_deg\": 65.0,", ""), "p.json");
  REQUIRE_FALSE(missing.ok());
  CHECK(missing.error().text().find("hfov_deg") != std::string::npos);
  CHECK(missing.error().where.find("line") != std::string::npos);
  auto syntax = hullcap::import_paper_rig_json(edit(good, "\"cameras\": [", "\"cameras\": [,"), "p.json");
  REQUIRE_FALSE(syntax.ok());
  CHECK(syntax.error().text().rfind("p.json:line", 0) == 0);
  auto vec = hullcap::import_paper_rig_json(edit(good, "[ 4.5,  4.5, 1.5]", "[4.5, 4.5]"), "p.json");
  REQUIRE_FALSE(vec.ok());
  CHECK(vec.error().text().find("'position' needs 3 numbers") != std::string::npos);
}
