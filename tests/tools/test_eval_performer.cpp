// Another build than the model's in the eval (`hullcap eval --performer-height
// M --performer-legs S --model default|performer --calibrate N`): the
// performer is rendered and posed as asked, the tracker fits the model it
// is given, and the error is between the two meshes. docs/fitting.md,
// "Performer calibration on rendered hulls, fifteenth session".
#include <catch2/catch.hpp>

#include <cmath>
#include <sstream>
#include <string>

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

namespace {

struct PerformerRuns {
  double default_mm = 0;     // the 1.80 m model
  double calibrated_mm = 0;  // the shape calibrated from the first frames
  fit::ShapeEstimate estimate;
  double model_height_m = 0;
  std::size_t frames = 0;
};

double mean_error(const tools::eval::RunResult& r) {
  double sum = 0;
  for (const auto& f : r.frames) sum += f.error_mm;
  return sum / double(r.frames.size());
}

// The walk's first 8 frames of the given performer, tracked at obe 40 with
// the default model and with the shape calibrated from the first 5 frames.
PerformerRuns run_performer(const sim::MotionOptions& build) {
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR, build);
  REQUIRE(motion);
  motion->poses.resize(8);
  auto seq = tools::eval::render_sequence(*rig, *motion, tools::eval::RenderOptions{}, nullptr);
  REQUIRE(seq);
  PerformerRuns out;
  tools::eval::RunOptions run;
  run.voxel_m = 0.040;
  run.mode = fit::FitMode::kObe;
  run.model_default_shape = true;
  auto plain = tools::eval::run_fit(*rig, *seq, run);
  REQUIRE(plain);
  CHECK_FALSE(plain->calibrated);
  out.default_mm = mean_error(*plain);
  run.calibrate_frames = 5;
  auto calibrated = tools::eval::run_fit(*rig, *seq, run);
  REQUIRE(calibrated);
  REQUIRE(calibrated->calibrated);
  out.calibrated_mm = mean_error(*calibrated);
  out.estimate = calibrated->calibration;
  out.model_height_m = calibrated->model_height_m;
  out.frames = calibrated->frames.size();
  return out;
}

std::string describe(const PerformerRuns& r) {
  const auto& c = r.estimate;
  std::ostringstream s;
  s << "default model " << r.default_mm << " mm, calibrated " << r.calibrated_mm << " mm; estimate h "
    << c.height_scale << " a " << c.arm_scale << " l " << c.leg_scale << " g " << c.girth_scale << ", stature "
    << c.shape.height << " m";
  return s.str();
}

}  // namespace

// The calibration's objective is the silhouettes' disagreement with the
// model's projected mesh (docs/fitting.md, sixteenth session); the whole
// walk, measured 2026-12-25: 1.98 m 47.7 -> 11.3 mm (own model 10.6), legs
// x 1.1 31.1 -> 9.1 mm (own model 8.7).
TEST_CASE("the eval's calibration recovers a 1.98 m performer from the first 5 frames") {
  sim::MotionOptions tall;
  tall.height_m = 1.98;
  const PerformerRuns r = run_performer(tall);
  const auto& c = r.estimate;
  INFO(describe(r));
  CHECK(r.frames == 8);
  CHECK(r.model_height_m == Approx(c.shape.height));
  CHECK(c.shape.height == Approx(1.98).epsilon(0.02));
  CHECK(c.girth_scale == Approx(1.0).margin(0.08));
  CHECK(r.calibrated_mm < 0.5 * r.default_mm);
  CHECK(r.calibrated_mm < 20.0);
}

TEST_CASE("the eval's calibration recovers a performer with 10 % longer legs") {
  sim::MotionOptions long_legs;
  long_legs.leg_scale = 1.10;
  const PerformerRuns r = run_performer(long_legs);
  const auto& c = r.estimate;
  INFO(describe(r));
  CHECK(c.shape.height == Approx(1.888).epsilon(0.02));
  CHECK(c.leg_scale == Approx(1.10).margin(0.05));
  CHECK(r.calibrated_mm < 0.6 * r.default_mm);
  CHECK(r.calibrated_mm < 20.0);
}
