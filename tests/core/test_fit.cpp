// Posture fitting (core/include/hullcap/core/fit.hpp): distances and their
// derivatives, Jacobians against numeric differentiation, bounds, and a known
// pose recovered from its own exact volume.

#include <catch2/catch.hpp>
#include <cmath>

#include "../../core/src/fit_workspace.hpp"
#include "fit_test_volume.hpp"
#include "hullcap/core/fit.hpp"

using namespace hullcap;
using Eigen::Vector3d;

TEST_CASE("ellipsoid distance is exact on the axes and its gradient matches differences") {
  const Vector3d a(0.05, 0.08, 0.2);
  CHECK(fit::ellipsoid_distance(Vector3d(0.10, 0, 0), a, nullptr) == Approx(0.05).margin(1e-12));
  CHECK(fit::ellipsoid_distance(Vector3d(0, 0, 0.15), a, nullptr) == Approx(-0.05).margin(1e-12));
  CHECK(fit::ellipsoid_distance(Vector3d(0, -0.2, 0), a, nullptr) == Approx(0.12).margin(1e-12));
  const Vector3d points[] = {{0.1, 0.03, 0.12}, {0.01, -0.02, 0.05}, {-0.3, 0.2, -0.4}, {0.04, 0.0, -0.19}};
  for (const Vector3d& p : points) {
    Vector3d g;
    fit::ellipsoid_distance(p, a, &g);
    for (int k = 0; k < 3; ++k) {
      const double h = 1e-6;
      Vector3d pp = p, pm = p;
      pp[k] += h;
      pm[k] -= h;
      const double num = (fit::ellipsoid_distance(pp, a, nullptr) - fit::ellipsoid_distance(pm, a, nullptr)) / (2 * h);
      CHECK(g[k] == Approx(num).epsilon(1e-5).margin(1e-7));
    }
  }
}

TEST_CASE("point-triangle distance covers faces, edges and vertices") {
  const Vector3d a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  CHECK(std::sqrt(fit::point_triangle_distance_sq(Vector3d(0.2, 0.2, 0.5), a, b, c)) == Approx(0.5));
  CHECK(std::sqrt(fit::point_triangle_distance_sq(Vector3d(-1, -1, 0), a, b, c)) == Approx(std::sqrt(2.0)));
  CHECK(std::sqrt(fit::point_triangle_distance_sq(Vector3d(0.5, -2, 0), a, b, c)) == Approx(2.0));
  CHECK(std::sqrt(fit::point_triangle_distance_sq(Vector3d(1, 1, 0), a, b, c)) == Approx(std::sqrt(0.5)));
}

TEST_CASE("mesh distance tables: negative inside the segment, right distance outside") {
  static body::BodyMesh mesh;
  const body::BodyShape shape = body::default_body_shape();
  body::build_mesh(shape, mesh);
  fit::DistanceTable t;
  fit::build_distance_table(mesh, body::kThighL, 0.015, 0.06, t);
  REQUIRE(t.nx > 2);
  double d;
  // The thigh's axis (segment frame: along -z) is inside.
  REQUIRE(t.sample(Vector3d(0, 0, -0.2), d, nullptr));
  CHECK(d < -0.03);
  // Beside the thigh, at mid length, about 0.05 m from the surface.
  const double half_depth = 0.5 * shape.segment[body::kThighL].depth;
  REQUIRE(t.sample(Vector3d(half_depth + 0.05, 0, -0.15), d, nullptr));
  CHECK(d == Approx(0.05).margin(0.012));
  // Gradient points outwards (+x there).
  Vector3d g;
  REQUIRE(t.sample(Vector3d(half_depth + 0.03, 0, -0.15), d, &g));
  CHECK(g.x() > 0.8);
}

TEST_CASE("analytic twists agree with forward-kinematics differences") {
  const body::BodyShape shape = body::default_body_shape();
  body::Pose q = fit_test::walking_pose();
  q[body::kPelvisTilt] = 0.2;
  q[body::kPelvisObliquity] = -0.1;
  q[body::kAnkleLAbduction] = 0.2;
  q[body::kAnkleRAbduction] = -0.15;
  q[body::kShoulderRRotation] = 0.3;
  q[body::kHipRRotation] = -0.2;
  q[body::kNeckLateralBending] = 0.2;
  body::Skeleton sk;
  body::forward_kinematics(shape, q, sk);
  std::array<Vector3d, body::kDofs> va, wa, vn, wn;
  fit::analytic_twists(shape, q, sk, va, wa);
  fit::numeric_twists(shape, q, vn, wn);
  for (int k = 0; k < body::kDofs; ++k) {
    INFO("DOF " << body::kDofTable[k].name);
    CHECK((va[k] - vn[k]).norm() < 1e-6);
    CHECK((wa[k] - wn[k]).norm() < 1e-6);
  }
}

namespace {

// Jacobian of the residuals (fixed assignment) against central differences.
void check_jacobian(fit::FitMode mode, fit::PoseFitter::Stage stage, double model_weight = 0) {
  const body::BodyShape shape = body::default_body_shape();
  const body::Pose truth = fit_test::walking_pose();
  const auto voxels = fit_test::exact_volume(shape, truth, 0.05);
  REQUIRE(voxels.size() > 200);
  fit::FitConfig cfg;
  cfg.mode = mode;
  cfg.model_weight = model_weight;
  cfg.voxel_size_m = 0.05;
  fit::PoseFitter fitter;
  REQUIRE(fitter.init(shape, cfg));
  // A pose away from the solution, off every bound.
  body::Pose q = truth;
  for (int k = 3; k < body::kDofs; ++k) q[k] += 0.04 * std::sin(2.1 * k);
  q[body::kRootX] += 0.02;
  body::clamp_to_bounds(q);
  Eigen::VectorXd r;
  Eigen::MatrixXd j;
  const int n = fitter.residuals_and_jacobian(stage, voxels, q, r, j);
  if (model_weight > 0) {
    REQUIRE(n > static_cast<int>(voxels.size()));  // voxel rows, then one row per mesh vertex
    CHECK(r.tail(n - voxels.size()).maxCoeff() > 0);  // some vertices are outside the hull
  } else {
    REQUIRE(n == static_cast<int>(voxels.size()));
  }
  Eigen::MatrixXd num(n, body::kDofs);
  for (int k = 0; k < body::kDofs; ++k) {
    const double h = k < 3 ? 1e-6 : 1e-6;
    body::Pose qp = q, qm = q;
    qp[k] += h;
    qm[k] -= h;
    Eigen::VectorXd rp, rm;
    fitter.residuals_at(stage, voxels, q, qp, rp);
    fitter.residuals_at(stage, voxels, q, qm, rm);
    num.col(k) = (rp - rm) / (2 * h);
  }
  // Per DOF: relative error of the column (the mesh stage's trilinear table
  // has kinks at cell faces, where one-sided slopes differ: allow a few rows).
  for (int k = 0; k < body::kDofs; ++k) {
    INFO("DOF " << body::kDofTable[k].name);
    const double scale = std::max(1e-9, num.col(k).norm());
    const double err = (j.col(k) - num.col(k)).norm() / scale;
    CHECK(err < (stage == fit::PoseFitter::Stage::kObe && model_weight == 0 ? 1e-5 : 0.05));
  }
}

}  // namespace

TEST_CASE("OBE stage Jacobian matches numeric differentiation") {
  check_jacobian(fit::FitMode::kObe, fit::PoseFitter::Stage::kObe);
}

TEST_CASE("mesh stage Jacobian matches numeric differentiation") {
  check_jacobian(fit::FitMode::kFull, fit::PoseFitter::Stage::kMesh);
}

TEST_CASE("model-to-hull term Jacobian matches numeric differentiation") {
  check_jacobian(fit::FitMode::kObe, fit::PoseFitter::Stage::kObe, 2.0);
}

TEST_CASE("every DOF bound is honoured, by both optimisers") {
  const body::BodyShape shape = body::default_body_shape();
  // A start far outside every bound; then a straight knee and elbow (at
  // their lower bound 0) that the fit must not push below.
  body::Pose truth = fit_test::walking_pose();
  const auto voxels = fit_test::exact_volume(shape, truth, 0.05);
  for (auto optimizer : {fit::Optimizer::kLevenbergMarquardt, fit::Optimizer::kGradient}) {
    fit::FitConfig cfg;
    cfg.optimizer = optimizer;
    cfg.gradient_iterations = 30;
    fit::PoseFitter fitter;
    REQUIRE(fitter.init(shape, cfg));
    body::Pose start = truth;
    for (int k = 3; k < body::kDofs; ++k) start[k] = (k % 2 ? 1 : -1) * 10.0;  // far out of range
    body::Pose out;
    fit::FitReport report;
    REQUIRE(fitter.fit(voxels, start, out, report));
    for (int k = 0; k < body::kDofs; ++k) {
      INFO("DOF " << body::kDofTable[k].name);
      CHECK(out[k] >= body::kDofTable[k].min - 1e-12);
      CHECK(out[k] <= body::kDofTable[k].max + 1e-12);
    }
    // Knee flexion is bounded at 0: pulling a straight leg further stays at 0.
    body::Pose straight = truth;
    straight[body::kKneeLFlexion] = 0.0;
    straight[body::kElbowRFlexion] = 0.0;
    const auto v2 = fit_test::exact_volume(shape, straight, 0.05);
    REQUIRE(fitter.fit(v2, straight, out, report));
    CHECK(out[body::kKneeLFlexion] >= 0.0);
    CHECK(out[body::kElbowRFlexion] >= 0.0);
  }
}

TEST_CASE("a known pose is recovered from its own exact volume") {
  const body::BodyShape shape = body::default_body_shape();
  const body::Pose truth = fit_test::walking_pose();
  const auto voxels = fit_test::exact_volume(shape, truth, 0.035);
  body::Pose start = truth;
  for (int k = 3; k < body::kDofs; ++k) start[k] += 0.06 * std::sin(1.3 * k);
  start[body::kRootX] += 0.04;
  start[body::kRootY] -= 0.03;
  const double start_error = fit_test::posture_error(shape, truth, start);
  REQUIRE(start_error > 0.04);
  SECTION("full mode (OBE then mesh), Levenberg-Marquardt") {
    fit::FitConfig cfg;
    cfg.mode = fit::FitMode::kFull;
    cfg.mesh_iterations = 15;
    fit::PoseFitter fitter;
    REQUIRE(fitter.init(shape, cfg));
    body::Pose out;
    fit::FitReport report;
    REQUIRE(fitter.fit(voxels, start, out, report));
    const double err = fit_test::posture_error(shape, truth, out);
    INFO("posture error " << err * 1000 << " mm from " << start_error * 1000);
    CHECK(err < 0.008);
    CHECK_FALSE(report.lost);
  }
  SECTION("obe mode") {
    fit::FitConfig cfg;
    cfg.obe_iterations = 20;
    fit::PoseFitter fitter;
    REQUIRE(fitter.init(shape, cfg));
    body::Pose out;
    fit::FitReport report;
    REQUIRE(fitter.fit(voxels, start, out, report));
    const double err = fit_test::posture_error(shape, truth, out);
    INFO("posture error " << err * 1000 << " mm from " << start_error * 1000);
    CHECK(err < 0.016);
  }
  SECTION("the paper's gradient method lowers D and moves towards the pose") {
    fit::FitConfig cfg;
    cfg.optimizer = fit::Optimizer::kGradient;
    cfg.gradient_iterations = 60;
    fit::PoseFitter fitter;
    REQUIRE(fitter.init(shape, cfg));
    body::Pose out;
    fit::FitReport report;
    REQUIRE(fitter.fit(voxels, start, out, report));
    CHECK(fitter.cost(fit::PoseFitter::Stage::kObe, voxels, out) <
          0.5 * fitter.cost(fit::PoseFitter::Stage::kObe, voxels, start));
    CHECK(fit_test::posture_error(shape, truth, out) < 0.7 * start_error);
  }
}

TEST_CASE("automatic initialisation finds a standing performer with no start pose") {
  const body::BodyShape shape = body::default_body_shape();
  const body::Pose truth = fit_test::walking_pose(-0.6, 0.4, 2.5);  // turned far round
  const auto voxels = fit_test::exact_volume(shape, truth, 0.04);
  fit::FitConfig cfg;
  fit::PoseFitter fitter;
  REQUIRE(fitter.init(shape, cfg));
  body::Pose out;
  fit::FitReport report;
  REQUIRE(fitter.initialize(voxels, out, report));
  CHECK(report.initialized);
  CHECK_FALSE(report.lost);
  const double err = fit_test::posture_error(shape, truth, out);
  INFO("posture error " << err * 1000 << " mm");
  CHECK(err < 0.025);
}

TEST_CASE("bad configurations are refused with a reason") {
  fit::PoseFitter fitter;
  fit::FitConfig cfg;
  cfg.max_voxels = 0;
  auto st = fitter.init(body::default_body_shape(), cfg);
  REQUIRE_FALSE(st);
  CHECK(st.error().text().find("max_voxels") != std::string::npos);
  cfg = fit::FitConfig{};
  cfg.segment_weights[3] = -1;
  CHECK_FALSE(fitter.init(body::default_body_shape(), cfg));
  body::BodyShape bad = body::default_body_shape();
  bad.segment[body::kHead].length = 0;
  CHECK_FALSE(fitter.init(bad, fit::FitConfig{}));
}
