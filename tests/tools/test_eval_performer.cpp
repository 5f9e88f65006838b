// Another build than the model's in the eval (`hullcap eval --performer-height
// M --performer-legs S --model default|performer --calibrate N`): the
// performer is rendered and posed as asked, the tracker fits the model it
// is given, and the error is between the two meshes. docs/fitting.md,
// "Performer calibration on rendered hulls, fifteenth session".
#include <catch2/catch.hpp>

#include <cmath>

#include "eval_pipeline.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"

using namespace hullcap;

TEST_CASE("a performer 10 % taller than the model: rendered so, and the default model's mismatch shows in the error") {
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  sim::MotionOptions tall;
  tall.height_m = 1.98;
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR, tall);
  REQUIRE(motion);
  CHECK(motion->shape.height == Approx(1.98));
  motion->poses.resize(8);
  auto seq = tools::eval::render_sequence(*rig, *motion, tools::eval::RenderOptions{}, nullptr);
  REQUIRE(seq);
  double mean[2] = {0, 0};
  double model_height[2] = {0, 0};
  for (int default_model = 0; default_model < 2; ++default_model) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.040;
    run.mode = fit::FitMode::kObe;
    run.model_default_shape = default_model != 0;
    auto result = tools::eval::run_fit(*rig, *seq, run);
    REQUIRE(result);
    double sum = 0;
    for (const auto& f : result->frames) sum += f.error_mm;
    mean[default_model] = sum / double(result->frames.size());
    model_height[default_model] = result->model_height_m;
    CHECK_FALSE(result->calibrated);
  }
  INFO("mean error " << mean[0] << " mm with the performer's own model, " << mean[1] << " mm with the 1.80 m one");
  CHECK(model_height[0] == Approx(1.98));
  CHECK(model_height[1] == Approx(1.80));
  // Measured 2026-12-25 on the whole walk: 10.6 mm against 47.7 mm.
  CHECK(mean[0] < 20.0);
  CHECK(mean[1] > 2.0 * mean[0]);
}

TEST_CASE("the eval's calibration estimates a shape from the first frames and tracks with it") {
  // What it estimates on rendered hulls is far off (docs/fitting.md): this
  // checks the plumbing, that the estimate is within the search's bounds
  // and that the tracker then fits that shape.
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  motion->poses.resize(4);
  auto seq = tools::eval::render_sequence(*rig, *motion, tools::eval::RenderOptions{}, nullptr);
  REQUIRE(seq);
  tools::eval::RunOptions run;
  run.voxel_m = 0.040;
  run.mode = fit::FitMode::kObe;
  run.calibrate_frames = 3;
  auto result = tools::eval::run_fit(*rig, *seq, run);
  REQUIRE(result);
  REQUIRE(result->calibrated);
  const auto& c = result->calibration;
  for (double scale : {c.height_scale, c.arm_scale, c.leg_scale}) {
    CHECK(scale >= 0.8);
    CHECK(scale <= 1.25);
  }
  CHECK(c.girth_scale >= 0.7);
  CHECK(c.girth_scale <= 1.4);
  CHECK(result->model_height_m == Approx(c.shape.height));
  CHECK(result->frames.size() == 4);
}
