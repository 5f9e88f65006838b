// BVH reader: the shared CMU clips (both conventions, CRLF, tabs), strict
// structure errors with line numbers, no crash on damaged input, writer
// round trip, forward kinematics of the file's skeleton.

#include <catch2/catch.hpp>

#include <fstream>
#include <random>
#include <sstream>
#include <string>

#include "hullcap/core/bvh.hpp"

using namespace hullcap;

namespace {

std::string read_text(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

std::string mocap(const std::string& name) { return read_text(std::string(HULLCAP_SHARED_DIR) + "/data/mocap/" + name); }

const char* kSmall =
    "HIERARCHY\n"
    "ROOT hips\n"
    "{\n"
    "  OFFSET 0 0 0\n"
    "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    "  JOINT thigh\n"
    "  {\n"
    "    OFFSET 1 0 0\n"
    "    CHANNELS 3 Zrotation Xrotation Yrotation\n"
    "    End Site\n"
    "    {\n"
    "      OFFSET 0 -2 0\n"
    "    }\n"
    "  }\n"
    "}\n"
    "MOTION\n"
    "Frames: 2\n"
    "Frame Time: 0.04\n"
    "0 10 0 0 0 0 0 0 0\n"
    "1 10 0 90 0 0 0 0 90\n";

}  // namespace

TEST_CASE("reads the shared CMU clips in both conventions") {
  struct Expect {
    const char* file;
    int joints_without_end_sites;
    int channels;
    int frames;
    double frame_time;
  };
  const Expect expect[] = {
      {"cmu_02_01_walk.bvh", 31, 96, 344, 0.0083333},
      {"cmu_02_03_run_jog.bvh", 31, 96, 174, 0.0083333},
      {"cmu_02_06_bend_scoop_lift_arm.bvh", 31, 96, 2236, 0.0083333},
      {"cmu_16_11_walk_veer_left.bvh", 31, 96, 534, 0.008333},   // CRLF, re-export
      {"cmu_88_09_stretch_cartwheel.bvh", 43, 132, 377, 0.0166667},  // Daz, tabs
  };
  for (const Expect& e : expect) {
    INFO(e.file);
    auto clip = bvh::parse_bvh(mocap(e.file), e.file);
    REQUIRE(clip.ok());
    int joints = 0;
    for (const auto& j : clip->joints) joints += j.end_site ? 0 : 1;
    CHECK(joints == e.joints_without_end_sites);
    CHECK(clip->channel_count == e.channels);
    CHECK(clip->frame_count == e.frames);
    CHECK(clip->frame_time == Approx(e.frame_time));
    CHECK(clip->values.size() == static_cast<std::size_t>(e.frames) * e.channels);
    CHECK(clip->joints[0].parent == -1);
    CHECK(clip->joints[0].channels.size() == 6);
  }
}

TEST_CASE("CRLF, tabs and spaces read the same") {
  std::string crlf, tabs;
  for (const char* p = kSmall; *p; ++p) {
    if (*p == '\n') crlf += "\r\n";
    else crlf += *p;
    tabs += *p == ' ' ? '\t' : *p;
  }
  auto a = bvh::parse_bvh(kSmall, "a");
  auto b = bvh::parse_bvh(crlf, "b");
  auto c = bvh::parse_bvh(tabs, "c");
  REQUIRE(a.ok());
  REQUIRE(b.ok());
  REQUIRE(c.ok());
  CHECK(a->values == b->values);
  CHECK(a->values == c->values);
  CHECK(b->joints.size() == 3);
  CHECK(b->joints[2].end_site);
  CHECK(b->joints[2].name == "thigh_end");
}

TEST_CASE("forward kinematics of the file's skeleton: offsets, positions, intrinsic rotation order") {
  auto clip = bvh::parse_bvh(kSmall, "small");
  REQUIRE(clip.ok());
  std::vector<Eigen::Isometry3d> w;
  bvh::bvh_forward_kinematics(*clip, 0, w);
  CHECK((w[1].translation() - Eigen::Vector3d(1, 10, 0)).norm() < 1e-12);
  CHECK((w[2].translation() - Eigen::Vector3d(1, 8, 0)).norm() < 1e-12);
  // Frame 1: root Z 90 deg then thigh Y 90 deg (about the thigh's own y).
  bvh::bvh_forward_kinematics(*clip, 1, w);
  CHECK((w[1].translation() - Eigen::Vector3d(1, 11, 0)).norm() < 1e-9);  // (1,0,0) rotated by Rz(90) = (0,1,0)
  CHECK((w[2].translation() - Eigen::Vector3d(3, 11, 0)).norm() < 1e-9);  // (0,-2,0) by Rz(90) -> (2,0,0)
}

TEST_CASE("malformed files: an error naming the line and the reason") {
  struct Bad {
    std::string text;
    int line;
    const char* reason;
  };
  const std::string head = "HIERARCHY\nROOT a\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n";
  const std::string motion = "}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1 2 3\n";
  const Bad bad[] = {
      {"", 1, "expected 'HIERARCHY'"},
      {"HIERARCHY\nJOINT a\n", 2, "expected 'ROOT'"},
      {"HIERARCHY\nROOT a\n  OFFSET 0 0 0\n", 3, "expected '{'"},
      {"HIERARCHY\nROOT a\n{\n  OFFSET 0 x 0\n", 4, "OFFSET needs 3 numbers"},
      {"HIERARCHY\nROOT a\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Wrotation\n", 5, "unknown channel"},
      {"HIERARCHY\nROOT a\n{\n  OFFSET 0 0 0\n  CHANNELS 9 Xposition\n", 5, "CHANNELS needs a count"},
      {"HIERARCHY\nROOT a\n{\n  OFFSET 0 0 0\n  CHANNELS 2 Xposition Xposition\n", 5, "given twice"},
      {"HIERARCHY\nROOT a\n{\n  OFFSET 0 0 0\n  JOINT b\n", 5, "the ROOT needs CHANNELS"},
      {head + "  JOINT b\n  {\n    OFFSET 1 0 0\n  }\n", 10, "file ends inside the hierarchy"},
      {head + "  BONE b\n", 6, "expected 'JOINT', 'End Site' or '}'"},
      {head + "  End Site\n  {\n    OFFSET 0 1 0\n    JOINT c\n", 9, "an End Site cannot have children"},
      {head + "}\nFrames: 1\n", 7, "expected 'MOTION'"},
      {head + "}\nMOTION\nFrames: -2\n", 8, "out of range"},
      {head + "}\nMOTION\nFrames: 1\nFrame Time: 0\n1 2 3\n", 9, "Frame Time: must be"},
      {head + "}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3\n4 5\n", 12, "file ends in frame 2 of 2"},
      {head + "}\nMOTION\nFrames: 1\nFrame Time: 0.1\n1 2 nan\n", 10, "expected a number in frame 1"},
      {head + motion + "4\n", 11, "more values than Frames"},
      {head + motion + "}\nROOT b\n", 11, "more values than Frames"},
      {head + "}\nROOT b\n", 7, "more than one ROOT"},
  };
  for (const Bad& b : bad) {
    INFO(b.text);
    auto r = bvh::parse_bvh(b.text, "bad.bvh");
    REQUIRE_FALSE(r.ok());
    INFO(r.error().text());
    CHECK(r.error().source == "bad.bvh");
    CHECK(r.error().where == "line " + std::to_string(b.line));
    CHECK(r.error().reason.find(b.reason) != std::string::npos);
    CHECK(r.error().text().find('\n') == std::string::npos);
  }
  // A good file for contrast.
  CHECK(bvh::parse_bvh(head + motion, "good.bvh").ok());
}

TEST_CASE("damaged files never crash: truncations and byte flips of a real clip") {
  const std::string text = mocap("cmu_88_09_stretch_cartwheel.bvh").substr(0, 60000);
  std::mt19937 rng(5);
  int errors = 0, oks = 0;
  for (int i = 0; i < 150; ++i) {
    std::string t = text.substr(0, std::uniform_int_distribution<std::size_t>(0, text.size())(rng));
    auto r = bvh::parse_bvh(t, "cut.bvh");
    if (r.ok()) ++oks;
    else {
      ++errors;
      CHECK(r.error().where.rfind("line ", 0) == 0);
    }
  }
  const std::string whole = mocap("cmu_02_03_run_jog.bvh");
  for (int i = 0; i < 60; ++i) {
    std::string t = whole;
    for (int k = 0; k < 4; ++k)
      t[std::uniform_int_distribution<std::size_t>(0, 8000)(rng)] =
          static_cast<char>(std::uniform_int_distribution<int>(0, 255)(rng));
    auto r = bvh::parse_bvh(t, "flip.bvh");
    if (!r.ok()) CHECK(!r.error().reason.empty());
  }
  CHECK(errors > 100);  // almost every cut is an error (a cut exactly at the end is fine)
  // Deep nesting is refused, not a stack overflow.
  std::string deep = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n";
  for (int i = 0; i < 5000; ++i) deep += "JOINT j\n{\nOFFSET 0 0 0\nCHANNELS 0\n";
  auto r = bvh::parse_bvh(deep, "deep.bvh");
  REQUIRE_FALSE(r.ok());
  CHECK(r.error().reason.find("deeper") != std::string::npos);
  (void)oks;
}

TEST_CASE("writer round trip keeps the hierarchy and the values") {
  for (const char* file : {"cmu_02_01_walk.bvh", "cmu_88_09_stretch_cartwheel.bvh"}) {
    auto a = bvh::parse_bvh(mocap(file), file);
    REQUIRE(a.ok());
    const std::string text = bvh::format_bvh(*a);
    auto b = bvh::parse_bvh(text, "written.bvh");
    REQUIRE(b.ok());
    REQUIRE(b->joints.size() == a->joints.size());
    for (std::size_t i = 0; i < a->joints.size(); ++i) {
      CHECK(b->joints[i].name == a->joints[i].name);
      CHECK(b->joints[i].parent == a->joints[i].parent);
      CHECK(b->joints[i].channels == a->joints[i].channels);
      CHECK((b->joints[i].offset - a->joints[i].offset).norm() < 1e-5);
    }
    CHECK(b->frame_count == a->frame_count);
    CHECK(b->frame_time == Approx(a->frame_time).epsilon(1e-6));
    double worst = 0;
    for (std::size_t i = 0; i < a->values.size(); ++i) worst = std::max(worst, std::abs(a->values[i] - b->values[i]));
    CHECK(worst < 1e-5);
  }
}
