// The box's re-initialisation and prediction (PostureTracker, fourth
// session): the budgeted search on a moving person, the retry after a
// turned motion, the prediction by elapsed frames. Exact volumes of the
// test walk (fit_test_volume.hpp); docs/fitting.md, "Initialisation,
// fourth session".

#include <catch2/catch.hpp>
#include <cmath>
#include <initializer_list>
#include <vector>

#include "fit_test_volume.hpp"
#include "hullcap/core/fit.hpp"

using namespace hullcap;

namespace {

// The test walk played forth and back (the sim board's loop): frame k of
// the sequence shows walk_frame(walk_index(k)).
int walk_index(int k, int length) {
  const int period = 2 * length - 2;
  const int r = k % period;
  return r < length ? r : period - r;
}

struct Run {
  std::vector<body::Pose> out;
  std::vector<fit::FitReport> reports;
};

Run track_all(const fit::FitConfig& cfg, const std::vector<std::vector<Eigen::Vector3f>>& volumes) {
  fit::PostureTracker tracker;
  REQUIRE(tracker.init(body::default_body_shape(), cfg));
  Run r;
  r.out.resize(volumes.size());
  r.reports.resize(volumes.size());
  for (std::size_t i = 0; i < volumes.size(); ++i) REQUIRE(tracker.track(volumes[i], r.out[i], r.reports[i]));
  return r;
}

}  // namespace

TEST_CASE("a budgeted search while the person walks forth and back ends as accurate as the one-frame search") {
  // The search spread over frames used to fit its hypotheses on different
  // frames of the moving person and compare their costs: it ended in wrong
  // poses (the box: 150-180 mm). Now it screens on one frozen frame and
  // carries its result to the live frame.
  const body::BodyShape shape = body::default_body_shape();
  // The test walk at twice its pace (9 cm and 0.7 rad of stride phase per
  // frame), forth and back over 8 frames: the person moves a lot while a
  // budgeted search runs (measured with the search before the frozen
  // frame: it ended 1036 mm off at a budget of 20).
  const int length = 8, frames = 70;
  std::vector<std::vector<Eigen::Vector3f>> volumes;
  std::vector<body::Pose> truth;
  for (int k = 0; k < frames; ++k) {
    body::Pose q = fit_test::walk_frame(2 * walk_index(k, length));
    q[body::kRootX] += 0.045 * walk_index(k, length);
    truth.push_back(q);
    volumes.push_back(fit_test::exact_volume(shape, truth.back(), 0.045));
  }
  fit::FitConfig cfg;
  const Run once = track_all(cfg, volumes);  // N = 0: the eval's one-frame search
  for (int budget : {20, 40}) {
    cfg.init_iterations_per_frame = budget;
    const Run run = track_all(cfg, volumes);
    int end = 0;
    while (end < frames && run.reports[std::size_t(end)].searching) ++end;
    INFO("budget " << budget << ": the search ended on frame " << end);
    REQUIRE(end + 10 < frames);
    CHECK(run.reports[std::size_t(end)].initialized);
    // From the end of the search on: as accurate as the one-frame search
    // on the same frames (measured: within 1 mm), never lost again.
    double worst = 0, worst_once = 0;
    int lost = 0;
    for (int k = end; k < frames; ++k) {
      worst = std::max(worst, fit_test::posture_error(shape, truth[std::size_t(k)], run.out[std::size_t(k)]));
      worst_once = std::max(worst_once, fit_test::posture_error(shape, truth[std::size_t(k)], once.out[std::size_t(k)]));
      lost += run.reports[std::size_t(k)].lost ? 1 : 0;
    }
    INFO("worst error after the search " << worst * 1000 << " mm, one-frame search " << worst_once * 1000 << " mm");
    CHECK(worst < worst_once + 0.01);
    CHECK(worst < 0.04);
    CHECK(lost == 0);
  }
}

TEST_CASE("a walk that turns back is followed through the turn (the retry after an overshot prediction)") {
  // At the sim walk's loop point the person walks back at once: the
  // constant-velocity prediction starts two fits on the wrong side. With
  // FitConfig::retry_overshoot the fit that pulled the root back against
  // the prediction is tried again from the unpredicted previous pose.
  const body::BodyShape shape = body::default_body_shape();
  const int length = 10, frames = 30;
  std::vector<std::vector<Eigen::Vector3f>> volumes;
  std::vector<body::Pose> truth;
  for (int k = 0; k < frames; ++k) {
    body::Pose q = fit_test::walk_frame(walk_index(k, length));
    // Twice the test walk's speed (9 cm per frame: a run), so that the
    // wrong-way prediction at the turn is 2.7 frames of motion off.
    q[body::kRootX] += 0.045 * walk_index(k, length);
    truth.push_back(q);
    volumes.push_back(fit_test::exact_volume(shape, q, 0.045));
  }
  fit::FitConfig cfg;
  cfg.retry_overshoot = 0.0;
  const Run plain = track_all(cfg, volumes);
  cfg.retry_overshoot = 0.5;
  const Run retry = track_all(cfg, volumes);
  // The second start runs on the frames right after each turn (the
  // sequence turns at k = 9, 18, 27) and on no frame before the first turn;
  // the result is never worse than without it (exact volumes: the plain fit
  // recovers here; on the sim board's rendered walk it lost the person at
  // every turn: docs/firmware.md, fourth session).
  int retried_after_turns = 0, retried_before = 0;
  for (int k = 1; k < frames; ++k) {
    const bool more = retry.reports[std::size_t(k)].iterations > plain.reports[std::size_t(k)].iterations;
    if (k < 10) retried_before += more ? 1 : 0;
    if (k == 10 || k == 11 || k == 19 || k == 20 || k == 28 || k == 29) retried_after_turns += more ? 1 : 0;
    if (k < 10) CHECK(retry.out[std::size_t(k)] == plain.out[std::size_t(k)]);  // no second start: identical
  }
  double worst_retry = 0, worst_plain = 0;
  for (int k = 1; k < frames; ++k) {
    worst_plain = std::max(worst_plain, fit_test::posture_error(shape, truth[std::size_t(k)], plain.out[std::size_t(k)]));
    worst_retry = std::max(worst_retry, fit_test::posture_error(shape, truth[std::size_t(k)], retry.out[std::size_t(k)]));
  }
  INFO("frames after a turn with a second start: " << retried_after_turns << " of 6; worst error "
                                                   << worst_plain * 1000 << " mm without, " << worst_retry * 1000
                                                   << " mm with");
  CHECK(retried_before == 0);
  CHECK(retried_after_turns >= 3);
  CHECK(worst_retry <= worst_plain + 0.002);
  CHECK(worst_retry < 0.03);
}

TEST_CASE("the prediction is by elapsed frames when frames were skipped (PostureTracker::set_frame_step)") {
  // The box skips frame sets when processing falls behind: a constant
  // velocity measured over one frame then predicts one frame of motion for
  // a gap of two or three. With set_frame_step() the prediction spans the
  // gap. One LM iteration per frame, so that the start shows in the result;
  // a person gliding at a constant velocity (5 cm and 0.05 rad per frame).
  const body::BodyShape shape = body::default_body_shape();
  const auto glide = [](int i) {
    body::Pose q = fit_test::walking_pose(-0.3 + 0.05 * i, 0.1, 0.3 + 0.05 * i);
    return q;
  };
  std::vector<int> shown = {0, 1, 2, 3, 5, 7, 9, 10, 11, 13};
  std::vector<std::vector<Eigen::Vector3f>> volumes;
  for (int i : shown) volumes.push_back(fit_test::exact_volume(shape, glide(i), 0.045));
  double error[2] = {0, 0};
  for (int with_step = 0; with_step < 2; ++with_step) {
    fit::FitConfig cfg;
    cfg.obe_iterations = 1;
    cfg.loss_retry_fits = 0;
    cfg.jump_continue_ratio = 0;  // more fits on a frame would hide its start
    cfg.arm_reseed_iterations = 0;
    fit::PostureTracker tracker;
    REQUIRE(tracker.init(shape, cfg));
    for (std::size_t j = 0; j < shown.size(); ++j) {
      if (with_step && j > 0) tracker.set_frame_step(double(shown[j] - shown[j - 1]));
      body::Pose out;
      fit::FitReport report;
      REQUIRE(tracker.track(volumes[j], out, report));
      if (j >= 2 && shown[j] - shown[j - 1] > 1)
        error[with_step] += fit_test::posture_error(shape, glide(shown[j]), out);
    }
  }
  INFO("error summed over the frames after a gap: " << error[0] * 1000 << " mm by calls, " << error[1] * 1000
                                                     << " mm by elapsed frames");
  CHECK(error[1] < 0.8 * error[0]);
}

namespace {

// Poses as the eval retargets them (the truth of a frame of `hullcap eval`,
// HULLCAP_EVAL_DUMP): the held-out bend (CMU 02_06) at 15 s, frame 0: a
// squat (root 0.60 m, hips 87-90 deg, knees 107-108, trunk 73 deg forward);
// frame 24: upright, the right arm raised forward and up (shoulder flexion
// 118 deg, elbow 64).
body::Pose pose_of(std::initializer_list<double> values) {
  body::Pose q;
  int k = 0;
  for (double v : values) q[k++] = v;
  return q;
}
const body::Pose kSquat = pose_of({-0.1173, -0.0473, 0.5999, 0.6841, 0.3336, 0.0163, 0.9509, -0.1581,
                                   0.2207, -0.1086, 0.4021, -0.0408, 0.1133, 0.0095, 0.2303, 0.8659,
                                   1.0212, 0.2672, 0.8363, 1.0195, 1.5135, -0.1231, 0.0077, 1.8889,
                                   0.5626, 0.2453, 1.5710, 0.5545, -0.2527, 1.8601, 0.5296, 0.1745});
const body::Pose kArmRaised = pose_of({0.0965, 0.0427, 0.9778, 0.8303, -0.0424, -0.1593, -0.0972, 0.1147,
                                       0.1546, -0.4178, 0.1544, -0.3761, -0.1454, 0.0814, -0.2149, 0.3934,
                                       2.0634, 0.3976, 0.8272, 1.1091, 0.0714, 0.1848, 0.2437, 0.4446,
                                       0.2718, 0.0755, -0.1255, -0.1465, -0.3136, 0.0259, 0.1548, 0.5039});

// cmu_88_09 at 2.1 s, frame 0 (root x, y zeroed): crouched, the left
// forearm across the belly (shoulder flexion 35, adduction 15, internal
// rotation 77 deg, elbow 123 deg).
const body::Pose kForearmAcross = pose_of({0.0, 0.0, 0.7948, 0.0354, 0.3378, 0.1785, 0.0119, -0.2186,
                                           -0.1938, -0.2428, -0.1149, 0.2520, 0.6168, -0.2695, 1.3430, 2.1472,
                                           -0.2736, 0.3868, -0.3705, 1.5938, 0.3518, 0.1113, -0.2678, 1.4001,
                                           0.1302, 0.0615, 1.3001, 0.1981, 0.2434, 1.0886, 0.0306, 0.2459});

// The one-frame person search on the exact volume of `truth`: its error (m).
double searched_error(const fit::FitConfig& cfg, const body::Pose& truth, double voxel, int* iterations = nullptr) {
  const body::BodyShape shape = body::default_body_shape();
  fit::PoseFitter fitter;
  REQUIRE(fitter.init(shape, cfg));
  const std::vector<Eigen::Vector3f> volume = fit_test::exact_volume(shape, truth, voxel);
  body::Pose out;
  fit::FitReport report;
  REQUIRE(fitter.initialize(volume, out, report));
  if (iterations) *iterations = report.iterations;
  return fit_test::posture_error(shape, truth, out);
}

}  // namespace

TEST_CASE("the person search finds a squat (crouched starts) from its exact volume") {
  // The standing starts stood a squatting person up (the held-out bend at
  // 15 s: the search failed on 12 frames in a row). Measured (one-frame
  // search, voxels only): 275 / 364 mm at 35 / 45 mm voxels without the
  // crouched starts, 10 / 13 mm with. (The gymnastic frame 32, leaning on
  // bent knees, went 110 -> 8 mm with the dumped pose, but with the pose
  // rounded to 4 decimals as here the search finds it without them too:
  // not a test.)
  fit::FitConfig without;
  without.init_crouch_headings = 0;
  const fit::FitConfig search;
  for (double voxel : {0.035, 0.045}) {
    const double before = searched_error(without, kSquat, voxel), after = searched_error(search, kSquat, voxel);
    INFO("voxel " << voxel * 1000 << " mm: " << before * 1000 << " mm without the crouched starts, " << after * 1000
                  << " mm with");
    CHECK(before > 0.1);
    CHECK(after < 0.03);
  }
}

TEST_CASE("the person search finds an arm raised forward and up (arm restarts) from its exact volume") {
  // The standing starts (arms down) folded the trunk sideways into a raised
  // arm's voxels, and a body upside down scored lower; the restarts raise
  // each arm forward, up and to the side, kept when D drops and the arm
  // reaches into the volume. Measured: 1077 / 1085 mm without them at 35 /
  // 45 mm voxels, 15 / 17 mm with.
  fit::FitConfig without;
  without.init_arm_restarts = false;
  const fit::FitConfig search;
  for (double voxel : {0.035, 0.045}) {
    int it_without = 0, it_with = 0;
    const double before = searched_error(without, kArmRaised, voxel, &it_without);
    const double after = searched_error(search, kArmRaised, voxel, &it_with);
    INFO("voxel " << voxel * 1000 << " mm: " << before * 1000 << " mm without the arm restarts (" << it_without
                  << " iterations), " << after * 1000 << " mm with (" << it_with << ")");
    CHECK(before > 0.1);
    CHECK(after < 0.03);
  }
}

TEST_CASE("a fit that costs far more than the good frames before it is a loss (FitConfig::loss_cost_ratio)") {
  // The loss test's shares (RMS, coverage, rays missed) pass some wrong
  // poses: the cartwheel landed with its arms and legs tangled after a
  // re-initialisation and was tracked 150-230 mm off to the end of the clip,
  // its D per residual 2-7 x what the frames before the loss cost. Here the
  // shares are switched off, so only the cost ratio can see the loss: a body
  // turned and moved 0.6 m off on frame 8 is taken for lost and found again
  // with the ratio, and tracked off without it.
  const body::BodyShape shape = body::default_body_shape();
  std::vector<std::vector<Eigen::Vector3f>> volumes;
  std::vector<body::Pose> truth;
  for (int k = 0; k < 14; ++k) {
    truth.push_back(fit_test::walk_frame(k));
    volumes.push_back(fit_test::exact_volume(shape, truth.back(), 0.045));
  }
  fit::FitConfig cfg;
  CHECK(cfg.loss_cost_ratio == 2.0);  // the default (docs/fitting.md)
  cfg.loss_rms_m = 10;
  cfg.loss_min_coverage = 0;
  cfg.loss_max_outside = 1;
  cfg.loss_max_silhouette_missed = 1;
  const auto run = [&](double ratio, double& error_after, bool& lost_at_injection) {
    fit::FitConfig c = cfg;
    c.loss_cost_ratio = ratio;
    fit::PostureTracker tracker;
    REQUIRE(tracker.init(shape, c));
    error_after = 0;
    lost_at_injection = false;
    for (int k = 0; k < 14; ++k) {
      if (k == 8) {
        body::Pose wrong = truth[8];
        wrong[body::kRootX] += 0.6;
        wrong[body::kPelvisRotation] += 2.0;
        body::clamp_to_bounds(wrong);
        tracker.inject_pose(wrong);
      }
      body::Pose out;
      fit::FitReport report;
      REQUIRE(tracker.track(volumes[std::size_t(k)], out, report));
      if (k < 8) CHECK_FALSE(report.lost);
      if (k == 8) lost_at_injection = report.lost;
      if (k >= 8) error_after = std::max(error_after, fit_test::posture_error(shape, truth[std::size_t(k)], out));
    }
  };
  double with_ratio = 0, without = 0;
  bool lost_with = false, lost_without = true;
  run(cfg.loss_cost_ratio, with_ratio, lost_with);
  run(0.0, without, lost_without);
  INFO("worst posture error from the injected frame on: " << 1000 * with_ratio << " mm with the cost ratio, "
                                                          << 1000 * without << " mm without");
  CHECK(lost_with);
  CHECK_FALSE(lost_without);
  CHECK(with_ratio < 0.02);
  CHECK(without > 0.1);
}

TEST_CASE("the person search finds a forearm folded across the trunk (arm restarts) from its exact volume") {
  // cmu_88_09 at 2.1 s: the search of the eighth session left the left arm
  // hanging straight (the tracked clip 53.5 mm, its first frame 99 mm,
  // at 1.27 x the truth's D). The restart with the forearm across the
  // trunk finds it. Measured at 35 mm voxels: 102 mm without the arm
  // restarts, 8 mm with; at 45 mm 93 / 50 mm (not found: not asserted).
  fit::FitConfig without;
  without.init_arm_restarts = false;
  const double before = searched_error(without, kForearmAcross, 0.035);
  const double after = searched_error(fit::FitConfig{}, kForearmAcross, 0.035);
  INFO(before * 1000 << " mm without the arm restarts, " << after * 1000 << " mm with");
  CHECK(before > 0.06);
  CHECK(after < 0.03);
}
