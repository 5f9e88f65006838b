// The full mode's arm re-seed on rendered windows (the eval's pipeline:
// images -> background model -> silhouettes -> carving -> the tracker),
// docs/fitting.md, "Coordinator, sixth session".
#include <catch2/catch.hpp>

#include <algorithm>
#include <array>
#include <functional>
#include <string>

#include "eval_pipeline.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"

using namespace hullcap;

namespace {

// The windows were chosen where the failure happened with the sixth
// session's silhouettes (the shadow rule anywhere in the image) and
// objective; the seventh session's floor shadow region and neck prior and
// the eighth's filled-hole rays change where the tracker fails, so these
// cases keep the earlier ones.
tools::eval::RenderOptions sixth_session_masks() {
  tools::eval::RenderOptions o;
  o.shadow_floor_margin_m = -1;
  o.background.pair_luma_attribution = false;  // the eighth session's 4:2:2 rule
  return o;
}


// The worst frame error over frames [from, frames) of a paper sequence's
// first `frames` frames, tracked in full mode at 35 mm, for each of two
// fit configurations (the change off, then the defaults).
std::array<double, 2> worst_errors(const std::string& sequence, int frames, int from,
                                   const std::function<void(fit::FitConfig&)>& change_off) {
  std::array<double, 2> worst{0, 0};
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_benchmark_sequence(sequence, HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  motion->poses.resize(std::size_t(frames));
  auto seq = tools::eval::render_sequence(*rig, *motion, sixth_session_masks(), nullptr);
  REQUIRE(seq);
  for (int with = 0; with < 2; ++with) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.035;
    run.mode = fit::FitMode::kFull;
    // The sixth session's neck prior and rays too (the seventh's neck
    // prior 0.03 and the eighth's rays along filled holes' edges move these
    // frames out of the failure, as the masks do).
    run.fit_config.neck_axial_prior_weight = run.fit_config.axial_prior_weight;
    run.fit_config.silhouette_rays_in_filled_holes = true;
    // And the loss test's cost ratio of before the tenth session: at 2.0
    // the stuck arm of the first case is flagged and repaired by the limb
    // restarts on the tracked pose (18.6 mm without the re-seed change), so
    // the case this test is about no longer arises.
    run.fit_config.loss_cost_ratio = 2.5;
    // And without the eleventh session's model-inside-the-silhouettes term
    // (on in full mode): it keeps both arms out of these failures (linear
    // walk 17.7 mm, circular walk 11.1 mm with the change off).
    run.fit_config.silhouette_model_weight = 0;
    // And without the fifteenth session's continuation after a jump in D
    // and limb restarts on the rays' share of D: they catch the stuck arm
    // of the first case too (9.0 mm with the change off, 2026-12-25).
    run.fit_config.jump_continue_ratio = 0;
    run.fit_config.ray_share_restart = 0;
    if (!with) change_off(run.fit_config);
    auto result = tools::eval::run_fit(*rig, *seq, run);
    REQUIRE(result);
    REQUIRE(result->frames.size() == std::size_t(frames));
    for (int f = from; f < frames; ++f) worst[std::size_t(with)] = std::max(worst[std::size_t(with)], result->frames[std::size_t(f)].error_mm);
  }
  return worst;
}

}  // namespace

TEST_CASE("full mode re-seeds an arm stuck near its hanging restart (the linear walk's frames 27-28)") {
  // `hullcap eval --sequence linear_walk --voxel-mm 35 --mode full`: on
  // frames 27-28 the left arm stuck within 0.3 rad of the re-seed's hanging
  // restart, so the re-seed skipped it, and the fit dragged the pelvis 73 mm
  // off (frame error 18.6 / 36.8 mm, D 1.45 / 2.2 x the truth's). With the
  // full mode's skip of 0.1 rad the restart runs and the frames stay under
  // 20 mm (measured 2026-12-12: max 37 -> 16 mm over the sequence).
  const auto worst = worst_errors("linear_walk", 30, 25, [](fit::FitConfig& c) {
    c.full_mode_arm_reseed_skip_rad = c.arm_reseed_skip_rad;
  });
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
  const auto worst = worst_errors("circular_walk", 38, 30, [](fit::FitConfig& c) {
    c.full_mode_arm_reseed_iterations = 4;
  });
  INFO("worst error on frames 30-37: " << worst[0] << " mm with 4 iterations, " << worst[1] << " mm with 6");
  CHECK(worst[0] > 25);
  CHECK(worst[1] < 18);
}
