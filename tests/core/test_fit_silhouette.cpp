// The fit's silhouette-consistency term (core/src/fit_silhouette.cpp): its
// Jacobian against numeric differentiation, a wrong arm that the voxel term
// cannot tell from the truth (phantom volume of the visual hull) rejected by
// the combined objective, and the FitInput tracking path allocating nothing.
// Needs the studio (board/sim) for exact silhouettes of the paper rig:
// skipped in core-only builds (the ARM cross-build).
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>

#if __has_include("hullcap/sim/studio.hpp")
#include <cmath>
#include <vector>

#include "fit_test_volume.hpp"
#include "hullcap/core/carve.hpp"
#include "hullcap/core/fit.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "hullcap/sim/studio.hpp"

using namespace hullcap;
using Stage = fit::PoseFitter::Stage;

namespace {

// The paper rig's exact silhouettes of a pose and the carved boundary voxels.
struct Scene {
  Rig rig;
  sim::Studio studio;
  std::vector<Image<std::uint8_t>> masks;
  std::vector<ConstMaskView> views;
  std::vector<std::uint8_t> yuyv;
  Carver carver;
  VoxelSet voxels;
  std::uint32_t all = 0;

  bool init(double voxel_m, const body::BodyShape& shape = body::default_body_shape()) {
    auto r = hal::load_rig_file(hal::default_rig_path());
    if (!r) return false;
    rig = *r;
    sim::StudioOptions so;
    so.shadows = false;
    if (!studio.init(rig, shape, so)) return false;
    const int ncam = studio.camera_count();
    yuyv.resize(studio.frame_bytes(0));
    for (int c = 0; c < ncam; ++c) masks.emplace_back(studio.width(c), studio.height(c));
    for (auto& m : masks) views.push_back(const_view(m.view()));
    all = (1u << ncam) - 1;
    CarveConfig cc;
    cc.voxel_size_m = voxel_m;
    if (!carver.init(rig, cc)) return false;
    return static_cast<bool>(voxels.init(carver.recommended_capacity()));
  }
  bool show(const body::Pose& pose, int frame) {
    for (int c = 0; c < studio.camera_count(); ++c)
      studio.render(c, pose, frame, yuyv.data(), masks[c].view(), {});
    return static_cast<bool>(carver.carve(views, all, voxels));
  }
};


// The paper rig's exact silhouettes of `pose` at 5 cm voxels: the carved voxels.
std::vector<Eigen::Vector3f> shown_at_5cm(Scene& scene, const body::Pose& pose) {
  REQUIRE(scene.init(0.05));
  REQUIRE(scene.show(pose, 0));
  return {scene.voxels.centers().begin(), scene.voxels.centers().end()};
}

// A fitter or tracker with `cfg` (the default shape) on the scene's cameras.
template <class Fitter>
void init_fitter(const Scene& scene, const fit::FitConfig& cfg, Fitter& fitter) {
  REQUIRE(fitter.init(body::default_body_shape(), cfg));
  REQUIRE(fitter.set_cameras(scene.rig.cameras));
}

// The scene at `voxel_m` and a fitter with the default configuration on it.
bool init_scene_and_fitter(double voxel_m, const body::BodyShape& shape, Scene& scene, fit::PoseFitter& fitter) {
  return scene.init(voxel_m, shape) && fitter.init(shape, fit::FitConfig{}) && fitter.set_cameras(scene.rig.cameras);
}

// Mean distance between the 15 segment origins of two poses (metres).
double mean_joint_error(const body::BodyShape& shape, const body::Pose& a, const body::Pose& b) {
  body::Skeleton sa, sb;
  body::forward_kinematics(shape, a, sa);
  body::forward_kinematics(shape, b, sb);
  double sum = 0;
  for (int s = 0; s < body::kSegments; ++s)
    sum += (sa.world_T_segment[s].translation() - sb.world_T_segment[s].translation()).norm();
  return sum / body::kSegments;
}

// Two fitters with configurations a and b on the paper rig's cameras.
void init_two_fitters(const body::BodyShape& shape, const Scene& scene, const fit::FitConfig& a, const fit::FitConfig& b,
                      fit::PoseFitter& fa, fit::PoseFitter& fb) {
  REQUIRE(fa.init(shape, a));
  REQUIRE(fb.init(shape, b));
  REQUIRE(fa.set_cameras(scene.rig.cameras));
  REQUIRE(fb.set_cameras(scene.rig.cameras));
}

// The model-inside-the-silhouettes term's tests: on at 16, in obe mode too
// (as by default) at every 4th vertex (obe's default: every 16th), 5 cm voxels.
fit::FitConfig model_term_config() {
  fit::FitConfig cfg;
  cfg.voxel_size_m = 0.05;
  cfg.silhouette_model_weight = 16;
  cfg.silhouette_model_full_mode_only = false;
  cfg.silhouette_model_obe_vertex_stride = cfg.silhouette_model_vertex_stride;  // every 4th vertex in both modes
  return cfg;
}

// The term's rows: one per silhouette_model_vertex_stride-th mesh vertex.
int model_term_rows(const fit::FitConfig& cfg) {
  body::BodyMesh mesh;
  body::build_mesh(body::default_body_shape(), mesh);
  return (mesh.vertex_count + cfg.silhouette_model_vertex_stride - 1) / cfg.silhouette_model_vertex_stride;
}

}  // namespace

TEST_CASE("silhouette term Jacobian matches numeric differentiation") {
  Scene scene;
  const body::Pose truth = fit_test::walking_pose();
  const std::vector<Eigen::Vector3f> voxels = shown_at_5cm(scene, truth);
  fit::FitConfig cfg;
  cfg.voxel_size_m = 0.05;
  cfg.silhouette_model_weight = 0;  // the rays' rows alone
  fit::PoseFitter fitter;
  init_fitter(scene, cfg, fitter);
  const int rays = fitter.set_silhouettes(scene.views, scene.all);
  REQUIRE(rays > 300);
  // A pose away from the truth so that many rays miss: arms and legs moved.
  body::Pose q = truth;
  for (int k = 3; k < body::kDofs; ++k) q[k] += 0.15 * std::sin(2.1 * k);
  q[body::kRootX] += 0.04;
  body::clamp_to_bounds(q);
  Eigen::VectorXd r;
  Eigen::MatrixXd j;
  const int n = fitter.residuals_and_jacobian(Stage::kObe, voxels, q, r, j);
  REQUIRE(n == static_cast<int>(voxels.size()) + rays);  // voxel rows, then one row per ray
  const Eigen::VectorXd ray_rows = r.tail(rays);
  int missing = 0;
  for (int i = 0; i < rays; ++i) missing += ray_rows[i] > 0 ? 1 : 0;
  INFO(missing << " of " << rays << " rays miss the model");
  CHECK(missing > 20);
  for (int k = 0; k < body::kDofs; ++k) {
    const double h = 1e-6;
    body::Pose qp = q, qm = q;
    qp[k] += h;
    qm[k] -= h;
    Eigen::VectorXd rp, rm;
    fitter.residuals_at(Stage::kObe, voxels, q, qp, rp);
    fitter.residuals_at(Stage::kObe, voxels, q, qm, rm);
    const Eigen::VectorXd num = (rp.tail(rays) - rm.tail(rays)) / (2 * h);
    const Eigen::VectorXd ana = j.col(k).tail(rays);
    INFO("DOF " << body::kDofTable[k].name);
    const double scale = std::max(1e-9, num.norm());
    CHECK((ana - num).norm() / scale < 1e-4);
  }
}

TEST_CASE("the model-inside-the-silhouettes term's Jacobian matches numeric differentiation") {
  Scene scene;
  const body::Pose truth = fit_test::walking_pose();
  const std::vector<Eigen::Vector3f> voxels = shown_at_5cm(scene, truth);
  const fit::FitConfig cfg = model_term_config();
  fit::PoseFitter fitter;
  init_fitter(scene, cfg, fitter);
  const int rays = fitter.set_silhouettes(scene.views, scene.all);
  REQUIRE(rays > 300);
  // Arms and legs moved out of the silhouettes.
  body::Pose q = truth;
  for (int k = 3; k < body::kDofs; ++k) q[k] += 0.25 * std::sin(2.1 * k);
  q[body::kRootX] += 0.04;
  body::clamp_to_bounds(q);
  Eigen::VectorXd r;
  Eigen::MatrixXd j;
  const int n = fitter.residuals_and_jacobian(Stage::kObe, voxels, q, r, j);
  const int rows = model_term_rows(cfg);
  REQUIRE(n == static_cast<int>(voxels.size()) + rays + rows);
  int outside = 0;
  for (int i = 0; i < rows; ++i) outside += r.tail(rows)[i] > 0 ? 1 : 0;
  INFO(outside << " of " << rows << " vertices outside two silhouettes or more");
  CHECK(outside > 20);
  // The truth projects inside every silhouette (exact masks).
  Eigen::VectorXd at_truth;
  fitter.residuals_at(Stage::kObe, voxels, truth, truth, at_truth);
  // The truth projects inside the exact silhouettes but for a few vertices
  // at thin edges (a hand's rim between the 2-px grid's samples).
  INFO("at the truth: sum of squares " << at_truth.tail(rows).squaredNorm() << ", largest "
                                       << at_truth.tail(rows).maxCoeff() << "; moved: " << r.tail(rows).squaredNorm()
                                       << ", " << r.tail(rows).maxCoeff());
  CHECK(at_truth.tail(rows).squaredNorm() < 0.02 * r.tail(rows).squaredNorm());  // 0.8 % measured
  for (int k = 0; k < body::kDofs; ++k) {
    const double h = 1e-6;
    body::Pose qp = q, qm = q;
    qp[k] += h;
    qm[k] -= h;
    Eigen::VectorXd rp, rm;
    fitter.residuals_at(Stage::kObe, voxels, q, qp, rp);
    fitter.residuals_at(Stage::kObe, voxels, q, qm, rm);
    const Eigen::VectorXd num = (rp.tail(rows) - rm.tail(rows)) / (2 * h);
    const Eigen::VectorXd ana = j.col(k).tail(rows);
    INFO("DOF " << body::kDofTable[k].name);
    const double scale = std::max(1e-9, num.norm());
    CHECK((ana - num).norm() / scale < 1e-3);
  }
}

TEST_CASE("with the model-inside term on in obe mode it tests every 16th vertex, full mode every 4th") {
  // Its time in obe mode: every 4th vertex cost 2.3-2.4 ms per frame
  // against the 2 ms budget (docs/fitting.md, twelfth session).
  Scene scene;
  const body::Pose truth = fit_test::walking_pose();
  const std::vector<Eigen::Vector3f> voxels = shown_at_5cm(scene, truth);
  body::BodyMesh mesh;
  body::build_mesh(body::default_body_shape(), mesh);
  for (fit::FitMode mode : {fit::FitMode::kObe, fit::FitMode::kFull}) {
    fit::FitConfig cfg;
    cfg.mode = mode;
    cfg.silhouette_model_full_mode_only = false;
    fit::PoseFitter fitter;
    init_fitter(scene, cfg, fitter);
    const int rays = fitter.set_silhouettes(scene.views, scene.all);
    REQUIRE(rays > 300);
    Eigen::VectorXd r;
    Eigen::MatrixXd j;
    const int n = fitter.residuals_and_jacobian(Stage::kObe, voxels, truth, r, j);
    const int stride = mode == fit::FitMode::kObe ? 16 : 4;
    INFO((mode == fit::FitMode::kObe ? "obe" : "full") << ": " << n << " rows");
    CHECK(n == static_cast<int>(voxels.size()) + rays + (mesh.vertex_count + stride - 1) / stride);
  }
}

TEST_CASE("an arm-only fit with the model-inside term on reports the D of the whole body (frozen segments' share kept)") {
  // The arm re-seed fits 4 DOFs: the frozen segments' vertices do not move,
  // so their share of the term is summed once (PartialFit) and only the
  // arm's vertices are tested per pose. Its D must be what a whole-body
  // evaluation gives at the pose it returns.
  Scene scene;
  const body::Pose truth = fit_test::walking_pose();
  const std::vector<Eigen::Vector3f> voxels = shown_at_5cm(scene, truth);
  fit::FitConfig cfg = model_term_config();
  cfg.mode = fit::FitMode::kFull;  // the mesh stage's tables too
  fit::PoseFitter fitter;
  init_fitter(scene, cfg, fitter);
  REQUIRE(fitter.set_silhouettes(scene.views, scene.all) > 300);
  // The legs and the trunk off (a share of the term the arm cannot change),
  // the left arm raised forward out of the silhouettes.
  body::Pose q = truth;
  q[body::kHipLFlexion] += 0.5;
  q[body::kHipRAbduction] += 0.3;
  q[body::kLumbarLateralBending] += 0.2;
  q[body::kShoulderLFlexion] = 1.5;
  std::array<bool, body::kDofs> arm{};
  for (int k : {body::kShoulderLFlexion, body::kShoulderLAbduction, body::kShoulderLRotation, body::kElbowLFlexion})
    arm[k] = true;
  for (Stage stage : {Stage::kObe, Stage::kMesh}) {
    body::Pose p = q;
    const double before = fitter.cost(stage, voxels, p);
    const int it = fitter.fit_stage(stage, voxels, p, 8, &arm);
    const double reported = fitter.last_stage_cost(), evaluated = fitter.cost(stage, voxels, p);
    // The frozen DOFs stayed where they were.
    for (int k = 0; k < body::kDofs; ++k)
      if (!arm[k]) CHECK(p[k] == q[k]);
    // The term at the frozen legs and trunk is part of D.
    fit::FitConfig no_term = cfg;
    no_term.silhouette_model_weight = 0;
    fit::PoseFitter without;
    init_fitter(scene, no_term, without);
    REQUIRE(without.set_silhouettes(scene.views, scene.all) > 300);
    const double term = evaluated - without.cost(stage, voxels, p);
    INFO("stage " << (stage == Stage::kObe ? "obe" : "mesh") << ": " << it << " iterations, D " << before << " -> "
                  << reported << " reported, " << evaluated << " evaluated, the term " << term);
    CHECK(it > 0);
    CHECK(reported < before);
    CHECK(term > 0.1);
    // Summation order and the mesh stage's single-precision distances aside
    // (its partial fits differ by ~1e-8 of D without the term too), the same.
    body::Pose p_without = q;
    (void)without.fit_stage(stage, voxels, p_without, 8, &arm);
    const double gap_without = std::abs(without.last_stage_cost() - without.cost(stage, voxels, p_without));
    INFO("reported - evaluated: " << reported - evaluated << " with the term, " << gap_without << " without");
    CHECK(std::abs(reported - evaluated) < 1e-7 * evaluated);
  }
}

TEST_CASE("poses the voxel term prefers to the truth (phantom volumes) are rejected by the silhouette term") {
  // The gymnastic sequence (exact masks, 40 mm, obe): tracked on voxels
  // alone, the fit reaches poses 60-80 mm wrong (arms raised, trunk bent)
  // whose D is no higher than D at the truth: the hull's phantom volumes
  // make the voxel term prefer them. The silhouette term must rank the truth
  // first on those frames, and tracking with it must stay closer.
  auto motion = sim::load_benchmark_sequence("gymnastic", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  const int frames = std::min<int>(36, static_cast<int>(motion->poses.size()));
  Scene scene;
  REQUIRE(scene.init(0.04, motion->shape));
  std::vector<std::vector<Eigen::Vector3f>> volumes;
  std::vector<std::vector<Image<std::uint8_t>>> masks(frames);
  for (int f = 0; f < frames; ++f) {
    REQUIRE(scene.show(motion->poses[f], f));
    volumes.emplace_back(scene.voxels.centers().begin(), scene.voxels.centers().end());
    for (const auto& m : scene.masks) masks[f].push_back(m);
  }
  double mean_error[2] = {0, 0};
  int fooled = 0, rejected = 0;
  double worst_margin = 1e9;
  for (int with_masks = 0; with_masks < 2; ++with_masks) {
    fit::PostureTracker tracker;
    REQUIRE(tracker.init(motion->shape, fit::FitConfig{}));
    REQUIRE(tracker.set_cameras(scene.rig.cameras));
    int counted = 0;
    for (int f = 0; f < frames; ++f) {
      std::vector<ConstMaskView> views;
      for (const auto& m : masks[f]) views.push_back(m.view());
      fit::FitInput in;
      in.voxels = volumes[f];
      if (with_masks) in.masks = views;
      body::Pose out;
      fit::FitReport report;
      REQUIRE(tracker.track(in, out, report));
      const double error = fit_test::posture_error(motion->shape, motion->poses[f], out);
      if (f >= frames / 2) {
        mean_error[with_masks] += error;
        ++counted;
      }
      if (with_masks) continue;
      // Voxels only: is this wrong pose preferred to the truth?
      fit::PoseFitter& fitter = tracker.fitter();
      const double voxel_fit = fitter.cost(Stage::kObe, volumes[f], out);
      const double voxel_truth = fitter.cost(Stage::kObe, volumes[f], motion->poses[f]);
      if (error < 0.04 || voxel_fit > voxel_truth * 1.02) continue;
      ++fooled;
      fitter.set_silhouettes(views, scene.all);
      const double combined_fit = fitter.cost(Stage::kObe, volumes[f], out);
      const double combined_truth = fitter.cost(Stage::kObe, volumes[f], motion->poses[f]);
      fitter.clear_silhouettes();
      worst_margin = std::min(worst_margin, combined_fit / combined_truth);
      rejected += combined_fit > combined_truth * 1.05 ? 1 : 0;
    }
    mean_error[with_masks] /= counted;
  }
  INFO(fooled << " frames where a pose >= 40 mm wrong had D <= 1.02 D(truth); " << rejected
              << " rejected by the combined objective (worst ratio " << worst_margin << "); second half mean error "
              << mean_error[0] * 1000 << " mm on voxels only, " << mean_error[1] * 1000 << " mm with silhouettes");
  CHECK(fooled >= 2);
  CHECK(rejected == fooled);
  CHECK(mean_error[1] < 0.6 * mean_error[0]);
}

TEST_CASE("tracking with silhouettes allocates nothing per frame and follows the walk") {
  Scene scene;
  REQUIRE(scene.init(0.045));
  fit::FitConfig cfg;
  // Both modes: the full mode's mesh stage marches the mesh-tight rays.
  cfg.mode = GENERATE(fit::FitMode::kObe, fit::FitMode::kFull);
  // And with the model-inside-the-silhouettes term (its distance maps).
  cfg.silhouette_model_weight = GENERATE(0.0, 128.0);
  INFO("mode " << (cfg.mode == fit::FitMode::kFull ? "full" : "obe") << ", silhouette_model_weight "
               << cfg.silhouette_model_weight);
  fit::PostureTracker tracker;
  init_fitter(scene, cfg, tracker);
  const int frames = 6;
  std::vector<std::vector<Eigen::Vector3f>> volumes;
  std::vector<std::vector<Image<std::uint8_t>>> masks(frames);
  for (int i = 0; i < frames; ++i) {
    REQUIRE(scene.show(fit_test::walk_frame(i), i));
    volumes.emplace_back(scene.voxels.centers().begin(), scene.voxels.centers().end());
    for (const auto& m : scene.masks) masks[i].push_back(m);
  }
  std::vector<std::vector<ConstMaskView>> views(frames);
  for (int i = 0; i < frames; ++i)
    for (const auto& m : masks[i]) views[i].push_back(m.view());
  body::Pose out;
  fit::FitReport report;
  fit::FitInput first{volumes[0], views[0], scene.all};
  REQUIRE(tracker.track(first, out, report));
  CHECK(report.initialized);
  CHECK(report.silhouette_rays > 300);
  std::vector<body::Pose> outs(frames);
  int failures = 0, reinits = 0, rays = 0;
  alloc::Scope scope;
  for (int i = 1; i < frames; ++i) {
    fit::FitInput in{volumes[i], views[i], scene.all & ~(i == 3 ? 2u : 0u)};  // camera 1 missing on frame 3
    failures += tracker.track(in, outs[i], report) ? 0 : 1;
    reinits += report.initialized ? 1 : 0;
    rays = std::min(rays == 0 ? 1 << 30 : rays, report.silhouette_rays);
  }
  const auto allocations = scope.count();
  CHECK(failures == 0);
  CHECK(reinits == 0);
  CHECK(rays > 200);
  double worst = 0;
  for (int i = 1; i < frames; ++i)
    worst = std::max(worst, fit_test::posture_error(body::default_body_shape(), fit_test::walk_frame(i), outs[i]));
  INFO("worst posture error " << worst * 1000 << " mm");
  CHECK(worst < 0.03);
  CHECK(alloc::hooks_installed());
  CHECK(allocations == 0);
}

TEST_CASE("a fit from the true pose keeps the pelvis tilt / lumbar flexion split (the trunk's ray ellipsoid)") {
  // Linear walk, exact masks, 40 mm, obe: one frame's fit started at the
  // truth. The silhouettes cannot see the split (tilt the pelvis, counter-
  // flex trunk and thighs): with the trunk's bare OBE as its ray ellipsoid
  // the true pose's rays at the chest and shoulders miss it and push the
  // fit by lumbar +3.2, pelvis tilt -2.0, hip flexion -1.7 deg on average
  // (tracking accumulates that to 4-8 deg); the default trunk factor (1.12)
  // removes it (docs/fitting.md, "Angle errors, fourth session").
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  Scene scene;
  fit::PoseFitter fitter;
  REQUIRE(init_scene_and_fitter(0.04, motion->shape, scene, fitter));
  constexpr double kToDeg = 180.0 / 3.14159265358979323846;
  double tilt = 0, lumbar = 0, hips = 0;
  int frames = 0;
  for (int f = 0; f < static_cast<int>(motion->poses.size()); f += 7, ++frames) {
    const body::Pose& truth = motion->poses[f];
    REQUIRE(scene.show(truth, f));
    REQUIRE(fitter.set_silhouettes(scene.views, scene.all) > 300);
    body::Pose out;
    fit::FitReport report;
    REQUIRE(fitter.fit(scene.voxels.centers(), truth, out, report));
    tilt += (out[body::kPelvisTilt] - truth[body::kPelvisTilt]) * kToDeg;
    lumbar += (out[body::kLumbarFlexion] - truth[body::kLumbarFlexion]) * kToDeg;
    hips += 0.5 * (out[body::kHipLFlexion] - truth[body::kHipLFlexion] + out[body::kHipRFlexion] -
                   truth[body::kHipRFlexion]) * kToDeg;
  }
  REQUIRE(frames >= 5);
  tilt /= frames;
  lumbar /= frames;
  hips /= frames;
  INFO("mean fit - truth over " << frames << " frames: pelvis tilt " << tilt << ", lumbar flexion " << lumbar
                                << ", hip flexion " << hips << " deg");
  CHECK(std::abs(tilt) < 1.0);
  CHECK(std::abs(lumbar) < 1.5);
  CHECK(std::abs(hips) < 1.0);
  CHECK(fit::default_silhouette_segment_scale()[body::kPelvis] == 1.0);  // only the trunk's is scaled
}

TEST_CASE("the loss test flags a limb outside the silhouettes that the voxels still cover") {
  // A wrong limb that stays inside the visual hull (the cartwheel's crouch,
  // where the tracker drifted 50-150 mm off with 1.3-2.7 % of the rays
  // missing and the truth's ~0 %) passes the voxel residual and coverage
  // tests; only the silhouette rays show it. Good fits miss at most 0.3 %
  // of the rays on the paper sequences, so the default threshold is 1.5 %
  // (3 % until the fourth session let those drifts through: docs/fitting.md).
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  Scene scene;
  fit::PoseFitter fitter;
  REQUIRE(init_scene_and_fitter(0.035, motion->shape, scene, fitter));
  const body::Pose& truth = motion->poses[10];
  REQUIRE(scene.show(truth, 10));
  REQUIRE(fitter.set_silhouettes(scene.views, scene.all) > 300);
  fit::FitReport at_truth;
  fitter.evaluate(Stage::kObe, scene.voxels.centers(), truth, at_truth);
  body::Pose wrong = truth;
  wrong[body::kShoulderRAbduction] += 0.25;  // the right arm lifted sideways
  wrong[body::kElbowRFlexion] += 0.3;
  fit::FitReport at_wrong;
  fitter.evaluate(Stage::kObe, scene.voxels.centers(), wrong, at_wrong);
  INFO("rays missed: truth " << at_truth.silhouette_missed * 100 << " %, wrong arm "
                             << at_wrong.silhouette_missed * 100 << " %; rms " << at_wrong.rms_m * 1000
                             << " mm, coverage " << at_wrong.coverage * 100 << " %");
  CHECK_FALSE(at_truth.lost);
  CHECK(at_wrong.lost);
  // The voxel tests alone would pass it: it is the rays that catch it.
  CHECK(at_wrong.rms_m <= fitter.config().loss_rms_m);
  CHECK(at_wrong.coverage >= fitter.config().loss_min_coverage);
}

TEST_CASE("per-segment ray ellipsoid factors outside 0.5 .. 2 are refused") {
  fit::FitConfig cfg;
  cfg.silhouette_segment_scale[body::kTrunk] = 2.5;
  fit::PoseFitter fitter;
  const auto st = fitter.init(body::default_body_shape(), cfg);
  REQUIRE_FALSE(st);
  CHECK(st.error().text().find("silhouette_segment_scale") != std::string::npos);
}

TEST_CASE("mesh-tight ray Jacobian matches numeric differentiation") {
  // FitConfig::silhouette_mesh_rays, mesh stage: a ray's score is the minimum
  // of the segment's distance table along it; by the envelope theorem its
  // derivative is the table's gradient at the minimising point moved with the
  // segment (the voxel rows' form), which central differences must confirm.
  Scene scene;
  const body::Pose truth = fit_test::walking_pose();
  const std::vector<Eigen::Vector3f> voxels = shown_at_5cm(scene, truth);
  fit::FitConfig cfg;
  cfg.voxel_size_m = 0.05;
  cfg.mode = fit::FitMode::kFull;
  cfg.silhouette_mesh_rays = true;
  cfg.silhouette_model_weight = 0;  // the rays' rows alone
  fit::PoseFitter fitter;
  init_fitter(scene, cfg, fitter);
  const int rays = fitter.set_silhouettes(scene.views, scene.all);
  REQUIRE(rays > 300);
  body::Pose q = truth;
  for (int k = 3; k < body::kDofs; ++k) q[k] += 0.15 * std::sin(2.1 * k);
  q[body::kRootX] += 0.04;
  body::clamp_to_bounds(q);
  Eigen::VectorXd r;
  Eigen::MatrixXd j;
  const int n = fitter.residuals_and_jacobian(Stage::kMesh, voxels, q, r, j);
  REQUIRE(n == static_cast<int>(voxels.size()) + rays);
  const Eigen::VectorXd ray_rows = r.tail(rays);
  int missing = 0;
  for (int i = 0; i < rays; ++i) missing += ray_rows[i] > 0 ? 1 : 0;
  INFO(missing << " of " << rays << " rays miss the meshes");
  CHECK(missing > 20);
  for (int k = 0; k < body::kDofs; ++k) {
    const double h = 1e-5;  // the minimum is found to ~1e-8 m along the ray: its value to ~1e-9
    body::Pose qp = q, qm = q;
    qp[k] += h;
    qm[k] -= h;
    Eigen::VectorXd rp, rm;
    fitter.residuals_at(Stage::kMesh, voxels, q, qp, rp);
    fitter.residuals_at(Stage::kMesh, voxels, q, qm, rm);
    const Eigen::VectorXd num = (rp.tail(rays) - rm.tail(rays)) / (2 * h);
    const Eigen::VectorXd ana = j.col(k).tail(rays);
    const double scale = std::max(1e-9, num.norm());
    INFO("DOF " << body::kDofTable[k].name << ": |numeric| " << num.norm() << ", |analytic - numeric| "
                << (ana - num).norm());
    CHECK((ana - num).norm() / scale < 2e-2);
  }
}

TEST_CASE("mesh-tight rays miss less at the true pose and a fit from the truth stays nearer it") {
  // Linear walk, exact masks, 35 mm, full mode, every 5th frame. The ray
  // ellipsoids are not the mesh (loose on the limbs, tight on the trunk's
  // boxy corners), so at the true pose ~150 rays a frame miss them by ~5 mm
  // and a fit started there moves every joint by ~6.4 mm on average to cover
  // them; against the meshes ~50 rays miss by ~1 mm (the masks' pixel
  // edges), and the same fit with FitConfig::silhouette_mesh_rays (weight 64)
  // moves the joints by ~4.4 mm (docs/fitting.md, "Mesh-tight silhouette rays").
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  Scene scene;
  REQUIRE(scene.init(0.035, motion->shape));
  fit::FitConfig ellipsoid_cfg;
  ellipsoid_cfg.mode = fit::FitMode::kFull;
  ellipsoid_cfg.silhouette_mesh_rays = false;
  fit::FitConfig mesh_cfg = ellipsoid_cfg;
  mesh_cfg.silhouette_mesh_rays = true;
  mesh_cfg.silhouette_mesh_weight = 64;
  CHECK(fit::FitConfig{}.silhouette_mesh_rays);  // the default (docs/fitting.md: scatter and wide check)
  CHECK(fit::FitConfig{}.silhouette_mesh_weight == 64);
  fit::PoseFitter ellipsoid_fitter, mesh_fitter;
  init_two_fitters(motion->shape, scene, ellipsoid_cfg, mesh_cfg, ellipsoid_fitter, mesh_fitter);
  const auto joint_error = [&](const body::Pose& a, const body::Pose& b) { return mean_joint_error(motion->shape, a, b); };
  double missed_ellipsoid = 0, missed_mesh = 0, error_ellipsoid = 0, error_mesh = 0;
  int frames = 0;
  for (int f = 0; f < static_cast<int>(motion->poses.size()); f += 5, ++frames) {
    const body::Pose& truth = motion->poses[f];
    REQUIRE(scene.show(truth, f));
    const std::vector<Eigen::Vector3f> voxels(scene.voxels.centers().begin(), scene.voxels.centers().end());
    const int rays = ellipsoid_fitter.set_silhouettes(scene.views, scene.all);
    REQUIRE(rays > 300);
    REQUIRE(mesh_fitter.set_silhouettes(scene.views, scene.all) == rays);
    Eigen::VectorXd re, rm;
    ellipsoid_fitter.residuals_at(Stage::kMesh, voxels, truth, truth, re);
    mesh_fitter.residuals_at(Stage::kMesh, voxels, truth, truth, rm);
    for (int i = 0; i < rays; ++i) {
      missed_ellipsoid += re.tail(rays)[i] > 0 ? 1 : 0;
      missed_mesh += rm.tail(rays)[i] > 0 ? 1 : 0;
    }
    body::Pose out;
    fit::FitReport report;
    REQUIRE(ellipsoid_fitter.fit(voxels, truth, out, report));
    error_ellipsoid += joint_error(out, truth);
    REQUIRE(mesh_fitter.fit(voxels, truth, out, report));
    error_mesh += joint_error(out, truth);
  }
  REQUIRE(frames >= 8);
  INFO("per frame: rays missing at the truth: ellipsoids " << missed_ellipsoid / frames << ", meshes "
                                                          << missed_mesh / frames << "; fit from the truth, mean joint error: "
                                                          << 1000 * error_ellipsoid / frames << " mm (ellipsoid rays), "
                                                          << 1000 * error_mesh / frames << " mm (mesh rays)");
  CHECK(missed_mesh < 0.5 * missed_ellipsoid);
  CHECK(error_mesh < 0.85 * error_ellipsoid);
  CHECK(error_mesh / frames < 0.0052);
}

TEST_CASE("filled holes cast no rays: a ring of filled pixels round the body pulls the fit only when it casts rays") {
  // The silhouette's post-processing fills enclosed background holes up to
  // max_hole_area and marks them kFilledHole: on the circular walk two
  // thirds of the masks' false foreground are such holes in real gaps
  // (between an arm and the trunk, between the legs), and their rays pulled
  // the limbs into the gaps (docs/fitting.md, "Filled holes cast no rays").
  // Here every exact mask gets a 2-pixel ring of kFilledHole round the body
  // (the carving keeps the exact masks): with the default the fitter selects
  // the exact masks' rays, one for one, and a fit from the truth lands where
  // it lands on the exact masks (6.0 mm mean joint error); with rays in
  // filled holes the ring's rays pull the model outward (25 mm).
  auto motion = sim::load_benchmark_sequence("circular_walk", HULLCAP_SHARED_DIR);
  REQUIRE(motion);
  Scene scene;
  REQUIRE(scene.init(0.035, motion->shape));
  fit::FitConfig skip_cfg;
  skip_cfg.mode = fit::FitMode::kFull;
  // The model-inside-the-silhouettes term reads a filled hole as inside by
  // design, so the ring changes its map: off here, where the rays are tested.
  skip_cfg.silhouette_model_weight = 0;
  CHECK_FALSE(skip_cfg.silhouette_rays_in_filled_holes);  // the default
  fit::FitConfig ring_cfg = skip_cfg;
  ring_cfg.silhouette_rays_in_filled_holes = true;
  fit::PoseFitter skip_fitter, ring_fitter;
  init_two_fitters(motion->shape, scene, skip_cfg, ring_cfg, skip_fitter, ring_fitter);
  std::vector<Image<std::uint8_t>> ringed;
  std::vector<ConstMaskView> ringed_views;
  for (const auto& m : scene.masks) ringed.emplace_back(m.width(), m.height());
  for (auto& m : ringed) ringed_views.push_back(const_view(m.view()));
  const auto joint_error = [&](const body::Pose& a, const body::Pose& b) { return mean_joint_error(motion->shape, a, b); };
  double exact_error = 0, skip_error = 0, ring_error = 0;
  int frames = 0;
  for (int f = 0; f < static_cast<int>(motion->poses.size()); f += 10, ++frames) {
    const body::Pose& truth = motion->poses[f];
    REQUIRE(scene.show(truth, f));
    int ring_pixels = 0;
    for (std::size_t c = 0; c < scene.masks.size(); ++c) {
      const auto& exact = scene.masks[c];
      auto& out = ringed[c];
      for (int y = 0; y < exact.height(); ++y)
        for (int x = 0; x < exact.width(); ++x) {
          bool near = false;
          for (int dy = -2; dy <= 2 && !near; ++dy)
            for (int dx = -2; dx <= 2 && !near; ++dx) {
              const int u = x + dx, v = y + dy;
              near = u >= 0 && v >= 0 && u < exact.width() && v < exact.height() && exact.at(u, v) != 0;
            }
          out.at(x, y) = exact.at(x, y) ? kForeground : (near ? kFilledHole : kBackground);
          ring_pixels += out.at(x, y) == kFilledHole;
        }
    }
    REQUIRE(ring_pixels > 1000);
    const std::vector<Eigen::Vector3f> voxels(scene.voxels.centers().begin(), scene.voxels.centers().end());
    body::Pose out;
    fit::FitReport report;
    const int exact_rays = skip_fitter.set_silhouettes(scene.views, scene.all);
    REQUIRE(exact_rays > 300);
    REQUIRE(skip_fitter.fit(voxels, truth, out, report));
    exact_error += joint_error(out, truth);
    CHECK(skip_fitter.set_silhouettes(ringed_views, scene.all) == exact_rays);
    REQUIRE(skip_fitter.fit(voxels, truth, out, report));
    skip_error += joint_error(out, truth);
    CHECK(ring_fitter.set_silhouettes(ringed_views, scene.all) > exact_rays);
    REQUIRE(ring_fitter.fit(voxels, truth, out, report));
    ring_error += joint_error(out, truth);
  }
  REQUIRE(frames >= 8);
  INFO("fit from the truth, mean joint error: exact masks " << 1000 * exact_error / frames << " mm, ring skipped "
                                                             << 1000 * skip_error / frames << " mm, ring with rays "
                                                             << 1000 * ring_error / frames << " mm");
  // The same rays; the fitter's state carried from fit to fit (its cost
  // history) moves the result by a few micrometres.
  CHECK(std::abs(skip_error - exact_error) < 0.01 * exact_error);
  CHECK(ring_error > 2 * skip_error);
}

TEST_CASE("doubtful background costs the model-inside-the-silhouettes term nothing, and casts no ray") {
  // The background model marks the pixels its shadow rule made background
  // kDoubtful: a skin-coloured forearm against the floor reads as a shadow
  // of the floor (docs/fitting.md, "Doubtful background"). Here the legs
  // are cut out of two cameras' exact masks: as background, the true legs
  // project outside two silhouettes and the term costs them; as doubtful
  // background, the term is what it is on the exact masks, to the bit, and
  // no ray is cast through the doubtful pixels.
  Scene scene;
  const body::Pose truth = fit_test::walking_pose();
  const std::vector<Eigen::Vector3f> voxels = shown_at_5cm(scene, truth);
  const fit::FitConfig cfg = model_term_config();
  fit::PoseFitter fitter;
  init_fitter(scene, cfg, fitter);
  const int rows = model_term_rows(cfg);
  const auto model_term_at_truth = [&](const std::vector<ConstMaskView>& views, int& rays) {
    rays = fitter.set_silhouettes(views, scene.all);
    Eigen::VectorXd r;
    fitter.residuals_at(Stage::kObe, voxels, truth, truth, r);
    return Eigen::VectorXd(r.tail(rows));
  };
  int exact_rays = 0, cut_rays = 0, doubtful_rays = 0;
  const Eigen::VectorXd exact = model_term_at_truth(scene.views, exact_rays);
  // The lower 40 % of the person's rows in cameras 0 and 1.
  const auto cut = [&](std::uint8_t value) {
    std::vector<Image<std::uint8_t>> out;
    int changed = 0;
    for (std::size_t c = 0; c < scene.masks.size(); ++c) {
      const auto& m = scene.masks[c];
      out.emplace_back(m.width(), m.height());
      int y0 = m.height(), y1 = -1;
      for (int y = 0; y < m.height(); ++y)
        for (int x = 0; x < m.width(); ++x) {
          out.back().at(x, y) = m.at(x, y);
          if (m.at(x, y)) y0 = std::min(y0, y), y1 = std::max(y1, y);
        }
      if (c > 1) continue;
      const int from = y1 - (y1 - y0) * 2 / 5;
      for (int y = from; y <= y1; ++y)
        for (int x = 0; x < m.width(); ++x)
          if (m.at(x, y)) out.back().at(x, y) = value, ++changed;
    }
    REQUIRE(changed > 500);
    return out;
  };
  const auto as_background = cut(kBackground);
  const auto as_doubtful = cut(kDoubtful);
  std::vector<ConstMaskView> background_views, doubtful_views;
  for (const auto& m : as_background) background_views.push_back(m.view());
  for (const auto& m : as_doubtful) doubtful_views.push_back(m.view());
  const Eigen::VectorXd cut_term = model_term_at_truth(background_views, cut_rays);
  const Eigen::VectorXd doubtful_term = model_term_at_truth(doubtful_views, doubtful_rays);
  INFO("model term at the truth, sum of squares: exact " << exact.squaredNorm() << ", legs cut as background "
                                                          << cut_term.squaredNorm() << ", as doubtful "
                                                          << doubtful_term.squaredNorm());
  CHECK(cut_term.squaredNorm() > 20 * exact.squaredNorm() + 1e-6);
  CHECK((doubtful_term - exact).cwiseAbs().maxCoeff() == 0.0);
  // Rays: the cut legs' pixels cast none either way.
  INFO("rays: exact " << exact_rays << ", cut " << cut_rays << ", doubtful " << doubtful_rays);
  CHECK(doubtful_rays == cut_rays);
  CHECK(cut_rays < exact_rays);
}

TEST_CASE("stray foreground outside the voxels' bounds costs the model-inside term nothing when the bounds are given") {
  // The background model's masks keep stray foreground across the image,
  // which the carving does not keep. Here it is drawn where a wrong pose's
  // raised arm projects, outside the projection of the voxels' bounds
  // (grown by the obe margin): given the bounds, the term at the wrong pose
  // is the exact masks' to the bit; without them the stray pixels take the
  // wrong arm's cost away (the hand above the head, outside the box).
  Scene scene;
  const body::Pose truth = fit_test::walking_pose();
  const std::vector<Eigen::Vector3f> voxels = shown_at_5cm(scene, truth);
  const fit::FitConfig cfg = model_term_config();
  fit::PoseFitter fitter;
  init_fitter(scene, cfg, fitter);
  body::Pose wrong = truth;
  wrong[body::kShoulderLFlexion] = 170 * body::kDeg;  // straight up, above the head
  wrong[body::kElbowLFlexion] = 0;
  Eigen::AlignedBox3f person;
  for (const Eigen::Vector3f& v : voxels) person.extend(v);
  person.min().array() -= float(cfg.silhouette_model_obe_person_margin_m);
  person.max().array() += float(cfg.silhouette_model_obe_person_margin_m);
  // The stray masks: the exact ones plus the wrong pose's pixels 8 px or
  // more outside the box's image rectangle (its corners').
  std::vector<Image<std::uint8_t>> stray;
  std::vector<ConstMaskView> stray_views;
  Image<std::uint8_t> wrong_mask;
  int stray_pixels = 0;
  for (int c = 0; c < scene.studio.camera_count(); ++c) {
    const Camera& cam = scene.rig.cameras[std::size_t(c)];
    Eigen::AlignedBox2d rect;
    for (int k = 0; k < 8; ++k) {
      Eigen::Vector2d px;
      REQUIRE(cam.project(person.corner(Eigen::AlignedBox3f::CornerType(k)).cast<double>(), px));
      rect.extend(px);
    }
    rect.min().array() -= 8.0;
    rect.max().array() += 8.0;
    const auto& m = scene.masks[std::size_t(c)];
    wrong_mask.reset(m.width(), m.height(), 0);
    scene.studio.render(c, wrong, 0, scene.yuyv.data(), wrong_mask.view(), {});
    stray.emplace_back(m.width(), m.height());
    for (int y = 0; y < m.height(); ++y)
      for (int x = 0; x < m.width(); ++x) {
        const bool add = wrong_mask.at(x, y) != 0 && !rect.contains(Eigen::Vector2d(x, y));
        stray.back().at(x, y) = add ? kForeground : m.at(x, y);
        stray_pixels += add;
      }
  }
  for (const auto& m : stray) stray_views.push_back(m.view());
  INFO("stray pixels: " << stray_pixels);
  REQUIRE(stray_pixels > 150);
  const int rows = model_term_rows(cfg);
  const auto term_at_wrong = [&](const std::vector<ConstMaskView>& views, const Eigen::AlignedBox3f* box) {
    fitter.set_silhouettes(views, scene.all, box);
    Eigen::VectorXd r;
    fitter.residuals_at(Stage::kObe, voxels, wrong, wrong, r);
    return Eigen::VectorXd(r.tail(rows));
  };
  const Eigen::VectorXd exact = term_at_wrong(scene.views, &person);
  const Eigen::VectorXd exact_whole = term_at_wrong(scene.views, nullptr);
  const Eigen::VectorXd stray_boxed = term_at_wrong(stray_views, &person);
  const Eigen::VectorXd stray_whole = term_at_wrong(stray_views, nullptr);
  INFO("model term at the wrong pose, sum of squares: exact " << exact.squaredNorm() << " (whole images "
                                                              << exact_whole.squaredNorm() << "), stray with the box "
                                                              << stray_boxed.squaredNorm() << ", without "
                                                              << stray_whole.squaredNorm());
  CHECK(exact.squaredNorm() > 1e-3);  // the raised arm is outside the silhouettes
  CHECK((exact_whole - exact).cwiseAbs().maxCoeff() == 0.0);
  CHECK((stray_boxed - exact).cwiseAbs().maxCoeff() == 0.0);
  CHECK(stray_whole.squaredNorm() < 0.75 * exact.squaredNorm());  // 0.15 against 0.26
}

#else
TEST_CASE("silhouette term tests need the studio") { SUCCEED("core-only build: skipped"); }
#endif
