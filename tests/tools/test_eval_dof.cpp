// The eval's per-DOF angle errors (`hullcap eval --json`: angle_per_dof_deg):
// wrapping, bias vs spread, agreement with the Table 5 figure, and the JSON.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <vector>

#include "eval_pipeline.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"

using namespace hullcap;
using tools::eval::DofErrors;

namespace {
constexpr double kRad = std::numbers::pi / 180.0;

body::Pose standing() {
  body::Pose q = body::Pose::Zero();
  q[body::kRootZ] = 1.0;
  return q;
}
}  // namespace

TEST_CASE("per-DOF errors: angles wrap, bias and spread are separated, the root is in mm") {
  std::vector<body::Pose> truth(4, standing()), fit(4, standing());
  for (int i = 0; i < 4; ++i) {
    // Heading across the +-180 deg seam: fit -179, truth +179 is a +2 deg error, not -358.
    truth[i][body::kPelvisRotation] = 179 * kRad;
    fit[i][body::kPelvisRotation] = -179 * kRad;
    // A constant offset (bias 5, spread 0) ...
    truth[i][body::kShoulderRRotation] = (10 + i) * kRad;
    fit[i][body::kShoulderRRotation] = (15 + i) * kRad;
    // ... and noise around 0 (bias 0, mean |e| 3).
    fit[i][body::kNeckRotation] = (i % 2 ? -3 : 3) * kRad;
    fit[i][body::kRootX] = 0.01;  // 10 mm
  }
  const DofErrors e = tools::eval::dof_errors(fit, truth);
  CHECK(e[body::kPelvisRotation].bias == Approx(2.0).margin(1e-9));
  CHECK(e[body::kPelvisRotation].mean_abs == Approx(2.0).margin(1e-9));
  CHECK(e[body::kPelvisRotation].truth_mean == Approx(179.0).margin(1e-9));
  CHECK(e[body::kShoulderRRotation].bias == Approx(5.0).margin(1e-9));
  CHECK(e[body::kShoulderRRotation].std == Approx(0.0).margin(1e-9));
  CHECK(e[body::kShoulderRRotation].truth_mean == Approx(11.5).margin(1e-9));
  CHECK(e[body::kShoulderRRotation].truth_std == Approx(std::sqrt(5.0 / 3.0)).margin(1e-9));
  CHECK(e[body::kNeckRotation].bias == Approx(0.0).margin(1e-9));
  CHECK(e[body::kNeckRotation].mean_abs == Approx(3.0).margin(1e-9));
  CHECK(e[body::kNeckRotation].std == Approx(std::sqrt(4 * 9.0 / 3.0)).margin(1e-9));
  CHECK(e[body::kNeckRotation].max_abs == Approx(3.0).margin(1e-9));
  CHECK(e[body::kRootX].bias == Approx(10.0).margin(1e-9));
  CHECK(e[body::kLumbarFlexion].mean_abs == 0.0);
  // Table 5's per-frame figure: (2 + 5 + 3) / 29 deg; the joint-angle figure leaves the pelvis out: (5 + 3) / 26.
  CHECK(tools::eval::mean_angle_error_deg(fit[0], truth[0]) == Approx(10.0 / 29.0).margin(1e-9));
  CHECK(tools::eval::mean_joint_angle_error_deg(fit[0], truth[0]) == Approx(8.0 / 26.0).margin(1e-9));

  const JsonValue angles = tools::eval::dof_errors_json(e, true);
  REQUIRE(angles.is_object());
  CHECK(angles.size() == 29);
  CHECK(angles.find("root_x") == nullptr);
  const JsonValue* shoulder = angles.find("shoulder_r_rotation");
  REQUIRE(shoulder != nullptr);
  REQUIRE(shoulder->find("bias") != nullptr);
  CHECK(shoulder->find("bias")->number() == Approx(5.0).margin(1e-9));
  CHECK(shoulder->find("mean_abs")->number() == Approx(5.0).margin(1e-9));
  const JsonValue root = tools::eval::dof_errors_json(e, false);
  CHECK(root.size() == 3);
  REQUIRE(root.find("root_x") != nullptr);
  CHECK(root.find("root_x")->find("bias")->number() == Approx(10.0).margin(1e-9));
}

TEST_CASE("ball-joint errors: rotations, not Euler angles (one rotation, two angle triples, no error)") {
  body::Pose truth = body::Pose::Zero();
  const int f = body::dof_index("shoulder_l_flexion"), a = body::dof_index("shoulder_l_abduction"),
            r = body::dof_index("shoulder_l_rotation");
  REQUIRE(f >= 0);
  REQUIRE(a >= 0);
  REQUIRE(r >= 0);
  truth[f] = 0.3;
  truth[a] = 0.2;
  truth[r] = 0.1;
  CHECK(tools::eval::mean_ball_joint_error_deg(truth, truth) == Approx(0).margin(1e-9));
  body::Pose off = truth;
  off[f] += 10 * kRad;  // one ball joint of four turned by 10 deg
  CHECK(tools::eval::mean_ball_joint_error_deg(off, truth) == Approx(2.5).margin(1e-6));
  // Any three-axis angle sequence: (x, y, z) and (x + pi, pi - y, z + pi)
  // are the same rotation; the per-DOF error sees 3 x ~180 deg.
  body::Pose twin = truth;
  twin[f] += std::numbers::pi;
  twin[a] = std::numbers::pi - twin[a];
  twin[r] += std::numbers::pi;
  CHECK(tools::eval::mean_ball_joint_error_deg(twin, truth) == Approx(0).margin(1e-6));
  CHECK(tools::eval::mean_angle_error_deg(twin, truth) > 15.0);
}

TEST_CASE("per-DOF errors of a real eval run average to its angle_mean_deg and reach the JSON") {
  auto rig = hal::load_rig_file(std::string(HULLCAP_SHARED_DIR) + "/benchmark/paper_rig.json");
  REQUIRE(rig);
  auto motion = sim::load_bvh_motion(std::string(HULLCAP_SHARED_DIR) + "/data/mocap/cmu_02_01_walk.bvh", 0.3, 3);
  REQUIRE(motion);
  tools::eval::RenderOptions ro;
  ro.from_images = false;  // the studio's masks: fast
  auto seq = tools::eval::render_sequence(*rig, *motion, ro, nullptr);
  REQUIRE(seq);
  tools::eval::RunOptions run;
  run.voxel_m = 0.045;
  run.mode = fit::FitMode::kObe;
  auto r = tools::eval::run_fit(*rig, *seq, run);
  REQUIRE(r);
  REQUIRE(r->poses.size() == 3);
  double sum = 0;
  for (int k = 3; k < body::kDofs; ++k) sum += r->dof[k].mean_abs;
  CHECK(sum / 29.0 == Approx(r->angle_deg.mean).epsilon(1e-9));
  double joints = 0;
  for (int k = 6; k < body::kDofs; ++k) joints += r->dof[k].mean_abs;
  CHECK(joints / 26.0 == Approx(r->joint_angle_deg.mean).epsilon(1e-9));
  // Bias and mean |e|: |bias| <= mean |e| for every DOF, and the run is not trivially exact.
  for (int k = 0; k < body::kDofs; ++k) CHECK(std::abs(r->dof[k].bias) <= r->dof[k].mean_abs + 1e-9);
  CHECK(r->angle_deg.mean > 0.0);

  const JsonValue j = tools::eval::result_json(*seq, run, *r);
  const JsonValue* per = j.find("angle_per_dof_deg");
  REQUIRE(per != nullptr);
  CHECK(per->size() == 29);
  REQUIRE(per->find("neck_rotation") != nullptr);
  CHECK(per->find("neck_rotation")->find("mean_abs")->number() ==
        Approx(r->dof[body::kNeckRotation].mean_abs).margin(1e-12));
  REQUIRE(j.find("root_error_mm") != nullptr);
  REQUIRE(j.find("joint_angle_mean_deg") != nullptr);

  // The per-DOF bar plot of the paper tables.
  const std::string png = std::string(HULLCAP_TEST_TMP) + "/eval_dof_plot.png";
  REQUIRE(tools::eval::plot_dof_errors(png, "test", {{"a", r->dof}, {"b", r->dof}}));
  auto bytes = hal::read_file(png);
  REQUIRE(bytes);
  CHECK(bytes->substr(1, 3) == "PNG");

  // The long CSV: a header and one row per frame and DOF.
  const std::string csv = tools::eval::dof_csv(*seq, *r);
  CHECK(std::count(csv.begin(), csv.end(), '\n') == 1 + 3 * body::kDofs);
}

TEST_CASE("one fit from the true pose keeps the ankle dorsiflexion (the foot's tilted ray ellipsoid)") {
  // The foot's mesh is tall at the heel and flat at the toes: its centre
  // line slopes ~5 deg in the segment frame, so the bare OBE's ends are off
  // the surface and at the true pose the rays at the toes and the heel miss
  // it. Measured with this eval (--start-at-truth, full 35 mm): both ankles
  // -3 deg on every paper sequence with the OBE's axes, ~0 with the tilted
  // ray ellipsoid (docs/fitting.md, "Angle errors per DOF").
  auto rig = hal::load_rig_file(std::string(HULLCAP_SHARED_DIR) + "/benchmark/paper_rig.json");
  REQUIRE(rig);
  auto motion = sim::load_bvh_motion(std::string(HULLCAP_SHARED_DIR) + "/data/mocap/cmu_02_03_run_jog.bvh", 0.02, 12);
  REQUIRE(motion);
  tools::eval::RenderOptions ro;
  ro.from_images = false;
  auto seq = tools::eval::render_sequence(*rig, *motion, ro, nullptr);
  REQUIRE(seq);
  // The ellipsoid rays in both stages (the mesh stage's mesh-tight rays,
  // the default, follow the foot's mesh whatever the tilt: checked below).
  const auto ankle_bias = [&](bool tilt, bool mesh_rays = false) {
    tools::eval::RunOptions run;
    run.voxel_m = 0.035;
    run.mode = fit::FitMode::kFull;
    run.start_at_truth = true;
    run.fit_config.silhouette_tilt = tilt;
    run.fit_config.silhouette_mesh_rays = mesh_rays;
    auto r = tools::eval::run_fit(*rig, *seq, run);
    REQUIRE(r);
    return 0.5 * (r->dof[body::kAnkleLDorsiflexion].bias + r->dof[body::kAnkleRDorsiflexion].bias);
  };
  const double with_tilt = ankle_bias(true), without = ankle_bias(false);
  INFO("mean ankle dorsiflexion bias (fit - truth): tilted " << with_tilt << " deg, OBE axes " << without << " deg");
  CHECK(std::abs(with_tilt) < 1.2);
  CHECK(without < -2.0);  // the bias the tilt removes (the test would not show a regression without it)
  const double mesh_rays = ankle_bias(true, true);
  INFO("with the mesh-tight rays in the mesh stage: " << mesh_rays << " deg");
  CHECK(std::abs(mesh_rays) < 1.2);
}
