// Frame-to-frame tracking (PostureTracker): warm start, no allocation per
// frame, tracking-loss detection and re-initialisation, performer calibration.

#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>
#include <cmath>
#include <vector>

#include "fit_test_volume.hpp"
#include "hullcap/core/fit.hpp"

using namespace hullcap;

TEST_CASE("tracking follows a walk warm-started, allocating nothing per frame") {
  const body::BodyShape shape = body::default_body_shape();
  const int frames = 8;
  std::vector<std::vector<Eigen::Vector3f>> volumes;
  for (int i = 0; i < frames; ++i) volumes.push_back(fit_test::exact_volume(shape, fit_test::walk_frame(i), 0.045));
  fit::FitConfig cfg;
  cfg.mode = fit::FitMode::kFull;
  fit::PostureTracker tracker;
  REQUIRE(tracker.init(shape, cfg));
  body::Pose out;
  fit::FitReport report;
  REQUIRE(tracker.track(volumes[0], out, report));  // initialises (may allocate nothing either)
  CHECK(report.initialized);
  // Catch's assertions allocate: collect inside the measured loop, check after.
  std::vector<body::Pose> outs(frames);
  int failures = 0, reinits = 0, losses = 0;
  alloc::Scope scope;
  for (int i = 1; i < frames; ++i) {
    failures += tracker.track(volumes[i], outs[i], report) ? 0 : 1;
    reinits += report.initialized ? 1 : 0;
    losses += report.lost ? 1 : 0;
  }
  const auto allocations = scope.count();
  CHECK(failures == 0);
  CHECK(reinits == 0);
  CHECK(losses == 0);
  double worst = 0;
  for (int i = 1; i < frames; ++i) worst = std::max(worst, fit_test::posture_error(shape, fit_test::walk_frame(i), outs[i]));
  INFO("worst posture error " << worst * 1000 << " mm");
  CHECK(worst < 0.015);
  CHECK(alloc::hooks_installed());
  CHECK(allocations == 0);
}

TEST_CASE("an induced tracking loss is detected and re-initialised within 10 frames") {
  const body::BodyShape shape = body::default_body_shape();
  fit::FitConfig cfg;
  fit::PostureTracker tracker;
  REQUIRE(tracker.init(shape, cfg));
  body::Pose out;
  fit::FitReport report;
  const auto v0 = fit_test::exact_volume(shape, fit_test::walk_frame(0), 0.045);
  REQUIRE(tracker.track(v0, out, report));
  // Drift: as if the tracker had locked onto a pose 1.5 m away, turned round.
  body::Pose wrong = fit_test::walk_frame(1);
  wrong[body::kRootX] += 1.5;
  wrong[body::kPelvisRotation] += 2.0;
  tracker.inject_pose(wrong);
  int recovered_at = -1;
  bool detected = false;
  for (int i = 1; i <= 10 && recovered_at < 0; ++i) {
    const auto v = fit_test::exact_volume(shape, fit_test::walk_frame(i), 0.045);
    REQUIRE(tracker.track(v, out, report));
    detected = detected || report.lost;
    if (fit_test::posture_error(shape, fit_test::walk_frame(i), out) < 0.03) recovered_at = i;
  }
  CHECK(detected);
  CHECK(recovered_at >= 1);
  CHECK(recovered_at <= 10);
}

TEST_CASE("performer calibration finds a 10 % taller performer and longer legs") {
  const int frames = 3;
  SECTION("10 % taller") {
    const body::BodyShape tall = body::default_body_shape(1.98);
    std::vector<std::vector<Eigen::Vector3f>> volumes;
    for (int i = 0; i < frames; ++i) {
      body::Pose q = fit_test::walk_frame(2 * i);
      q[body::kRootZ] = body::standing_root_height(tall) - 0.03;
      volumes.push_back(fit_test::exact_volume(tall, q, 0.04));
    }
    std::vector<std::span<const Eigen::Vector3f>> spans(volumes.begin(), volumes.end());
    fit::CalibrationFrames calibration;
    calibration.frames = spans;
    auto est = fit::calibrate_shape(calibration, fit::FitConfig{}, 1.80);
    REQUIRE(est);
    INFO("height scale " << est->height_scale << " arm " << est->arm_scale << " leg " << est->leg_scale << " girth "
                         << est->girth_scale);
    // Effective standing height within 3 % of the truth.
    const double height = 1.80 * est->height_scale * (0.5 + 0.5 * est->leg_scale);
    CHECK(height == Approx(1.98).epsilon(0.03));
  }
  SECTION("legs 10 % longer") {
    const body::BodyShape longlegs = fit::scaled_shape(1.80, 1.0, 1.10, 1.0);
    std::vector<std::vector<Eigen::Vector3f>> volumes;
    for (int i = 0; i < frames; ++i) {
      body::Pose q = fit_test::walk_frame(2 * i);
      q[body::kRootZ] = body::standing_root_height(longlegs) - 0.03;
      volumes.push_back(fit_test::exact_volume(longlegs, q, 0.04));
    }
    std::vector<std::span<const Eigen::Vector3f>> spans(volumes.begin(), volumes.end());
    fit::CalibrationFrames calibration;
    calibration.frames = spans;
    auto est = fit::calibrate_shape(calibration, fit::FitConfig{}, 1.80);
    REQUIRE(est);
    INFO("height scale " << est->height_scale << " arm " << est->arm_scale << " leg " << est->leg_scale << " girth "
                         << est->girth_scale);
    const body::BodyShape& s = est->shape;
    const double leg = s.segment[body::kThighL].length + s.segment[body::kShinL].length;
    const double true_leg = longlegs.segment[body::kThighL].length + longlegs.segment[body::kShinL].length;
    CHECK(leg == Approx(true_leg).epsilon(0.04));
  }
}

TEST_CASE("an arm stuck in a wrong place is restored by the per-frame arm re-seeding") {
  // The failure seen on the rendered walks: the right arm folded into a hull
  // bulge (shoulder flexed back, adducted, elbow bent) and kept there by the
  // warm start. Re-seeding restarts each arm from hanging and keeps the
  // restart when D is lower.
  const body::BodyShape shape = body::default_body_shape();
  const auto volume = fit_test::exact_volume(shape, fit_test::walk_frame(2), 0.035);
  body::Pose stuck = fit_test::walk_frame(2);
  stuck[body::kShoulderRFlexion] = -1.2;
  stuck[body::kShoulderRAbduction] = -0.3;
  stuck[body::kShoulderRRotation] = -0.9;
  stuck[body::kElbowRFlexion] = 1.6;
  body::clamp_to_bounds(stuck);
  double error[2] = {0, 0};
  for (int reseed = 0; reseed < 2; ++reseed) {
    fit::FitConfig cfg;
    cfg.mode = fit::FitMode::kFull;
    cfg.arm_reseed_iterations = reseed ? 4 : 0;
    fit::PostureTracker tracker;
    REQUIRE(tracker.init(shape, cfg));
    tracker.inject_pose(stuck);
    body::Pose out;
    fit::FitReport report;
    REQUIRE(tracker.track(volume, out, report));
    CHECK_FALSE(report.initialized);  // restored by the re-seeding, not by a re-initialisation
    error[reseed] = fit_test::posture_error(shape, fit_test::walk_frame(2), out);
  }
  INFO("posture error without re-seeding " << error[0] * 1000 << " mm, with " << error[1] * 1000 << " mm");
  CHECK(error[1] < 0.012);
  CHECK(error[1] < 0.5 * error[0]);
}

TEST_CASE("a warm fit that fails the loss test after a jump is continued before a re-initialisation") {
  // A jump as after frame sets skipped behind a slow turn: the warm start
  // is the pose of several frames before, moved. Without continuation fits
  // the tracker re-initialises (hundreds of ms on the box); with them the
  // same frame is recovered from where the fit stopped.
  const body::BodyShape shape = body::default_body_shape();
  const auto volume = fit_test::exact_volume(shape, fit_test::walk_frame(6), 0.045);
  int recovered_by_continuation = 0;
  for (double shift : {0.5, 0.6, 0.7, 0.8}) {
    int reinit[2] = {0, 0};
    double error[2] = {0, 0};
    for (int retries : {0, 2}) {
      fit::FitConfig cfg;
      cfg.loss_retry_fits = retries;
      fit::PostureTracker tracker;
      REQUIRE(tracker.init(shape, cfg));
      body::Pose out;
      fit::FitReport report;
      REQUIRE(tracker.track(fit_test::exact_volume(shape, fit_test::walk_frame(0), 0.045), out, report));
      body::Pose start = fit_test::walk_frame(0);
      start[body::kRootX] += shift;
      tracker.inject_pose(start);
      REQUIRE(tracker.track(volume, out, report));
      reinit[retries ? 1 : 0] = report.initialized ? 1 : 0;
      error[retries ? 1 : 0] = fit_test::posture_error(shape, fit_test::walk_frame(6), out);
    }
    INFO("shift " << shift << " m: re-initialised " << reinit[0] << " / " << reinit[1] << ", error "
                  << error[0] * 1000 << " / " << error[1] * 1000 << " mm (without / with continuation)");
    CHECK(error[1] < 0.03);  // either way the frame is recovered
    if (reinit[0] == 1 && reinit[1] == 0) ++recovered_by_continuation;
  }
  // Measured 2026-12-12: shifts of 0.7 and 0.8 m re-initialise without
  // continuation and are recovered by it (7.4 / 7.1 mm).
  CHECK(recovered_by_continuation >= 1);
}

TEST_CASE("a budgeted re-initialisation ends within a bounded number of frames, within its budget, allocating nothing") {
  // FitConfig::init_iterations_per_frame: the box cannot stall for a whole
  // search (~700 LM iterations, 200-400 ms), so the search runs at most
  // `budget` LM iterations per track() call and resumes on the next frames
  // (the person keeps walking meanwhile) while the output holds.
  const body::BodyShape shape = body::default_body_shape();
  const int frames = 56;
  std::vector<std::vector<Eigen::Vector3f>> volumes;
  for (int i = 0; i < frames; ++i) volumes.push_back(fit_test::exact_volume(shape, fit_test::walk_frame(i), 0.045));
  const int induced_at = 24;
  body::Pose wrong = fit_test::walk_frame(induced_at);
  wrong[body::kRootX] += 1.5;
  wrong[body::kPelvisRotation] += 2.0;
  body::clamp_to_bounds(wrong);
  for (bool seeds : {false, true}) {
    fit::FitConfig cfg;
    const int budget = 40;
    cfg.init_iterations_per_frame = budget;
    cfg.init_seed_last_pose = seeds;  // the cheap first stage from the last good pose
    fit::PostureTracker tracker;
    REQUIRE(tracker.init(shape, cfg));
    // Catch's assertions allocate: collect inside the measured loop, check after.
    std::vector<body::Pose> outs(frames);
    std::vector<fit::FitReport> reports(frames);
    int failures = 0;
    alloc::Scope scope;
    for (int i = 0; i < frames; ++i) {
      if (i == induced_at) tracker.inject_pose(wrong);
      failures += tracker.track(volumes[i], outs[i], reports[i]) ? 0 : 1;
    }
    const auto allocations = scope.count();
    INFO("seeds from the last good pose: " << seeds);
    CHECK(failures == 0);
    CHECK(alloc::hooks_installed());
    CHECK(allocations == 0);
    // Every call within the budget; the frame that detects the loss adds
    // the warm fit and its continuations before the search (at most one LM
    // call's worth over the budget is allowed anywhere).
    int worst_iterations = 0;
    for (int i = 0; i < frames; ++i) worst_iterations = std::max(worst_iterations, reports[i].iterations);
    INFO("most LM iterations in one track() call: " << worst_iterations);
    CHECK(worst_iterations <= budget + cfg.obe_iterations);
    int searching_frames = 0;
    for (int i = 0; i < frames; ++i)
      if (reports[i].searching) {
        ++searching_frames;
        CHECK(reports[i].iterations <= budget);
        CHECK(reports[i].lost);
        CHECK_FALSE(reports[i].initialized);
      }
    // The first initialisation and the re-initialisation each end after a
    // bounded number of frames (measured: docs/fitting.md), tracking the
    // walk again to < 3 cm.
    const auto search_end = [&](int from) {
      int f = from;
      while (f < frames && reports[f].searching) ++f;
      return f;
    };
    const int first_end = search_end(0);
    const int again_end = search_end(induced_at);
    INFO("first search: frames 0-" << first_end << ", after the induced loss: frames " << induced_at << "-" << again_end);
    CHECK(first_end > 0);  // a whole search does not fit in 40 iterations
    CHECK(first_end <= 18);  // measured 2026-12-12: 15 (8 without the principal-axis hypotheses)
    CHECK(reports[first_end].initialized);
    CHECK(first_end + 2 < induced_at);
    CHECK(reports[induced_at].lost);
    CHECK(again_end - induced_at <= 18);  // measured: 16 without seeds, 1 with
    if (!seeds) CHECK(again_end - induced_at >= 2);  // the whole search again
    REQUIRE(again_end + 2 < frames);
    CHECK(reports[again_end].initialized);
    // (An accepted seed may end 5 cm off: measured 50 mm, then the warm
    // fits take it in.)
    for (int i : {first_end, first_end + 1, again_end, again_end + 1, again_end + 2}) {
      const double e = fit_test::posture_error(shape, fit_test::walk_frame(i), outs[i]);
      INFO("frame " << i << ": " << e * 1000 << " mm");
      CHECK(e < (i == again_end ? 0.06 : 0.03));
      CHECK_FALSE(reports[i].searching);
    }
    CHECK_FALSE(reports[again_end + 1].lost);
    CHECK_FALSE(tracker.searching());
    CHECK(searching_frames == first_end + (again_end - induced_at));
  }
}

TEST_CASE("with a budget larger than the whole search the budgeted initialisation is the one-frame search") {
  // The state machine runs the same LM calls in the same order as
  // initialize(); only the frame boundaries are new.
  const body::BodyShape shape = body::default_body_shape();
  const auto volume = fit_test::exact_volume(shape, fit_test::walk_frame(3), 0.045);
  body::Pose out[2];
  fit::FitReport report[2];
  for (int k = 0; k < 2; ++k) {
    fit::FitConfig cfg;
    cfg.init_iterations_per_frame = k == 0 ? 0 : 1000000;
    cfg.init_budget_wide_starts = true;  // the same start set (crouched starts, arm restarts) as the one-frame search
    cfg.init_limb_restarts = false;      // the tracker's restarts after a one-frame search are not the search's
    fit::PostureTracker tracker;
    REQUIRE(tracker.init(shape, cfg));
    REQUIRE(tracker.track(volume, out[k], report[k]));
    CHECK(report[k].initialized);
    CHECK_FALSE(report[k].searching);
  }
  CHECK(report[0].iterations == report[1].iterations);
  CHECK(report[0].cost == report[1].cost);
  CHECK((out[0] - out[1]).cwiseAbs().maxCoeff() == 0.0);
}

namespace {
// The posture error (m) of the one-frame person search on a volume.
double one_frame_search_error(const body::BodyShape& shape, const fit::FitConfig& cfg,
                              const std::vector<Eigen::Vector3f>& volume, const body::Pose& truth) {
  fit::PoseFitter fitter;
  REQUIRE(fitter.init(shape, cfg));
  body::Pose out;
  fit::FitReport report;
  REQUIRE(fitter.initialize(volume, out, report));
  return fit_test::posture_error(shape, truth, out);
}
}  // namespace

TEST_CASE("an upside-down body is found by the whole-body orientations of the volume's principal axes") {
  // The cartwheel's failure: the standing-pose search (headings x legs)
  // cannot reach an inverted body. With FitConfig::init_axis_hypotheses the
  // search also starts with the body's long axis along the volume's largest
  // principal axis, either way up.
  const body::BodyShape shape = body::default_body_shape();
  body::Pose inverted = body::rest_pose(shape, 0.1, -0.2);
  inverted[body::kRootZ] = 1.55;
  inverted[body::kPelvisRotation] = 0.7;
  inverted[body::kPelvisObliquity] = 3.0;  // upside down (about 172 deg), slightly sideways
  inverted[body::kLumbarFlexion] = -0.2;
  inverted[body::kShoulderLFlexion] = inverted[body::kShoulderRFlexion] = 2.6;  // hands towards the floor
  inverted[body::kShoulderLAbduction] = 0.3;
  inverted[body::kHipLAbduction] = 0.3;
  inverted[body::kHipRAbduction] = 0.2;
  inverted[body::kKneeLFlexion] = 0.9;
  inverted[body::kKneeRFlexion] = 0.6;
  body::clamp_to_bounds(inverted);
  const auto volume = fit_test::exact_volume(shape, inverted, 0.04);
  double error[2] = {0, 0};
  for (int axes = 0; axes < 2; ++axes) {
    fit::FitConfig cfg;
    cfg.init_axis_hypotheses = axes == 1;
    error[axes] = one_frame_search_error(shape, cfg, volume, inverted);
  }
  INFO("posture error standing-pose search only " << error[0] * 1000 << " mm, with the principal axes "
                                                 << error[1] * 1000 << " mm");
  CHECK(error[0] > 0.1);
  CHECK(error[1] < 0.03);
}

TEST_CASE("a cartwheel body on its side is found by the whole-body fronts and limb restarts") {
  // Two frames of the shared cartwheel clip (cmu_88_09 at 3.2 s, frames 12
  // and 14: true poses in radians, root in metres), the body's exact
  // volume at 40 mm. The body lies on its side with its front up, knees
  // bent, arms overhead unevenly: the volume's flattest direction runs
  // across the body, not front to back, and no whole-body start has its
  // limbs. The search of the eighth session (2 fronts, the root above the
  // volume's feet end, arm restarts on the standing and crouched
  // candidates only) put the body the wrong way up; with init_axis_fronts,
  // init_axis_root_at_centroid and init_limb_restarts_wide it finds both.
  // (Over all 60 frames of the clip the exact-volume search finds 30
  // instead of 24: docs/fitting.md, ninth session.)
  const double frames[2][body::kDofs] = {
      {0.0, 0.0, 1.356, -1.683, -0.926, 1.945, -0.459, 0.077, -0.568, -0.688, -0.049, -0.102, 2.815, 0.461, 1.331, 1.118,
       2.377, 1.988, 0.796, 1.875, -0.249, -0.397, 0.517, 1.661, -0.441, -0.189, 0.195, 0.520, 0.265, 1.858, -0.163, 0.274},
      {0.0, 0.0, 1.467, -2.028, -0.686, 2.298, -0.501, 0.057, -0.418, -0.683, 0.016, -0.140, 2.638, 0.166, 0.717, 0.892,
       2.775, 1.916, 1.177, 2.060, -0.213, -0.434, 0.471, 1.747, -0.361, -0.210, 0.091, 0.544, -0.059, 1.981, -0.262, 0.370}};
  const body::BodyShape shape = body::default_body_shape();
  for (int f = 0; f < 2; ++f) {
    body::Pose truth;
    for (int k = 0; k < body::kDofs; ++k) truth[k] = frames[f][k];
    body::clamp_to_bounds(truth);
    const auto volume = fit_test::exact_volume(shape, truth, 0.04);
    double error[2] = {0, 0};
    for (int wide = 0; wide < 2; ++wide) {
      fit::FitConfig cfg;
      if (!wide) {
        cfg.init_axis_fronts = 2;
        cfg.init_axis_root_at_centroid = false;
        cfg.init_limb_restarts_wide = false;
      }
      error[wide] = one_frame_search_error(shape, cfg, volume, truth);
    }
    INFO("cartwheel frame " << (f == 0 ? 12 : 14) << ": posture error with the eighth session's search "
                            << error[0] * 1000 << " mm, with the wide starts " << error[1] * 1000 << " mm");
    CHECK(error[0] > 0.1);
    CHECK(error[1] < 0.03);
  }
}
