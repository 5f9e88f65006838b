// Tracking through the cartwheel's tuck (the legs turning 40-60 deg per
// frame into the hip's bounds) on the eval's pipeline: images -> background
// model -> silhouettes -> carving -> the tracker, full mode at 35 mm.
// docs/fitting.md, "Fast limbs, fifteenth session".
#include <catch2/catch.hpp>

#include <algorithm>
#include <string>

#include "eval_pipeline.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"

using namespace hullcap;

namespace {

// The cartwheel rendered whole (the clip centred in the studio over all its
// frames, as `hullcap eval --sequence cartwheel` does), cut to `keep`.
tools::eval::RenderedSequence cartwheel_start(const Rig& rig, int keep) {
  auto motion = sim::load_benchmark_sequence("cartwheel", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  auto seq = tools::eval::render_sequence(rig, *motion, tools::eval::RenderOptions{}, nullptr);
  REQUIRE(seq);
  seq->truth.resize(std::size_t(keep));
  seq->masks.resize(std::size_t(keep));
  return std::move(*seq);
}

tools::eval::RunResult run_full35(const Rig& rig, const tools::eval::RenderedSequence& seq, const fit::FitConfig& base) {
  tools::eval::RunOptions run;
  run.voxel_m = 0.035;
  run.mode = fit::FitMode::kFull;
  run.fit_config = base;
  auto result = tools::eval::run_fit(rig, seq, run);
  REQUIRE(result);
  return std::move(*result);
}

}  // namespace

TEST_CASE("a warm fit whose D jumped over the last frame's is continued: the cartwheel's frame 2") {
  // Frame 2: the left thigh turns 34-50 deg per 1/60 s. The warm fit and its
  // two loss-test continuations end at 25 mm (D 1.19 against 0.77 on
  // frame 1 and the truth's 0.66); four more fits from there reach 6 mm
  // (measured 2026-12-25). The rays' limb restarts are off in
  // both runs, so that only the continuation differs.
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  const auto seq = cartwheel_start(*rig, 3);
  fit::FitConfig cfg;
  cfg.ray_share_restart = 0;
  double frame2[2] = {0, 0};
  for (int on = 0; on < 2; ++on) {
    cfg.jump_continue_ratio = on ? fit::FitConfig{}.jump_continue_ratio : 0.0;
    const auto result = run_full35(*rig, seq, cfg);
    REQUIRE(result.frames.size() == 3);
    frame2[on] = result.frames[2].error_mm;
  }
  INFO("frame 2: " << frame2[0] << " mm without the continuation, " << frame2[1] << " mm with it");
  CHECK(frame2[0] > 20.0);
  CHECK(frame2[1] < 12.0);
}

TEST_CASE("a tracked fit whose silhouette rays make much of D gets its limbs restarted: the cartwheel's folded leg") {
  // Frames 6-7: the left leg at the hip's bounds (flexion 150, adduction
  // 45, inward rotation 60 deg), the warm fit's leg inside the hull but not
  // where the images show it: 35 / 50 mm, the rays 0.3-0.5 of D (right fits
  // 0.04-0.07). Restarting the limbs there (with the leg folded across
  // among the starts) finds it: 15 / 15 mm (measured 2026-12-25).
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig);
  const auto seq = cartwheel_start(*rig, 8);
  double worst[2] = {0, 0};
  for (int on = 0; on < 2; ++on) {
    fit::FitConfig cfg;
    if (!on) cfg.ray_share_restart = 0;
    const auto result = run_full35(*rig, seq, cfg);
    REQUIRE(result.frames.size() == 8);
    worst[on] = std::max(result.frames[6].error_mm, result.frames[7].error_mm);
  }
  INFO("frames 6-7, the larger error: " << worst[0] << " mm without the rays' limb restarts, " << worst[1]
                                        << " mm with them");
  CHECK(worst[0] > 30.0);
  CHECK(worst[1] < 20.0);
}
