// The full mode's arm re-seed on a rendered window (the eval's pipeline:
// images -> background model -> silhouettes -> carving -> the tracker),
// docs/fitting.md, "Coordinator, sixth session".
#include <catch2/catch.hpp>

#include <algorithm>

#include "eval_pipeline.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"

using namespace hullcap;

TEST_CASE("full mode re-seeds an arm stuck near its hanging restart (the linear walk's frames 27-28)") {
  // `hullcap eval --sequence linear_walk --voxel-mm 35 --mode full`: on
  // frames 27-28 the left arm stuck within 0.3 rad of the re-seed's hanging
  // restart, so the re-seed skipped it, and the fit dragged the pelvis 73 mm
  // off (frame error 18.6 / 36.8 mm, D 1.45 / 2.2 x the truth's). With the
  // full mode's skip of 0.1 rad the restart runs and the frames stay under
  // 20 mm (measured 2026-12-12: max 37 -> 16 mm over the sequence).
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  motion->poses.resize(30);
  auto seq = tools::eval::render_sequence(*rig, *motion, tools::eval::RenderOptions{}, nullptr);
  REQUIRE(seq);
  double worst[2] = {0, 0};
  for (int narrow = 0; narrow < 2; ++narrow) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.035;
    run.mode = fit::FitMode::kFull;
    if (!narrow) run.fit_config.full_mode_arm_reseed_skip_rad = run.fit_config.arm_reseed_skip_rad;
    auto result = tools::eval::run_fit(*rig, *seq, run);
    REQUIRE(result);
    REQUIRE(result->frames.size() == 30);
    for (int f = 25; f < 30; ++f) worst[narrow] = std::max(worst[narrow], result->frames[std::size_t(f)].error_mm);
  }
  INFO("worst error on frames 25-29: " << worst[0] << " mm with the obe mode's skip (0.3 rad), " << worst[1]
                                       << " mm with the full mode's (0.1 rad)");
  CHECK(worst[0] > 25);
  CHECK(worst[1] < 20);
}

TEST_CASE("full mode fits a restarted arm 6 iterations (the circular walk's frames 34-36)") {
  // `hullcap eval --sequence circular_walk --voxel-mm 35 --mode full`: on
  // frames 34-36 the right arm swung into a wrong place (hand 76-180 mm off,
  // frame error up to 26.8 mm) at a D within 5 % of the truth's; the arm's
  // restart fitted for 4 iterations did not get back under the 2 % margin,
  // for 6 it does (measured 2026-12-12: the sequence's max 26.8 -> 13 mm).
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_benchmark_sequence("circular_walk", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  motion->poses.resize(38);
  auto seq = tools::eval::render_sequence(*rig, *motion, tools::eval::RenderOptions{}, nullptr);
  REQUIRE(seq);
  double worst[2] = {0, 0};
  for (int longer = 0; longer < 2; ++longer) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.035;
    run.mode = fit::FitMode::kFull;
    if (!longer) run.fit_config.full_mode_arm_reseed_iterations = 4;
    auto result = tools::eval::run_fit(*rig, *seq, run);
    REQUIRE(result);
    REQUIRE(result->frames.size() == 38);
    for (int f = 30; f < 38; ++f) worst[longer] = std::max(worst[longer], result->frames[std::size_t(f)].error_mm);
  }
  INFO("worst error on frames 30-37: " << worst[0] << " mm with 4 iterations, " << worst[1] << " mm with 6");
  CHECK(worst[0] > 25);
  CHECK(worst[1] < 18);
}
