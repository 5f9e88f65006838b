// Posture fitting (core/include/hullcap/core/fit.hpp): distances and their
// derivatives, Jacobians against numeric differentiation, bounds, and a known
// pose recovered from its own exact volume.

#include <array>
#include <catch2/catch.hpp>
#include <cmath>
#include <vector>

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
  for (int fronts : {0, 7}) {
    cfg = fit::FitConfig{};
    cfg.init_axis_fronts = fronts;
    st = fitter.init(body::default_body_shape(), cfg);
    REQUIRE_FALSE(st);
    CHECK(st.error().text().find("init_axis_fronts") != std::string::npos);
  }
  cfg = fit::FitConfig{};
  cfg.silhouette_model_weight = -1;
  st = fitter.init(body::default_body_shape(), cfg);
  REQUIRE_FALSE(st);
  CHECK(st.error().text().find("silhouette_model_weight") != std::string::npos);
  cfg = fit::FitConfig{};
  cfg.silhouette_model_vertex_stride = 0;
  st = fitter.init(body::default_body_shape(), cfg);
  REQUIRE_FALSE(st);
  CHECK(st.error().text().find("silhouette_model_vertex_stride") != std::string::npos);
  for (int bad_field = 0; bad_field < 4; ++bad_field) {
    cfg = fit::FitConfig{};
    if (bad_field == 0) cfg.jump_continue_ratio = -1;
    if (bad_field == 1) cfg.jump_continue_fits = -1;
    if (bad_field == 2) cfg.ray_share_restart = -0.1;
    if (bad_field == 3) cfg.ray_share_restart_margin = 1.0;
    st = fitter.init(body::default_body_shape(), cfg);
    REQUIRE_FALSE(st);
    CHECK(st.error().text().find(bad_field < 2 ? "jump_continue_ratio" : "ray_share_restart") != std::string::npos);
  }
}

namespace {

// A deterministic pseudo-random value in [-1, 1).
double wobble(int i, int k) { return std::sin(12.9898 * i + 78.233 * k + 0.5) * 0.999; }

struct KernelScene {
  static constexpr int kSegs = 15;
  std::array<Eigen::Matrix3d, kSegs> world_to_seg;  // rotation world -> OBE frame
  std::array<Vector3d, kSegs> centre, axes;
  std::array<fit::kernels::VoxelSegment, fit::kernels::kSlots> voxel_params{};
  KernelScene() {
    for (int s = 0; s < kSegs; ++s) {
      const Eigen::Quaterniond q(1.0, wobble(s, 1), wobble(s, 2), wobble(s, 3));
      world_to_seg[s] = q.normalized().toRotationMatrix();
      centre[s] = Vector3d(0.4 * wobble(s, 4), 0.4 * wobble(s, 5), 1.0 + 0.8 * wobble(s, 6));
      axes[s] = Vector3d(0.14 + 0.11 * wobble(s, 7), 0.14 + 0.11 * wobble(s, 8), 0.14 + 0.11 * wobble(s, 9));
      fit::kernels::VoxelSegment& k = voxel_params[s];
      const Vector3d o = -(world_to_seg[s] * centre[s]);
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) k.r[r * 3 + c] = static_cast<float>(world_to_seg[s](r, c));
        k.o[r] = static_cast<float>(o[r]);
        k.inv_a[r] = static_cast<float>(1.0 / axes[s][r]);
      }
      k.min_axis = static_cast<float>(axes[s].minCoeff());
      k.sqrt_w = static_cast<float>(std::sqrt(1.0 + s % 4));
      for (int j = 0; j < 3; ++j) k.centre[j] = static_cast<float>(centre[s][j]);
      k.reach = static_cast<float>(axes[s].norm() + 1e-3);
    }
  }
  // The lower bound of the distance from the sphere around the OBE.
  double bound(int s, const Vector3d& c) const { return (c - centre[s]).norm() - (axes[s].norm() + 1e-3); }
  double distance(int s, const Vector3d& c, Vector3d* grad_world) const {
    Vector3d g;
    const double d = fit::ellipsoid_distance_inv(world_to_seg[s] * (c - centre[s]), axes[s].cwiseInverse(),
                                                 axes[s].minCoeff(), grad_world ? &g : nullptr);
    if (grad_world) *grad_world = world_to_seg[s].transpose() * g;
    return d;
  }
};

}  // namespace

TEST_CASE("vectorised OBE kernels agree with the double-precision distances, gradients and ray scores") {
  const KernelScene scene;
  constexpr int n = 1003;  // not a multiple of the lane count: the tail is masked
  std::vector<float> x(n + fit::kernels::kPad, 0.f), y = x, z = x, out_d = x;
  std::vector<std::uint8_t> out_s(n + fit::kernels::kPad, 0);
  std::vector<Vector3d> points(n);
  for (int i = 0; i < n; ++i) {
    // Around the segments' centres, inside and outside.
    const Vector3d& c = scene.centre[i % KernelScene::kSegs];
    points[i] = c + Vector3d(0.35 * wobble(i, 11), 0.35 * wobble(i, 12), 0.35 * wobble(i, 13));
    x[i] = static_cast<float>(points[i].x());
    y[i] = static_cast<float>(points[i].y());
    z[i] = static_cast<float>(points[i].z());
  }
  std::array<std::int8_t, KernelScene::kSegs> all;
  for (int s = 0; s < KernelScene::kSegs; ++s) all[s] = static_cast<std::int8_t>(s);
  const double inside = 0.5, sigma = 0.05;
  fit::kernels::VoxelCost p;
  p.seg = scene.voxel_params.data();
  p.list = all.data();
  p.count = KernelScene::kSegs;
  p.inside_weight = static_cast<float>(inside);
  p.inv_sigma = static_cast<float>(1.0 / sigma);
  const auto robust = [&](int s, double d, double* dr_dd) {
    const double k = std::sqrt(1.0 + s % 4) * (d < 0 ? inside : 1.0);
    const double f = 1.0 / std::sqrt(1.0 + (d / sigma) * (d / sigma));
    if (dr_dd) *dr_dd = k * f * f * f;
    return k * d * f;
  };
  int levels = 0;
  for (int level = 0; level <= 2; ++level) {
    const fit::kernels::Kernels* kern = fit::kernels::kernels_at(level);
    if (!kern) continue;
    ++levels;
    INFO("kernels " << kern->name);
    // Assignment and cost.
    const double cost = kern->assign_voxels(p, x.data(), y.data(), z.data(), n, nullptr, nullptr, nullptr,
                                            out_d.data(), out_s.data());
    // The scalar search's rule, in double: from segment 0, a segment takes
    // the voxel when closer and its sphere bound is not above the best.
    double ref_cost = 0, worst = 0;
    int wrong_segment = 0, kept_by_bound = 0;
    for (int i = 0; i < n; ++i) {
      double best = scene.distance(0, points[i], nullptr), margin = 1e300;
      int best_s = 0;
      for (int s = 1; s < KernelScene::kSegs; ++s) {
        const double d = scene.distance(s, points[i], nullptr), b = scene.bound(s, points[i]);
        margin = std::min({margin, std::abs(d - best), std::abs(b - best)});
        if (d < best && b > best) ++kept_by_bound;
        if (d < best && b <= best) {
          best = d;
          best_s = s;
        }
      }
      worst = std::max(worst, std::abs(out_d[i] - best));
      if (out_s[i] != best_s && margin > 1e-5) ++wrong_segment;
      const double r = robust(out_s[i], out_d[i], nullptr);  // near-ties may go either way
      ref_cost += r * r;
    }
    INFO(kept_by_bound << " closer segments refused by the sphere bound");
    CHECK(kept_by_bound > 0);
    CHECK(worst < 2e-6);
    CHECK(wrong_segment == 0);
    CHECK(cost == Approx(ref_cost).epsilon(1e-5));
    // A start (partial fits): segments 0..6 as the "frozen" best, 7..14 tested.
    std::vector<float> frozen_d(n + fit::kernels::kPad, 0.f), part_d = frozen_d;
    std::vector<std::uint8_t> frozen_s(n + fit::kernels::kPad, 0), part_s = frozen_s;
    fit::kernels::VoxelCost frozen = p, moving = p;
    frozen.count = 7;
    moving.list = all.data() + 7;
    moving.count = KernelScene::kSegs - 7;
    kern->assign_voxels(frozen, x.data(), y.data(), z.data(), n, nullptr, nullptr, nullptr, frozen_d.data(),
                        frozen_s.data());
    const double cost_split = kern->assign_voxels(moving, x.data(), y.data(), z.data(), n, nullptr, frozen_d.data(),
                                                  frozen_s.data(), part_d.data(), part_s.data());
    CHECK(cost_split == Approx(cost).epsilon(1e-6));
    int differ = 0;
    for (int i = 0; i < n; ++i) differ += part_s[i] != out_s[i] || part_d[i] != out_d[i] ? 1 : 0;
    CHECK(differ == 0);
    // Normal-equation sums of segment 3 over every point (as if all were assigned to it).
    double sums[27] = {};
    kern->accumulate_voxels(scene.voxel_params[3], p.inside_weight, p.inv_sigma, x.data(), y.data(), z.data(), n, sums);
    Eigen::Matrix<double, 6, 6> a = Eigen::Matrix<double, 6, 6>::Zero();
    Eigen::Matrix<double, 6, 1> b = Eigen::Matrix<double, 6, 1>::Zero();
    for (int i = 0; i < n; ++i) {
      Vector3d g;
      const double d = scene.distance(3, points[i], &g);
      double scale;
      const double r = robust(3, d, &scale);
      Eigen::Matrix<double, 6, 1> phi;
      phi << -scale * g, -scale * points[i].cross(g);
      a += phi * phi.transpose();
      b += phi * r;
    }
    int at = 0;
    double err_a = 0, err_b = 0;
    for (int col = 0; col < 6; ++col)
      for (int row = col; row < 6; ++row) err_a = std::max(err_a, std::abs(sums[at++] - a(row, col)));
    for (int j = 0; j < 6; ++j) err_b = std::max(err_b, std::abs(sums[21 + j] - b[j]));
    INFO("normal equations: worst error " << err_a << " of " << a.cwiseAbs().maxCoeff() << ", " << err_b << " of "
                                          << b.cwiseAbs().maxCoeff());
    CHECK(err_a < 1e-5 * a.cwiseAbs().maxCoeff());
    CHECK(err_b < 1e-5 * b.cwiseAbs().maxCoeff());

    // Rays from a camera 3.5 m away: closest approach to each OBE.
    const Vector3d camera(3.2, -1.4, 1.6);
    const Eigen::Matrix3d world_R_camera =
        Eigen::AngleAxisd(0.3, Vector3d::UnitZ()).toRotationMatrix() * Eigen::AngleAxisd(-1.7, Vector3d::UnitX()).toRotationMatrix();
    std::array<fit::kernels::RaySegment, fit::kernels::kSlots> ray_params{};
    for (int s = 0; s < KernelScene::kSegs; ++s) {
      const Eigen::Matrix3d nrm = scene.axes[s].cwiseInverse().asDiagonal() * scene.world_to_seg[s] * world_R_camera;
      const Vector3d u0 = (scene.world_to_seg[s] * (camera - scene.centre[s])).cwiseQuotient(scene.axes[s]);
      for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) ray_params[s].n[r * 3 + c] = static_cast<float>(nrm(r, c));
        ray_params[s].u0[r] = static_cast<float>(u0[r]);
      }
      ray_params[s].scale = static_cast<float>(scene.axes[s][1]);
    }
    std::vector<float> rx(n + fit::kernels::kPad, 0.f), ry = rx, score = rx;
    std::vector<std::uint8_t> ray_s(n + fit::kernels::kPad, 0);
    std::vector<Vector3d> dirs(n);
    for (int i = 0; i < n; ++i) {
      // Towards the i-th point, a little off.
      const Vector3d in_camera = world_R_camera.transpose() * (points[i] + Vector3d(0.0, 0.0, 0.05 * wobble(i, 14)) - camera);
      rx[i] = static_cast<float>(in_camera.x() / in_camera.z());
      ry[i] = static_cast<float>(in_camera.y() / in_camera.z());
      dirs[i] = world_R_camera * Vector3d(rx[i], ry[i], 1.0);
    }
    fit::kernels::RayCost rp;
    rp.seg = ray_params.data();
    rp.list = all.data();
    rp.count = KernelScene::kSegs;
    rp.sqrt_weight = static_cast<float>(std::sqrt(32.0));
    rp.inv_sigma = static_cast<float>(1.0 / 0.05);
    const double ray_cost = kern->assign_rays(rp, rx.data(), ry.data(), n, nullptr, nullptr, score.data(), ray_s.data());
    double ref_ray_cost = 0, worst_score = 0;
    int hits = 0;
    for (int i = 0; i < n; ++i) {
      double best = 1e300;
      for (int s = 0; s < KernelScene::kSegs; ++s) {
        const Vector3d u0 = (scene.world_to_seg[s] * (camera - scene.centre[s])).cwiseQuotient(scene.axes[s]);
        const Vector3d e = (scene.world_to_seg[s] * dirs[i]).cwiseQuotient(scene.axes[s]);
        const double m = (u0 - (u0.dot(e) / e.squaredNorm()) * e).norm();
        best = std::min(best, scene.axes[s][1] * (m - 1.0));
      }
      worst_score = std::max(worst_score, std::abs(score[i] - best));
      hits += best <= 0 ? 1 : 0;
      if (best > 0) {
        const double u = best / 0.05;
        const double r = std::sqrt(32.0) * best / std::sqrt(1.0 + u * u);
        ref_ray_cost += r * r;
      }
    }
    INFO(hits << " of " << n << " rays hit");
    CHECK(hits > n / 10);
    CHECK(hits < n - n / 10);
    CHECK(worst_score < 5e-6);
    CHECK(ray_cost == Approx(ref_ray_cost).epsilon(1e-4));
  }
  CHECK(levels >= 1);
}

TEST_CASE("the neck's rotation prior is weaker than the other axial rotations': a turned head is followed further") {
  // The axial prior pulls the lumbar, neck, shoulder and hip rotations
  // (which the volume barely shows) towards 0. At 0.1 it held the linear
  // walk's truly turned head (+15 deg) at a -9 deg bias; with the neck's
  // own weight (0.01) the head's elliptic section holds more of the turn.
  const body::BodyShape shape = body::default_body_shape();
  body::Pose truth = fit_test::walking_pose();
  truth[body::kNeckRotation] = 0.35;  // 20 deg
  const auto voxels = fit_test::exact_volume(shape, truth, 0.025);
  const body::Pose start = truth;  // the fit starts at the truth: where does the prior leave the head?
  auto fitted_turn = [&](double neck_weight) {
    fit::FitConfig cfg;
    cfg.mode = fit::FitMode::kFull;
    cfg.mesh_iterations = 15;
    cfg.neck_axial_prior_weight = neck_weight;
    fit::PoseFitter fitter;
    REQUIRE(fitter.init(shape, cfg));
    body::Pose out;
    fit::FitReport report;
    REQUIRE(fitter.fit(voxels, start, out, report));
    return out[body::kNeckRotation];
  };
  const double with_default = fitted_turn(fit::FitConfig{}.neck_axial_prior_weight);
  const double with_axial = fitted_turn(-1.0);  // < 0: the other rotations' weight (0.1)
  INFO("neck rotation fitted " << with_default * 180 / 3.14159265 << " deg with the neck's weight, "
                               << with_axial * 180 / 3.14159265 << " deg with the axial one; truth 20 deg");
  CHECK(fit::FitConfig{}.neck_axial_prior_weight < fit::FitConfig{}.axial_prior_weight);
  CHECK(with_default > with_axial + 0.01);  // held nearer the truth by more than half a degree
}
