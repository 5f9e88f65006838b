// Local minima of the warm fit (docs/fitting.md, "Local minima, fifth
// session"): after the per-frame arm re-seeding moves a stuck arm, the rest
// of the body is still fitted around the wrong arm; the whole-body refit
// from the re-seeded pose (FitConfig::arm_reseed_refit) lets it follow.

#include <catch2/catch.hpp>
#include <cmath>
#include <vector>

#include "fit_test_volume.hpp"
#include "hullcap/core/fit.hpp"

using namespace hullcap;

TEST_CASE("after an arm re-seed the whole-body refit brings the rest of the body back") {
  // The rendered linear walk's frame 28 (full 35 mm): the left arm stuck,
  // the root pulled 75 mm aside and the hips bent to match; the arm
  // re-seeding moved the arm, but with the body fitted around the wrong
  // arm the frame stayed 36 mm off (D 2.51 against 1.96 at the truth); one
  // whole-body fit from the re-seeded pose reached 9.5 mm (D 1.84). Here:
  // the exact volume of a walk frame, the right arm stuck in a hull-bulge
  // pose, the root moved 6 cm towards it and the legs bent.
  const body::BodyShape shape = body::default_body_shape();
  const body::Pose truth = fit_test::walk_frame(2);
  const auto volume = fit_test::exact_volume(shape, truth, 0.035);
  body::Pose stuck = truth;
  stuck[body::kShoulderRFlexion] = -1.2;
  stuck[body::kShoulderRAbduction] = -0.3;
  stuck[body::kShoulderRRotation] = -0.9;
  stuck[body::kElbowRFlexion] = 1.6;
  stuck[body::kRootX] += 0.04;
  stuck[body::kRootY] -= 0.045;
  stuck[body::kHipLFlexion] += 0.25;
  stuck[body::kHipRFlexion] += 0.25;
  stuck[body::kHipLAbduction] += 0.15;
  stuck[body::kPelvisRotation] += 0.2;
  body::clamp_to_bounds(stuck);
  double error[2] = {0, 0}, cost[2] = {0, 0};
  for (int refit = 0; refit < 2; ++refit) {
    fit::FitConfig cfg;
    cfg.mode = fit::FitMode::kFull;
    cfg.arm_reseed_refit = refit != 0;
    fit::PostureTracker tracker;
    REQUIRE(tracker.init(shape, cfg));
    tracker.inject_pose(stuck);
    body::Pose out;
    fit::FitReport report;
    REQUIRE(tracker.track(volume, out, report));
    CHECK_FALSE(report.initialized);
    error[refit] = fit_test::posture_error(shape, truth, out);
    cost[refit] = report.cost;
  }
  INFO("posture error without the refit " << error[0] * 1000 << " mm (D " << cost[0] << "), with " << error[1] * 1000
                                          << " mm (D " << cost[1] << ")");
  CHECK(cost[1] < cost[0]);
  CHECK(error[1] < 0.7 * error[0]);
}
