// Re-initialisation after an induced loss on a rendered window (the eval's
// pipeline: images -> background model -> silhouettes -> carving -> the
// tracker), docs/fitting.md, "Re-initialisation, sixth session".
#include <catch2/catch.hpp>

#include <string>
#include <vector>

#include "eval_pipeline.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"

using namespace hullcap;

// The windows were chosen where the failure happened with the sixth
// session's silhouettes (the shadow rule anywhere in the image); the
// seventh session's floor shadow region changes the masks and with them
// where the tracker fails, so these cases keep the earlier masks.
static tools::eval::RenderOptions sixth_session_masks() {
  tools::eval::RenderOptions o;
  o.shadow_floor_margin_m = -1;
  o.background.pair_luma_attribution = false;  // the eighth session's 4:2:2 rule
  return o;
}

// A window of a shared clip rendered as `hullcap eval --motion CLIP
// --start S --frames N --learn-frames L` renders it (the clip is centred in
// the studio over all N frames), then cut to its first `keep` frames.
static tools::eval::RenderedSequence clip_window(const Rig& rig, const std::string& clip, double start_s, int frames,
                                                 int learn_frames, int keep) {
  auto motion = sim::load_bvh_motion(std::string(HULLCAP_SHARED_DIR) + "/data/mocap/" + clip, start_s, frames);
  REQUIRE(motion);
  tools::eval::RenderOptions render;
  render.learn_frames = learn_frames;
  auto seq = tools::eval::render_sequence(rig, *motion, render, nullptr);
  REQUIRE(seq);
  seq->truth.resize(std::size_t(keep));
  seq->masks.resize(std::size_t(keep));
  return std::move(*seq);
}

TEST_CASE("the bow's induced loss is recovered at once: the search's families compared on the tracking objective") {
  // `hullcap eval --sequence bow --voxel-mm 40 --mode obe --induce-loss 10`:
  // the search's own cost (every voxel pulls, no rays on its first pass)
  // ranked a crouch whose arm restart had dragged the pelvis round first
  // (root 21 mm low, right hip abducted 25 deg); the tracker carried it at
  // 32-45 mm for 13 frames. Measured on the first 22 frames: not recovered
  // within the window without init_robust_each_family, on that very frame
  // with it.
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_benchmark_sequence("bow", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  motion->poses.resize(22);
  auto seq = tools::eval::render_sequence(*rig, *motion, sixth_session_masks(), nullptr);
  REQUIRE(seq);
  int recovery[2] = {0, 0};
  for (int each = 0; each < 2; ++each) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.040;
    run.mode = fit::FitMode::kObe;
    run.induce_loss_frame = 10;
    run.fit_config.init_robust_each_family = each != 0;
    auto result = tools::eval::run_fit(*rig, *seq, run);
    REQUIRE(result);
    recovery[each] = result->recovery_frames;
  }
  INFO("frames to recover: " << recovery[0] << " with the best refined pose alone, " << recovery[1]
                             << " with each family's (-1: not within the window)");
  CHECK((recovery[0] < 0 || recovery[0] > 5));
  CHECK(recovery[1] >= 0);
  CHECK(recovery[1] <= 2);
}

TEST_CASE("a re-initialised pose that costs twice the frames before the loss is searched again") {
  // The held-out bend from 15 s, the loss induced at frame 25 (full 35 mm):
  // the search returns the body turned round, 0.52 m off, at a D per
  // residual of 3.5 against 1.6 before the loss, and the loss test passes
  // it (coverage 0.73, 0.4-0.7 % of the rays missed), so the tracker kept
  // it to the end of the window. Searching again while D stays above twice
  // the good frames' median (FitConfig::reinit_suspect_cost_ratio) finds it
  // on frame 28, as a loss detected there would (measured: never -> 3).
  // The window is run with the fifth session's objective (ellipsoid rays,
  // voxel centres, the obe mode's arm re-seed): with the sixth session's
  // full-mode objective the search finds the right pose on frame 25 with or
  // without searching again (measured 2026-12-12, 21:33 UTC), so the case
  // that needs the rule no longer arises there.
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_bvh_motion(std::string(HULLCAP_SHARED_DIR) + "/data/mocap/cmu_02_06_bend_scoop_lift_arm.bvh", 15.0, 30);
  REQUIRE(motion);
  auto seq = tools::eval::render_sequence(*rig, *motion, sixth_session_masks(), nullptr);
  REQUIRE(seq);
  int recovery[2] = {0, 0};
  double error_at_end[2] = {0, 0};
  for (int again = 0; again < 2; ++again) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.035;
    run.mode = fit::FitMode::kFull;
    run.induce_loss_frame = 25;
    run.surface_steps = 0;
    run.fit_config.silhouette_mesh_rays = false;
    run.fit_config.full_mode_arm_reseed_skip_rad = run.fit_config.arm_reseed_skip_rad;
    run.fit_config.full_mode_arm_reseed_iterations = run.fit_config.arm_reseed_iterations;
    // ... and the seventh session's rays, neck prior and loss test (the
    // eighth's change where this window fails).
    run.fit_config.silhouette_rays_in_filled_holes = true;
    run.fit_config.neck_axial_prior_weight = 0.03;
    run.fit_config.loss_cost_ratio = 0;
    // ... and the eighth session's person search: the ninth's wider
    // whole-body starts find the right pose on frame 25 with or without
    // searching again (measured 2026-12-13, 03:50 UTC).
    run.fit_config.init_axis_fronts = 2;
    run.fit_config.init_axis_root_at_centroid = false;
    run.fit_config.init_limb_restarts_wide = false;
    if (!again) run.fit_config.reinit_suspect_cost_ratio = 0;
    auto result = tools::eval::run_fit(*rig, *seq, run);
    REQUIRE(result);
    recovery[again] = result->recovery_frames;
    error_at_end[again] = result->frames.back().error_mm;
  }
  INFO("frames to recover: " << recovery[0] << " without searching again (last frame " << error_at_end[0]
                             << " mm), " << recovery[1] << " with (" << error_at_end[1] << " mm)");
  CHECK(recovery[0] < 0);
  CHECK(recovery[1] >= 0);
  CHECK(recovery[1] <= 4);
  CHECK(error_at_end[1] < 30);
}

TEST_CASE("a re-initialised pose that costs 1.5 x the frames before the loss is searched again (obe)") {
  // The held-out bend from 2 s, obe 40 mm, background learned from 56
  // frames, the loss induced at frame 10: the search leaves the left arm
  // up (hand 0.68 m off) at D 2.64 against the truth's 1.83 and the good
  // frames' 1.6-1.7 before the loss; the loss test (2 x) passes it, and
  // with reinit_suspect_cost_ratio 2.0 the tracker kept it for 18 frames.
  // At 1.3 the next frame searches again and finds the arm (measured
  // 2026-12-25: 18 -> 1 frames; docs/fitting.md, thirteenth session).
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  const auto seq = clip_window(*rig, "cmu_02_06_bend_scoop_lift_arm.bvh", 2.0, 50, 56, 22);
  int recovery[2] = {0, 0};
  for (int low = 0; low < 2; ++low) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.040;
    run.mode = fit::FitMode::kObe;
    run.induce_loss_frame = 10;
    run.fit_config.reinit_suspect_cost_ratio = low ? fit::FitConfig{}.reinit_suspect_cost_ratio : 2.0;
    // Without the fifteenth session's limb restarts on the rays' share of
    // D and continuation after a jump in D: they find the arm on the next
    // frame at 2.0 too (1 frame, 2026-12-25), so the case this test is
    // about no longer arises with them.
    run.fit_config.ray_share_restart = 0;
    run.fit_config.jump_continue_ratio = 0;
    auto result = tools::eval::run_fit(*rig, seq, run);
    REQUIRE(result);
    recovery[low] = result->recovery_frames;
  }
  INFO("frames to recover (-1: not within the window's 11 frames after the loss): " << recovery[0] << " at 2.0, "
                                                                                   << recovery[1] << " at the default");
  CHECK(fit::FitConfig{}.reinit_suspect_cost_ratio < 1.5);
  CHECK(recovery[0] < 0);
  CHECK(recovery[1] >= 0);
  CHECK(recovery[1] <= 2);
}

TEST_CASE("a loss where one limb went astray is repaired by restarting the tracked pose's limbs") {
  // `hullcap eval --sequence cartwheel --mode full --voxel-mm 35`, frames
  // 0-11: the rise onto the hands. The left leg swings up fast (the
  // source's knee moves 0.44 m in 40 ms) and the right arm reaches for the
  // floor; the warm fit leaves one limb behind at a time while the rest of
  // the body still fits, and the one-frame search from scratch does not
  // find the tilted, lunging body. The tracked pose with each limb
  // restarted in turn (FitConfig::loss_limb_restarts) competes with the
  // search. Measured (2026-12-13): frames 2-11 at 49 mm without, 28 mm with.
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_benchmark_sequence("cartwheel", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  motion->poses.resize(12);
  auto seq = tools::eval::render_sequence(*rig, *motion, tools::eval::RenderOptions{}, nullptr);
  REQUIRE(seq);
  double mean_error[2] = {0, 0};
  for (int restarts = 0; restarts < 2; ++restarts) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.035;
    run.mode = fit::FitMode::kFull;
    run.fit_config.loss_limb_restarts = restarts != 0;
    // Without the eleventh session's model-inside-the-silhouettes term (on
    // in full mode) and limb restarts after the first frame's search, as
    // the case was found: with both (the defaults), frames 2-11 are at
    // 28.4 mm without the restarts on a loss and 25.3 mm with them.
    run.fit_config.silhouette_model_weight = 0;
    run.fit_config.init_limb_restarts = false;
    // ... and without the fifteenth session's continuation after a jump in
    // D and limb restarts on the rays' share of D: with them frames 2-11
    // are at 25.5 mm with or without the restarts on a loss (2026-12-25).
    run.fit_config.jump_continue_ratio = 0;
    run.fit_config.ray_share_restart = 0;
    auto result = tools::eval::run_fit(*rig, *seq, run);
    REQUIRE(result);
    for (std::size_t k = 2; k < 12; ++k) mean_error[restarts] += result->frames[k].error_mm / 10.0;
  }
  INFO("frames 2-11: " << mean_error[0] << " mm without the limb restarts on the tracked pose, " << mean_error[1]
                       << " mm with");
  CHECK(mean_error[1] < 35.0);
  CHECK(mean_error[0] > 1.4 * mean_error[1]);
}

TEST_CASE("a squat between two of the four former crouched headings is found on the first frame") {
  // `hullcap eval --motion cmu_02_06_bend_scoop_lift_arm.bvh --start 15.0
  // --frames 30 --voxel-mm 35 --mode full --learn-frames 66`: the performer
  // squats at a 39 deg heading, between two of the 4 crouched starts
  // (-135, -45, 45, 135 deg); no start came near, and the first frame was
  // 123 mm off (D 2.71 against the truth's 0.60). With 8 headings (the 4
  // among them) and the 4 lowest of them refined: 9 mm (measured
  // 2026-12-25).
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  // The first frame alone is what the search decides.
  const auto seq = clip_window(*rig, "cmu_02_06_bend_scoop_lift_arm.bvh", 15.0, 30, 66, 1);
  double first_error[2] = {0, 0};
  for (int eight = 0; eight < 2; ++eight) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.035;
    run.mode = fit::FitMode::kFull;
    if (!eight) run.fit_config.init_crouch_headings = 4;
    auto result = tools::eval::run_fit(*rig, seq, run);
    REQUIRE(result);
    first_error[eight] = result->frames.front().error_mm;
  }
  INFO("first frame: " << first_error[0] << " mm with 4 crouched headings, " << first_error[1] << " mm with 8");
  CHECK(first_error[0] > 50.0);
  CHECK(first_error[1] < 20.0);
}

TEST_CASE("the budgeted search's fall-back restarts the limbs of the one-frame search's result (the box's path)") {
  // `hullcap eval --sequence cartwheel --voxel-mm 35 --mode full
  // --induce-loss 10` with fit.init_iterations_per_frame = 90 (the box's
  // budgeted search): the search frozen on frame 10 is carried to frame 17,
  // its catch-up fails (the body turned too far meanwhile) and the tracker
  // falls back to the one-frame search there. That search left the left arm
  // behind (hand 467 mm off, D 16 x the truth's); flagged lost again on the
  // next frame, a new budgeted search took to frame 26. The one-frame
  // path's limb restarts (FitConfig::init_limb_restarts), now also after the
  // fall-back, find the arm on frame 17 (measured 2026-12-25: 16 -> 7 frames).
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  auto motion = sim::load_benchmark_sequence("cartwheel", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  auto rendered = tools::eval::render_sequence(*rig, *motion, tools::eval::RenderOptions{}, nullptr);
  REQUIRE(rendered);
  rendered->truth.resize(20);  // the loss at 10 and 9 frames after it
  rendered->masks.resize(20);
  int recovery[2] = {0, 0};
  for (int restarts = 0; restarts < 2; ++restarts) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.035;
    run.mode = fit::FitMode::kFull;
    run.induce_loss_frame = 10;
    run.fit_config.init_iterations_per_frame = 90;
    run.fit_config.init_limb_restarts = restarts != 0;
    auto result = tools::eval::run_fit(*rig, *rendered, run);
    REQUIRE(result);
    recovery[restarts] = result->recovery_frames;
  }
  INFO("frames to recover (-1: not within the window's 10 frames from the loss): " << recovery[0]
       << " without the limb restarts after the fall-back, " << recovery[1] << " with");
  CHECK(recovery[0] < 0);
  CHECK(recovery[1] >= 0);
  CHECK(recovery[1] <= 8);
}
