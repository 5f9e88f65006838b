// The studio's ground-truth motion: benchmark sequences by name and plain
// BVH files, with clear errors for bad names, files and windows.

#include <catch2/catch.hpp>

#include <fstream>

#include "hullcap/sim/motion_source.hpp"

using namespace hullcap;

TEST_CASE("load_benchmark_sequence: the paper's linear walk") {
  auto m = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR);
  REQUIRE(m.ok());
  CHECK(m->name == "linear_walk");
  CHECK(m->clip == "cmu_02_01_walk.bvh");
  CHECK(m->fps == 25);
  CHECK(m->poses.size() == 42);
  CHECK(m->shape.height == Approx(1.80));
  CHECK(m->start_s == Approx(0.30));
  CHECK(m->retarget_mean_mm > 0);
  for (const auto& q : m->poses) {
    CHECK(std::abs(q[body::kRootX]) < 1.5);
    CHECK(std::abs(q[body::kRootY]) < 1.5);
    CHECK(q[body::kRootZ] > 0.8);
  }
  auto names = sim::benchmark_sequence_names(HULLCAP_SHARED_DIR);
  REQUIRE(names.ok());
  CHECK(names->size() == 6);
}

TEST_CASE("load_bvh_motion: window, whole clip, placement option") {
  const std::string clip = std::string(HULLCAP_SHARED_DIR) + "/data/mocap/cmu_02_03_run_jog.bvh";
  auto part = sim::load_bvh_motion(clip, 0.2, 10);
  REQUIRE(part.ok());
  CHECK(part->name == "cmu_02_03_run_jog");
  CHECK(part->poses.size() == 10);
  auto whole = sim::load_bvh_motion(clip);
  REQUIRE(whole.ok());
  CHECK(whole->poses.size() == 36);
  sim::MotionOptions o;
  o.centre_x = 1.0;
  o.height_m = 1.60;
  auto moved = sim::load_bvh_motion(clip, std::nullopt, std::nullopt, o);
  REQUIRE(moved.ok());
  CHECK(moved->shape.height == Approx(1.60));
  double xmin = 1e9, xmax = -1e9;
  for (const auto& q : moved->poses) {
    xmin = std::min(xmin, q[0]);
    xmax = std::max(xmax, q[0]);
  }
  CHECK(0.5 * (xmin + xmax) == Approx(1.0));
}

TEST_CASE("bad names, files and windows: one-line errors") {
  auto unknown = sim::load_benchmark_sequence("moonwalk", HULLCAP_SHARED_DIR);
  REQUIRE_FALSE(unknown.ok());
  CHECK(unknown.error().reason.find("linear_walk") != std::string::npos);  // lists the known names
  auto missing = sim::load_bvh_motion("/nonexistent/x.bvh");
  REQUIRE_FALSE(missing.ok());
  CHECK(missing.error().text().find("/nonexistent/x.bvh") != std::string::npos);
  const std::string clip = std::string(HULLCAP_SHARED_DIR) + "/data/mocap/cmu_02_03_run_jog.bvh";
  auto beyond = sim::load_bvh_motion(clip, 1.0, 100);
  REQUIRE_FALSE(beyond.ok());
  CHECK(beyond.error().reason.find("beyond") != std::string::npos);
  const std::string bad = std::string(HULLCAP_TEST_TMP) + "/bad_motion.bvh";
  {
    std::ofstream f(bad);
    f << "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n";
  }
  auto broken = sim::load_bvh_motion(bad);
  REQUIRE_FALSE(broken.ok());
  CHECK(broken.error().text().find("bad_motion.bvh:line 5") != std::string::npos);
  CHECK(broken.error().text().find('\n') == std::string::npos);
}
