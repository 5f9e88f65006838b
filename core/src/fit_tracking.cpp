// Posture recovery: automatic initialisation (PoseFitter::initialize) and
// frame-to-frame tracking (PostureTracker), built on the fitting stages of
// fit.cpp (fit_stages.hpp). See fit.hpp for the contract and
// docs/fitting.md for the design.

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <utility>

#include "fit_stages.hpp"
#include "fit_workspace.hpp"
#include "hullcap/core/fit.hpp"

namespace hullcap::fit {

using body::kDofs;
using body::kSegments;
using body::Pose;
using Stage = PoseFitter::Stage;
using namespace stages;

namespace {
constexpr double kPi = std::numbers::pi;
}  // namespace

// ------------------------------------------------- automatic initialisation
//
// One search, run either on one frame (initialize(), the eval's default) or
// a few LM iterations per frame (search_step() with a budget: the box). The
// search is a list of jobs, each a few LM runs from a start pose followed by
// one cost evaluation:
//   seeds   (budgeted, after a loss only): the last good pose, its heading
//           + pi, its legs swapped; accepted when one passes the loss test;
//   screen  every hypothesis (headings x leg configurations from a standing
//           pose, and the whole-body orientations of the volume's principal
//           axes, fronts turned round each): root and trunk first, then
//           everything, a short fit;
//   refine  the kKeep best standing and kKeepAxis best whole-body
//           hypotheses of the screen: the full init budget;
//   limbs   (one-frame search) arm restarts on the best standing and
//           crouched ones, arm and leg restarts on the two best
//           whole-body ones;
//   robust  the best of those: the tracking objective (robust, rays); in
//           the one-frame search also the lowest of each other family and
//           the restarted candidates' bodies from before their restarts,
//           the lowest on that objective wins;
// run once on the voxels alone and, with silhouettes, once more with the
// rays, and with the model-inside-the-silhouettes term on a third time with
// it too (one-frame search only); the lowest combined D of the passes wins.
// With an unlimited budget on one frame the calls and their order are
// exactly those of the one-frame search before the budget existed
// (bit-identical results), but for that third pass.

namespace {

// D per residual of a fit (voxels and rays): comparable across frames with
// different voxel and ray counts.
double cost_per_residual(const FitReport& r) { return r.cost / std::max(1, r.voxels_used + r.silhouette_rays); }

enum SearchPhase : std::uint8_t { kPhaseSeed, kPhaseScreen, kPhaseRefine, kPhaseLimbs, kPhaseRobust, kPhaseDone };
constexpr int kLegConfigs = 3;
constexpr double kLegSwing[kLegConfigs] = {0.0, 0.45, -0.45};
constexpr int kSeedStarts = 3;
constexpr int kAxisLimbConfigs = 2;
// Limb restarts (init_arm_restarts, init_limb_restarts_wide): one limb of a
// refined candidate set to a start, a short fit of that limb and then of
// everything, kept when D drops.
// The limbs of the restarts: arm l, arm r, leg l, leg r; a limb's DOFs
// (-1: none; an arm has kArmDofCount, the tracker's arm re-seed uses them).
constexpr int kLimbDofCount = 5;
constexpr int kArmDofCount = 4;
constexpr int kLimbDofs[4][kLimbDofCount] = {
    {body::kShoulderLFlexion, body::kShoulderLAbduction, body::kShoulderLRotation, body::kElbowLFlexion, -1},
    {body::kShoulderRFlexion, body::kShoulderRAbduction, body::kShoulderRRotation, body::kElbowRFlexion, -1},
    {body::kHipLFlexion, body::kHipLAbduction, body::kHipLRotation, body::kKneeLFlexion, body::kAnkleLDorsiflexion},
    {body::kHipRFlexion, body::kHipRAbduction, body::kHipRRotation, body::kKneeRFlexion, body::kAnkleRDorsiflexion}};
// A restart: the limb and its start (arms: shoulder flexion, abduction,
// rotation, elbow; legs: hip flexion, abduction, rotation, knee, ankle);
// `wide`: only with FitConfig::init_limb_restarts_wide.
struct LimbStart {
  int limb;
  double value[kLimbDofCount];
  bool wide;
};
constexpr LimbStart kLimbStarts[] = {
    // Each forearm across the trunk (a hand on the belly, arms folded:
    // cmu_88_09 at 2.1 s). First: after the raised arm was found, the
    // test's hanging arm folded into its own voxels at a lower search D
    // (12 -> 75 mm).
    {0, {0.6, -0.2, 1.3, 2.0, 0}, false}, {1, {0.6, -0.2, 1.3, 2.0, 0}, false},
    // Each arm raised forward, raised up, out to the side (elbow slightly bent).
    {0, {1.6, 0.1, 0, 0.8, 0}, false}, {0, {2.7, 0.1, 0, 0.8, 0}, false}, {0, {0.0, 1.5, 0, 0.8, 0}, false},
    {1, {1.6, 0.1, 0, 0.8, 0}, false}, {1, {2.7, 0.1, 0, 0.8, 0}, false}, {1, {0.0, 1.5, 0, 0.8, 0}, false},
    // Wide: hanging, reaching back, forward with the elbow bent.
    {0, {0.0, 0.25, 0, 0.0, 0}, true}, {0, {-0.8, 0.2, 0, 0.3, 0}, true}, {0, {1.6, 0.1, 0, 2.0, 0}, true},
    {1, {0.0, 0.25, 0, 0.0, 0}, true}, {1, {-0.8, 0.2, 0, 0.3, 0}, true}, {1, {1.6, 0.1, 0, 2.0, 0}, true},
    // Wide: each leg straight, forward, folded back, tucked, out to the side, back.
    {2, {0.0, 0.1, 0, 0.0, 0}, true}, {2, {1.6, 0.1, 0, 0.0, 0}, true}, {2, {0.0, 0.1, 0, 1.8, 0}, true},
    {2, {1.6, 0.1, 0, 1.9, 0}, true}, {2, {0.3, 0.8, 0, 0.3, 0}, true}, {2, {-0.4, 0.1, 0, 0.3, 0}, true},
    {3, {0.0, 0.1, 0, 0.0, 0}, true}, {3, {1.6, 0.1, 0, 0.0, 0}, true}, {3, {0.0, 0.1, 0, 1.8, 0}, true},
    {3, {1.6, 0.1, 0, 1.9, 0}, true}, {3, {0.3, 0.8, 0, 0.3, 0}, true}, {3, {-0.4, 0.1, 0, 0.3, 0}, true},
    // Wide: each leg folded to the chest and across the body, at the hip's
    // bounds (flexion, adduction and inward rotation near their limits: the
    // cartwheel's tuck, where the source leg goes past the model's range).
    {2, {2.6, -0.7, -1.0, 2.6, 0.3}, true}, {3, {2.6, -0.7, -1.0, 2.6, 0.3}, true}};
constexpr int kLimbRestarts = static_cast<int>(sizeof kLimbStarts / sizeof kLimbStarts[0]);
constexpr int kLimbRestartJobs = InitSearchState::kLimbCandidates * kLimbRestarts;
constexpr int kAxisCandidate = 2;  // limb_slot[2], [3]: the two best whole-body hypotheses (wide restarts only)
constexpr double kLimbRestartSkipRad = 0.5;  // the limb already near the start: the same basin
constexpr int kLimbRestartLimbIterations = 4;
constexpr int kLimbRestartAllIterations = 6;
constexpr int kArmPolishIterations = 12;  // a candidate a restart improved: refined again
// Sets q's limb to the restart's start; false (q untouched) when the limb is
// already within kLimbRestartSkipRad of it: the same basin.
bool apply_limb_start(const LimbStart& start, Pose& q) {
  const int* dofs = kLimbDofs[start.limb];
  double away = 0;
  for (int k = 0; k < kLimbDofCount; ++k)
    if (dofs[k] >= 0) away = std::max(away, std::abs(q[dofs[k]] - start.value[k]));
  if (away < kLimbRestartSkipRad) return false;
  for (int k = 0; k < kLimbDofCount; ++k)
    if (dofs[k] >= 0) q[dofs[k]] = start.value[k];
  return true;
}
// Kept lists, one per family of hypotheses: [lo, hi) slots.
constexpr int kStandingLo = 0, kStandingHi = InitSearchState::kKeep;
constexpr int kAxisLo = kStandingHi, kAxisHi = kAxisLo + InitSearchState::kKeepAxis;
constexpr int kCrouchLo = kAxisHi, kCrouchHi = kCrouchLo + InitSearchState::kKeepCrouch;
static_assert(kCrouchHi == InitSearchState::kKeepAll);

// A crouch: hips and knees folded, the pelvis and trunk leaning forward,
// ankles flexed, arms forward (heading and root set by the caller).
void set_crouch(Pose& q) {
  q[body::kPelvisTilt] = 0.35;
  q[body::kLumbarFlexion] = 0.6;
  q[body::kShoulderLFlexion] = q[body::kShoulderRFlexion] = 0.8;
  q[body::kElbowLFlexion] = q[body::kElbowRFlexion] = 0.5;
  q[body::kHipLFlexion] = q[body::kHipRFlexion] = 1.6;
  q[body::kHipLAbduction] = q[body::kHipRAbduction] = 0.15;
  q[body::kKneeLFlexion] = q[body::kKneeRFlexion] = 1.9;
  q[body::kAnkleLDorsiflexion] = q[body::kAnkleRDorsiflexion] = 0.5;
}

// Whether the limb of pose q reaches into the volume: an arm's elbow within
// kElbowInVolume of a voxel and its wrist within kWristInVolume. D alone
// does not see a limb outside the hull (no voxel is assigned to it): an arm
// restart raised into the air above the head passed (bend clip, 2.0 s:
// elbow 0.11-0.15 m, wrist 0.30-0.38 m from the nearest voxel; the raised
// arm found: 0.01-0.02 / 0.15-0.25 m after its short fit, the hand may be
// above the carved volume).
constexpr double kElbowInVolume = 0.12, kWristInVolume = 0.25;  // m
// A leg the same way: its knee and its ankle. (kLimbUpper / kLimbLower: the
// segments whose distal ends those joints are.)
constexpr int kLimbUpper[4] = {body::kUpperArmL, body::kUpperArmR, body::kThighL, body::kThighR};
constexpr int kLimbLower[4] = {body::kForearmL, body::kForearmR, body::kShinL, body::kShinR};
bool limb_in_volume(const body::BodyShape& shape, const Pose& q, int limb, std::span<const Eigen::Vector3f> voxels) {
  body::Skeleton sk;
  body::forward_kinematics(shape, q, sk);
  const Eigen::Vector3f middle = sk.distal_end[std::size_t(kLimbUpper[limb])].cast<float>();  // elbow, knee
  const Eigen::Vector3f end = sk.distal_end[std::size_t(kLimbLower[limb])].cast<float>();     // wrist, ankle
  const float e2 = float(kElbowInVolume * kElbowInVolume), w2 = float(kWristInVolume * kWristInVolume);
  bool middle_in = false, end_in = false;
  for (const Eigen::Vector3f& v : voxels) {
    middle_in = middle_in || (v - middle).squaredNorm() < e2;
    end_in = end_in || (v - end).squaredNorm() < w2;
    if (middle_in && end_in) return true;
  }
  return false;
}

// Height of the root above the lowest point of the feet (soles, heels, toe
// tips) in pose q (root x, y, z ignored).
double root_above_feet(const body::BodyShape& shape, Pose q) {
  q[body::kRootX] = q[body::kRootY] = q[body::kRootZ] = 0;
  body::Skeleton sk;
  body::forward_kinematics(shape, q, sk);
  double lowest = 0;
  for (int seg : {body::kFootL, body::kFootR}) {
    const Eigen::Isometry3d& t = sk.world_T_segment[std::size_t(seg)];
    const double heel = -body::kHeelFraction * shape.segment[std::size_t(seg)].length;
    lowest = std::min({lowest, sk.distal_end[std::size_t(seg)].z(), (t * Eigen::Vector3d(heel, 0, -shape.ankle_height)).z()});
  }
  return -lowest;
}
constexpr int kUnlimited = std::numeric_limits<int>::max();
constexpr double kMaxPredictedFrames = 3.0;
// A budgeted search's result carried to the live frame (catch-up): the
// lowest of its seeded starts, accepted within this factor of the result's
// own D per residual (it is a dozen frames older: 1.25 rejected right ones).
constexpr double kCatchUpAcceptRatio = 1.5;
constexpr double kMinOvershootStep = 0.01;  // m: below, a "turn" is fit noise

// Pelvis rotation (yaw, pitch, roll) of a world_R_pelvis (the root's
// Rz(rotation) Ry(tilt) Rx(obliquity)).
void set_root_rotation(const Eigen::Matrix3d& world_R_pelvis, Pose& q) {
  const Eigen::Matrix3d& r = world_R_pelvis;
  q[body::kPelvisRotation] = std::atan2(r(1, 0), r(0, 0));
  q[body::kPelvisTilt] = std::asin(std::clamp(-r(2, 0), -1.0, 1.0));
  q[body::kPelvisObliquity] = std::atan2(r(2, 1), r(2, 2));
}

}  // namespace

void PoseFitter::search_begin(InitSearchState& s, const Pose* last_good) const {
  s.active = true;
  s.budgeted = true;
  s.frames = 0;
  s.stamp = 0;
  s.same_frame = false;
  s.iterations = 0;
  s.pass = 0;
  s.index = 0;
  s.stage = 0;
  s.remaining = 0;
  s.job_started = false;
  s.have_best = s.have_chosen = false;
  s.axis_hypotheses = 0;
  s.seeds = 0;
  s.seed_max_cost_per_residual = 0;
  s.seed_pick_best = false;
  s.phase = kPhaseScreen;
  if (last_good && ws_ && ws_->config.init_seed_last_pose) {
    s.seed = *last_good;
    s.seeds = kSeedStarts;
    s.phase = kPhaseSeed;
  }
}

Status PoseFitter::search_step(InitSearchState& s, std::span<const Eigen::Vector3f> voxels, int budget, Pose& out,
                               bool& have_out, bool& done, FitReport& report) {
  if (!ws_) return make_error("fit", "", "initialize before init");
  report = FitReport{};
  have_out = false;
  done = false;
  if (!s.active) return make_error("fit", "", "search_step without search_begin");
  if (voxels.empty()) {
    out = body::rest_pose(ws_->shape);
    report.lost = true;
    s.active = false;
    done = true;
    return {};
  }
  FitWorkspace& ws = *ws_;
  const FitConfig& cfg = ws.config;
  build_hull(ws, voxels);
  set_priors(ws, nullptr);
  const int rays = ws.sil.active_count;
  const int outside_cameras = ws.sil.outside_cameras;
  const bool full = cfg.mode == FitMode::kFull && ws.tables_built;
  const Stage final_stage = full ? Stage::kMesh : Stage::kObe;

  // Find the person: the centroid on the floor plane and the lowest voxel.
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double zmin = 1e300;
  for (const Eigen::Vector3f& v : voxels) {
    sum += v.cast<double>();
    zmin = std::min(zmin, static_cast<double>(v.z()));
  }
  const Eigen::Vector3d centroid = sum / static_cast<double>(voxels.size());
  const auto reset_keep = [&]() {
    s.keep_cost.fill(1e300);
    s.keep_frame.fill(s.stamp);
    for (auto& p : s.keep_pose) p = body::rest_pose(ws.shape, s.centroid.x(), s.centroid.y());
  };
  if (s.frames == 0) {
    s.centroid = centroid;
    // Standing on the lowest voxel (whose centre is about half a voxel up).
    s.root_z = std::max(0.0, zmin - 0.02) + body::standing_root_height(ws.shape);
    {
      Pose crouch = body::rest_pose(ws.shape);
      set_crouch(crouch);
      s.crouch_root_z = std::max(0.0, zmin - 0.02) + root_above_feet(ws.shape, crouch);
    }
    s.seed[body::kRootX] = centroid.x();
    s.seed[body::kRootY] = centroid.y();
    s.chosen = body::rest_pose(ws.shape, centroid.x(), centroid.y());
    s.chosen_cost = 1e300;
    reset_keep();
    // Budgeted: the pass with the rays alone (the tracking objective's
    // data), half the frames of both passes.
    if (s.budgeted && cfg.init_budget_one_pass && rays > 0) s.pass = 1;
    s.axis_centroid = centroid;
    if (cfg.init_axis_hypotheses) {
      // Whole-body orientations from the principal axes of the voxel cloud:
      // the body's long axis along the largest, its front along the
      // smallest (the flattest direction of a body), either way round.
      Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
      for (const Eigen::Vector3f& v : voxels) {
        const Eigen::Vector3d d = v.cast<double>() - centroid;
        cov += d * d.transpose();
      }
      const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
      const Eigen::Matrix3d axes = eig.eigenvectors();  // ascending eigenvalues
      const Eigen::Vector3d ups[4] = {axes.col(2), -axes.col(2), axes.col(1), -axes.col(1)};
      const double skip_cos = std::cos(cfg.init_axis_skip_rad);
      // A volume much lower than the performer: crouched, bent, on hands
      // and knees; then upright axes too, and a tucked body on every axis.
      double zmax = -1e300;
      for (const Eigen::Vector3f& v : voxels) zmax = std::max(zmax, static_cast<double>(v.z()));
      const bool low = zmax - zmin < cfg.init_low_volume_share * ws.shape.height;
      const int limb_configs = low ? kAxisLimbConfigs + 1 : kAxisLimbConfigs;
      // More fronts only where the limb restarts can use them (the
      // budgeted search without them only screens longer).
      const int axis_fronts = !s.budgeted || cfg.init_budget_wide_starts ? cfg.init_axis_fronts : 2;
      for (const Eigen::Vector3d& up : ups) {
        if (up.z() > skip_cos && !low) continue;  // near upright: the standing hypotheses cover it
        // The pelvis a standing root height above the volume's end on the
        // feet's side (the other end may hold raised arms).
        double feet = 1e300;
        for (const Eigen::Vector3f& v : voxels) feet = std::min(feet, up.dot(v.cast<double>()));
        const Eigen::Vector3d root =
            centroid + (feet + body::standing_root_height(ws.shape) - up.dot(centroid)) * up;
        // Fronts round the up axis from the flattest direction (made
        // perpendicular to up: the ups include the middle axis).
        const Eigen::Vector3d flat = (axes.col(0) - axes.col(0).dot(up) * up).normalized();
        for (int f = 0; f < axis_fronts; ++f) {
          const double turn = 2 * kPi * f / axis_fronts;
          const Eigen::Vector3d front = 2 * f == axis_fronts ? Eigen::Vector3d(-flat)  // exactly
                                        : std::cos(turn) * flat + std::sin(turn) * up.cross(flat);
          for (int limbs = 0; limbs < limb_configs; ++limbs) {
            if (s.axis_hypotheses >= InitSearchState::kMaxAxisHypotheses) break;
            Eigen::Matrix3d r;
            r.col(0) = front;
            r.col(1) = up.cross(front);
            r.col(2) = up;
            s.axis_world_R_pelvis[s.axis_hypotheses] = r;
            s.axis_root[s.axis_hypotheses] = limbs == kAxisLimbConfigs ? centroid : root;
            s.axis_limbs[s.axis_hypotheses] = static_cast<std::uint8_t>(limbs);
            ++s.axis_hypotheses;
          }
        }
      }
    }
  } else {
    // A newer frame: what the search holds moves with the person.
    const double dx = centroid.x() - s.centroid.x(), dy = centroid.y() - s.centroid.y();
    const auto shift = [&](Pose& p) {
      p[body::kRootX] += dx;
      p[body::kRootY] += dy;
    };
    shift(s.q);
    shift(s.seed);
    shift(s.best);
    shift(s.chosen);
    for (auto& p : s.keep_pose) shift(p);
    s.centroid = centroid;
  }
  // The frame's stamp: a frozen frame given again is the same frame (its
  // kept costs are current, nothing to refit).
  const bool first = s.frames == 0;
  ++s.frames;
  if (first || !s.same_frame) ++s.stamp;
  const int frame = s.stamp;
  if (first) s.keep_frame.fill(frame);

  std::array<bool, kDofs> torso{};
  for (int k = 0; k <= body::kLumbarRotation; ++k) torso[k] = true;
  std::array<std::array<bool, kDofs>, 4> limb_mask{};
  for (int a = 0; a < 4; ++a)
    for (int k : kLimbDofs[a])
      if (k >= 0) limb_mask[std::size_t(a)][std::size_t(k)] = true;
  const int screen_iterations = std::max(4, cfg.init_iterations / 3);
  const int standing = cfg.init_headings * kLegConfigs;
  // The crouched starts and the arm restarts: the one-frame search, the
  // budgeted one only when asked (FitConfig::init_budget_wide_starts).
  const bool wide_starts = !s.budgeted || cfg.init_budget_wide_starts;
  const int crouched = wide_starts ? std::max(0, cfg.init_crouch_headings) : 0;
  const int hypotheses = standing + s.axis_hypotheses + crouched;
  // With the model-inside-the-silhouettes term in the search, a third pass
  // has it (after the voxels alone, then the rays): docs/fitting.md,
  // eleventh session, "A third pass with the term". Not in the budgeted
  // search: a longer search is an older result when carried to the live
  // frame (full mode, loss at 10: 13-15 frames to recover instead of 0-9).
  const bool term_pass = rays > 0 && outside_cameras != 0 && cfg.silhouette_model_in_search && !s.budgeted;
  const int passes = rays > 0 ? (term_pass ? 3 : 2) : 1;

  // The objective of each phase: the search lets every voxel (and ray) pull;
  // the robust phase and the seeds' last run are the tracking objective.
  // The model-inside-the-silhouettes term (when on) is in the tracking
  // objective, and in the search's own only in the third pass: there it
  // finds cmu_88_09's folded forearm, but in every pass it pulled the run's
  // standing starts' limbs the wrong way (its first frame: 40 mm instead of
  // 4), and the lowest tracking objective of the three passes wins.
  const auto set_mode = [&](bool robust, bool with_rays) {
    ws.robust_active = robust;
    ws.sil.active_count = with_rays ? rays : 0;
    ws.sil.outside_cameras = robust || (term_pass && s.pass == 2) ? outside_cameras : 0;
  };
  const auto search_mode = [&]() { set_mode(false, s.pass > 0); };
  // LM runs of the current job: iterations, mask, stage, objective.
  struct Run {
    int iterations;
    const std::array<bool, kDofs>* mask;
    Stage stage;
    bool robust;
    bool rays;
  };
  const auto job_runs = [&](std::array<Run, 4>& runs) -> int {
    switch (s.phase) {
      case kPhaseSeed:
        runs[0] = {4, &torso, Stage::kObe, false, true};
        runs[1] = {screen_iterations, nullptr, Stage::kObe, false, true};
        runs[2] = {cfg.obe_iterations, nullptr, Stage::kObe, true, true};
        runs[3] = {cfg.mesh_iterations, nullptr, Stage::kMesh, true, true};
        return full ? 4 : 3;
      case kPhaseScreen:
        runs[0] = {4, &torso, Stage::kObe, false, s.pass > 0};
        runs[1] = {screen_iterations, nullptr, Stage::kObe, false, s.pass > 0};
        return 2;
      case kPhaseRefine:
        runs[0] = {cfg.init_iterations, nullptr, Stage::kObe, false, s.pass > 0};
        return 1;
      case kPhaseLimbs:
        if (s.index >= kLimbRestartJobs) {  // a candidate a restart improved: refined again
          runs[0] = {kArmPolishIterations, nullptr, Stage::kObe, false, s.pass > 0};
          return 1;
        }
        runs[0] = {kLimbRestartLimbIterations, &limb_mask[std::size_t(kLimbStarts[s.index % kLimbRestarts].limb)], Stage::kObe, false, s.pass > 0};
        runs[1] = {kLimbRestartAllIterations, nullptr, Stage::kObe, false, s.pass > 0};
        return 2;
      case kPhaseRobust:
        runs[0] = {cfg.obe_iterations, nullptr, Stage::kObe, true, true};
        runs[1] = {cfg.mesh_iterations * 2, nullptr, Stage::kMesh, true, true};
        return full ? 2 : 1;
      default:
        return 0;
    }
  };
  const auto hypothesis = [&](int i, Pose& q) {
    q = body::rest_pose(ws.shape, s.centroid.x(), s.centroid.y());
    if (i < standing) {
      const int h = i / kLegConfigs, l = i % kLegConfigs;
      q[body::kRootZ] = s.root_z;
      q[body::kPelvisRotation] = -kPi + 2 * kPi * (h + 0.5) / cfg.init_headings;
      // Arms slightly away from the body so that they can find their voxels.
      q[body::kShoulderLAbduction] = q[body::kShoulderRAbduction] = 0.25;
      q[body::kHipLFlexion] = kLegSwing[l];
      q[body::kHipRFlexion] = -kLegSwing[l];
      q[body::kKneeLFlexion] = q[body::kKneeRFlexion] = l == 0 ? 0.0 : 0.3;
      return;
    }
    if (i >= standing + s.axis_hypotheses) {  // crouched, at a heading
      const int h = i - standing - s.axis_hypotheses;
      set_crouch(q);
      q[body::kRootZ] = s.crouch_root_z;
      q[body::kPelvisRotation] = -0.75 * kPi + 2 * kPi * h / std::max(1, crouched);
      return;
    }
    // A whole-body orientation (moved with the centroid since), limbs
    // either spread (a star folds either way) or arms above the head and
    // knees bent (a handstand, a tuck).
    const int a = i - standing;
    const Eigen::Matrix3d& r = s.axis_world_R_pelvis[a];
    const Eigen::Vector3d root = s.axis_root[a] + (s.centroid - s.axis_centroid);
    q[body::kRootX] = root.x();
    q[body::kRootY] = root.y();
    q[body::kRootZ] = root.z();
    set_root_rotation(r, q);
    if (s.axis_limbs[a] == 0) {
      q[body::kShoulderLAbduction] = q[body::kShoulderRAbduction] = 1.6;
      q[body::kHipLAbduction] = q[body::kHipRAbduction] = 0.35;
    } else if (s.axis_limbs[a] == 1) {
      q[body::kShoulderLFlexion] = q[body::kShoulderRFlexion] = 2.6;
      q[body::kHipLFlexion] = q[body::kHipRFlexion] = 0.3;
      q[body::kKneeLFlexion] = q[body::kKneeRFlexion] = 1.2;
    } else {  // tucked: hips and knees folded, trunk forward, arms forward
      q[body::kLumbarFlexion] = 0.5;
      q[body::kShoulderLFlexion] = q[body::kShoulderRFlexion] = 0.8;
      q[body::kHipLFlexion] = q[body::kHipRFlexion] = 1.9;
      q[body::kKneeLFlexion] = q[body::kKneeRFlexion] = 2.2;
    }
    if (cfg.init_axis_root_at_centroid) {
      // The model's centroid (segments weighted by their box volume) on the volume's.
      body::Skeleton sk;
      body::forward_kinematics(ws.shape, q, sk);
      Eigen::Vector3d sum_c = Eigen::Vector3d::Zero();
      double sum_w = 0;
      for (int seg = 0; seg < kSegments; ++seg) {
        const body::SegmentShape& g = ws.shape.segment[std::size_t(seg)];
        const double w = g.length * g.width * g.depth;
        sum_c += w * 0.5 * (sk.world_T_segment[std::size_t(seg)].translation() + sk.distal_end[std::size_t(seg)]);
        sum_w += w;
      }
      const Eigen::Vector3d shift = s.centroid - sum_c / sum_w;
      q[body::kRootX] += shift.x();
      q[body::kRootY] += shift.y();
      q[body::kRootZ] += shift.z();
      body::clamp_to_bounds(q);
    }
  };
  // The limb restart `index` of the limb phase from its candidate's kept
  // pose; false when there is nothing to try (no candidate, the limb near,
  // a wide start not asked for).
  const auto limb_restart = [&](int index, Pose& q) {
    const int slot = s.limb_slot[std::size_t(index / kLimbRestarts)];
    if (slot < 0 || s.keep_cost[std::size_t(slot)] >= 1e300) return false;
    const LimbStart& start = kLimbStarts[index % kLimbRestarts];
    if (start.wide && (!cfg.init_limb_restarts_wide || index / kLimbRestarts < kAxisCandidate)) return false;
    q = s.keep_pose[std::size_t(slot)];
    return apply_limb_start(start, q);
  };
  const auto seed_start = [&](int i, Pose& q) {
    q = s.seed;
    if (i == 1) q[body::kPelvisRotation] += kPi;
    if (i == 2) {
      const int left[6] = {body::kHipLFlexion, body::kHipLAbduction, body::kHipLRotation,
                           body::kKneeLFlexion, body::kAnkleLDorsiflexion, body::kAnkleLAbduction};
      const int right[6] = {body::kHipRFlexion, body::kHipRAbduction, body::kHipRRotation,
                            body::kKneeRFlexion, body::kAnkleRDorsiflexion, body::kAnkleRAbduction};
      for (int k = 0; k < 6; ++k) std::swap(q[left[k]], q[right[k]]);
      // Half a stride later the arms have swapped too.
      const int arm_l[4] = {body::kShoulderLFlexion, body::kShoulderLAbduction, body::kShoulderLRotation, body::kElbowLFlexion};
      const int arm_r[4] = {body::kShoulderRFlexion, body::kShoulderRAbduction, body::kShoulderRRotation, body::kElbowRFlexion};
      for (int k = 0; k < 4; ++k) std::swap(q[arm_l[k]], q[arm_r[k]]);
    }
    body::clamp_to_bounds(q);
  };
  double per_residual = 0;  // of the last loss_test_passes()
  const auto loss_test_passes = [&](const Pose& q, double max_cost_per_residual) {
    set_mode(true, true);
    FitReport r;
    evaluate_built(final_stage, voxels, q, r);
    per_residual = cost_per_residual(r);
    return !r.lost && (max_cost_per_residual <= 0 || per_residual <= max_cost_per_residual);
  };

  // The kept slot of lowest cost in [lo, hi), -1 when none.
  const auto lowest = [&](int lo, int hi) {
    int slot = -1;
    for (int k = lo; k < hi; ++k)
      if (s.keep_cost[std::size_t(k)] < 1e300 &&
          (slot < 0 || s.keep_cost[std::size_t(k)] < s.keep_cost[std::size_t(slot)]))
        slot = k;
    return slot;
  };
  // The robust phase's jobs: 0 the best refined pose, then (one-frame
  // search) the lowest of each family within init_robust_cost_ratio of it.
  constexpr int kFamilies = 3;
  constexpr int kFamilyLo[kFamilies] = {kStandingLo, kCrouchLo, kAxisLo};
  constexpr int kFamilyHi[kFamilies] = {kStandingHi, kCrouchHi, kAxisHi};
  const bool robust_families = wide_starts && cfg.init_robust_each_family;
  const auto robust_start = [&](int index, Pose& q) {
    if (index == 0) {
      q = s.best;
      return true;
    }
    if (index > kFamilies) {  // a candidate a restart changed, as it was before
      const int c = index - kFamilies - 1;
      if (!((s.limb_improved >> c) & 1u) || s.limb_before_cost[std::size_t(c)] > cfg.init_robust_cost_ratio * s.best_cost)
        return false;
      q = s.limb_before[std::size_t(c)];
      // The arms as the restarts left them: the restart found the arm,
      // and the refit after it may have turned the body (the bow: the
      // pelvis 14 deg round, a hip abducted 25 deg to follow).
      const Pose& restarted = s.keep_pose[std::size_t(s.limb_slot[std::size_t(c)])];
      for (const auto& limb : kLimbDofs)
        for (int k : limb)
          if (k >= 0) q[k] = restarted[k];
      return true;
    }
    const int slot = lowest(kFamilyLo[index - 1], kFamilyHi[index - 1]);
    if (slot < 0 || s.keep_pose[std::size_t(slot)] == s.best ||
        s.keep_cost[std::size_t(slot)] > cfg.init_robust_cost_ratio * s.best_cost)
      return false;
    q = s.keep_pose[std::size_t(slot)];
    return true;
  };

  int used = 0;  // LM iterations + cost evaluations this frame
  int lm = 0;    // LM iterations this frame
  std::array<Run, 4> runs{};
  while (s.phase != kPhaseDone && used < budget) {
    if (!s.job_started) {
      // The next job's start pose (or the next phase).
      if (s.phase == kPhaseSeed) {
        if (s.index >= s.seeds) {
          if (s.seed_pick_best && s.have_chosen) {  // the lowest of the accepted seeds
            s.phase = kPhaseDone;
            continue;
          }
          s.have_chosen = false;  // the search's own choice from here
          s.chosen_cost = 1e300;
          s.phase = kPhaseScreen;
          s.index = 0;
          continue;
        }
        seed_start(s.index, s.q);
      } else if (s.phase == kPhaseScreen) {
        hypothesis(s.index, s.q);
      } else if (s.phase == kPhaseRefine) {
        if (s.index >= InitSearchState::kKeepAll) {
          // The arm restarts' candidates: every refined standing pose (the
          // lowest may face the wrong way: a raised arm turned it round)
          // and the lowest crouched one.
          s.limb_slot[0] = lowest(kStandingLo, kStandingHi);
          s.limb_slot[1] = lowest(kCrouchLo, kCrouchHi);
          s.limb_slot[kAxisCandidate] = s.limb_slot[kAxisCandidate + 1] = -1;
          if (cfg.init_limb_restarts_wide) {
            s.limb_slot[kAxisCandidate] = lowest(kAxisLo, kAxisHi);
            for (int k = kAxisLo; k < kAxisHi; ++k)
              if (k != s.limb_slot[kAxisCandidate] && s.keep_cost[std::size_t(k)] < 1e300 &&
                  (s.limb_slot[kAxisCandidate + 1] < 0 || s.keep_cost[std::size_t(k)] < s.keep_cost[std::size_t(s.limb_slot[kAxisCandidate + 1])]))
                s.limb_slot[kAxisCandidate + 1] = k;
          }
          s.limb_improved = 0;
          for (int c = 0; c < InitSearchState::kLimbCandidates; ++c) {
            const int slot = s.limb_slot[std::size_t(c)];
            s.limb_before_cost[std::size_t(c)] = slot >= 0 ? s.keep_cost[std::size_t(slot)] : 1e300;
            if (slot >= 0) s.limb_before[std::size_t(c)] = s.keep_pose[std::size_t(slot)];
          }
          s.phase = wide_starts && cfg.init_arm_restarts ? kPhaseLimbs : kPhaseRobust;
          s.index = 0;
          continue;
        }
        if (s.keep_cost[s.index] >= 1e300) {
          ++s.index;
          continue;
        }
        s.q = s.keep_pose[s.index];
      } else if (s.phase == kPhaseLimbs) {
        if (s.index >= kLimbRestartJobs + InitSearchState::kLimbCandidates) {
          s.phase = kPhaseRobust;
          s.index = 0;
          continue;
        }
        if (s.index >= kLimbRestartJobs) {
          const int cand = s.index - kLimbRestartJobs;
          if (!((s.limb_improved >> cand) & 1u)) {
            ++s.index;
            continue;
          }
          s.q = s.keep_pose[std::size_t(s.limb_slot[std::size_t(cand)])];
        } else if (!limb_restart(s.index, s.q)) {
          ++s.index;
          continue;
        }
      } else {
        robust_start(s.index, s.q);  // a valid one: the robust job's end skips the others
      }
      s.job_started = true;
      s.stage = 0;
      s.remaining = job_runs(runs) > 0 ? runs[0].iterations : 0;
    }
    const int run_count = job_runs(runs);
    if (s.stage < run_count) {
      const Run& run = runs[s.stage];
      set_mode(run.robust, run.rays);
      const int n = std::min(s.remaining, budget - used);
      const int it = run_lm(ws, run.stage, voxels, s.q, n, run.mask);
      s.q_frame = frame;
      used += it;
      lm += it;
      if (it < n || n == s.remaining) {  // this run is over (ran out or converged)
        ++s.stage;
        s.remaining = s.stage < run_count ? runs[s.stage].iterations : 0;
      } else {
        s.remaining -= it;
      }
      continue;
    }
    // The job's runs are over: its cost, compared with what the phase
    // keeps, all on this frame: a pose last fitted on an older frame is
    // refitted on this one first (cost from the fit, no extra pass). When
    // that does not fit in what is left of the budget, compare on the next
    // frame.
    const int refresh = std::max(0, cfg.init_refresh_iterations);
    {
      int stale = s.q_frame != frame ? 1 : 0;
      if (s.phase == kPhaseScreen)
        for (int k = 0; k < InitSearchState::kKeepAll; ++k)
          stale += s.keep_cost[k] < 1e300 && s.keep_frame[k] != frame ? 1 : 0;
      if (s.phase == kPhaseRefine || s.phase == kPhaseLimbs) stale += s.have_best && s.best_frame != frame ? 1 : 0;
      if (s.phase == kPhaseLimbs) {
        const int cand = s.index >= kLimbRestartJobs ? s.index - kLimbRestartJobs : s.index / kLimbRestarts;
        const int slot = s.limb_slot[std::size_t(std::min(cand, InitSearchState::kLimbCandidates - 1))];
        stale += slot >= 0 && s.keep_frame[std::size_t(slot)] != frame ? 1 : 0;
      }
      if (s.phase == kPhaseRobust) stale += s.have_chosen && s.chosen_frame != frame ? 1 : 0;
      if (used > 0 && used + stale * std::max(1, refresh) + 2 > budget) break;
    }
    const auto cost_of = [&](Stage stage, const Pose& q) {
      ++used;
      return evaluate_cost(ws, stage, voxels, q) + prior_cost(ws, q);
    };
    const auto refreshed_cost = [&](Stage stage, Pose& q) {
      if (refresh == 0) return cost_of(stage, q);
      const int it = run_lm(ws, stage, voxels, q, refresh, nullptr);
      used += it;
      lm += it;
      return ws.last_data_cost + prior_cost(ws, q);
    };
    // The job's pose s.q (cost c, this frame) replaces a kept pose when lower;
    // a kept cost from an earlier frame is first refitted on this one.
    const auto keep_if_lower = [&](Stage stage, double c, Pose& kept, double& kept_cost, int& kept_frame, bool& have) {
      if (have && kept_frame != frame) {
        kept_cost = refreshed_cost(stage, kept);
        kept_frame = frame;
      }
      if (c < kept_cost) {
        kept_cost = c;
        kept = s.q;
        kept_frame = frame;
        have = true;
      }
    };
    if (s.q_frame != frame) {
      if (s.phase == kPhaseRobust || s.phase == kPhaseSeed) set_mode(true, true);
      else search_mode();
      refreshed_cost(s.phase == kPhaseRobust || s.phase == kPhaseSeed ? final_stage : Stage::kObe, s.q);
      s.q_frame = frame;
    }
    s.job_started = false;
    if (s.phase == kPhaseSeed) {
      ++used;
      const bool accepted = loss_test_passes(s.q, s.seed_max_cost_per_residual);
      if (accepted && !s.seed_pick_best) {
        s.chosen = s.q;
        s.have_chosen = true;
        s.phase = kPhaseDone;
      } else {
        // Every seed tried, the lowest D per residual kept (they ran on
        // frames a frame or two apart: the per-residual cost compares).
        if (accepted && (!s.have_chosen || per_residual < s.chosen_cost)) {
          s.chosen = s.q;
          s.chosen_cost = per_residual;
          s.chosen_frame = frame;
          s.have_chosen = true;
        }
        ++s.index;
      }
    } else if (s.phase == kPhaseScreen) {
      search_mode();
      const double c = cost_of(Stage::kObe, s.q);
      bool stale = false;
      for (int k = 0; k < InitSearchState::kKeepAll; ++k) {
        if (s.keep_cost[k] >= 1e300 || s.keep_frame[k] == frame) continue;
        s.keep_cost[k] = refreshed_cost(Stage::kObe, s.keep_pose[k]);
        s.keep_frame[k] = frame;
        stale = true;
      }
      // Two kept lists, each sorted by ascending cost: the standing
      // hypotheses' and the whole-body orientations' (which must not push
      // the standing ones out on a short fit: on a bent-over clip they won
      // the screen and lost after the refinement, 1 m off).
      const auto sort_range = [&](int lo, int hi) {
        for (int a = lo + 1; a < hi; ++a)
          for (int b = a; b > lo && s.keep_cost[b] < s.keep_cost[b - 1]; --b) {
            std::swap(s.keep_cost[b], s.keep_cost[b - 1]);
            std::swap(s.keep_pose[b], s.keep_pose[b - 1]);
            std::swap(s.keep_frame[b], s.keep_frame[b - 1]);
          }
      };
      if (stale) {  // re-sort after the re-evaluation
        sort_range(kStandingLo, kStandingHi);
        sort_range(kAxisLo, kAxisHi);
        sort_range(kCrouchLo, kCrouchHi);
      }
      // Insert into its kept list.
      const int lo = s.index < standing ? kStandingLo : s.index < standing + s.axis_hypotheses ? kAxisLo : kCrouchLo;
      const int hi = s.index < standing ? kStandingHi : s.index < standing + s.axis_hypotheses ? kAxisHi : kCrouchHi;
      for (int k = lo; k < hi; ++k) {
        if (c < s.keep_cost[k]) {
          for (int m = hi - 1; m > k; --m) {
            s.keep_cost[m] = s.keep_cost[m - 1];
            s.keep_pose[m] = s.keep_pose[m - 1];
            s.keep_frame[m] = s.keep_frame[m - 1];
          }
          s.keep_cost[k] = c;
          s.keep_pose[k] = s.q;
          s.keep_frame[k] = frame;
          break;
        }
      }
      if (++s.index >= hypotheses) {
        s.phase = kPhaseRefine;
        s.index = 0;
        s.best_cost = 1e300;
        s.best = s.keep_pose[0];
        s.have_best = false;
      }
    } else if (s.phase == kPhaseRefine) {
      search_mode();
      const double c = cost_of(Stage::kObe, s.q);
      keep_if_lower(Stage::kObe, c, s.best, s.best_cost, s.best_frame, s.have_best);
      // The refined pose replaces its screened one (the arm restarts start
      // from the refined poses).
      s.keep_pose[std::size_t(s.index)] = s.q;
      s.keep_cost[std::size_t(s.index)] = c;
      s.keep_frame[std::size_t(s.index)] = frame;
      ++s.index;
    } else if (s.phase == kPhaseLimbs) {
      search_mode();
      const bool polish = s.index >= kLimbRestartJobs;
      const int cand = polish ? s.index - kLimbRestartJobs : s.index / kLimbRestarts;
      const int slot = s.limb_slot[std::size_t(cand)];
      const int limb = kLimbStarts[s.index % kLimbRestarts].limb;
      const double c = polish || limb_in_volume(ws.shape, s.q, limb, voxels) ? cost_of(Stage::kObe, s.q) : 1e300;
      bool kept = true;
      const double before = s.keep_cost[std::size_t(slot)];
      keep_if_lower(Stage::kObe, c, s.keep_pose[std::size_t(slot)], s.keep_cost[std::size_t(slot)],
                    s.keep_frame[std::size_t(slot)], kept);
      if (!polish && s.keep_cost[std::size_t(slot)] < before) s.limb_improved |= 1u << cand;
      keep_if_lower(Stage::kObe, c, s.best, s.best_cost, s.best_frame, s.have_best);
      ++s.index;
    } else {  // robust
      set_mode(true, true);
      const double robust_cost = cost_of(final_stage, s.q);
      keep_if_lower(final_stage, robust_cost, s.chosen, s.chosen_cost, s.chosen_frame, s.have_chosen);
      // The next candidate of the robust phase, or the pass is over.
      const int robust_jobs = robust_families ? 1 + kFamilies + InitSearchState::kLimbCandidates : 1;
      Pose unused;
      do ++s.index;
      while (s.index < robust_jobs && !robust_start(s.index, unused));
      if (s.index >= robust_jobs) {
        ++s.pass;
        const bool accept = s.budgeted && cfg.init_accept_early && s.pass < passes && (++used, loss_test_passes(s.chosen, 0.0));
        if (s.pass >= passes || accept) {
          s.phase = kPhaseDone;
        } else {
          s.phase = kPhaseScreen;
          s.index = 0;
          reset_keep();
        }
      }
    }
  }
  s.iterations += lm;
  set_mode(true, true);  // the tracking objective again
  if (s.phase == kPhaseDone) {
    s.active = false;
    done = have_out = true;
    out = s.chosen;
    evaluate_built(final_stage, voxels, out, report);
    report.iterations = lm;
    report.initialized = true;
    return {};
  }
  // Still searching: the best pose so far.
  if (s.have_chosen) {
    out = s.chosen;
    have_out = true;
  } else if (s.have_best) {
    out = s.best;
    have_out = true;
  } else if (s.phase == kPhaseRefine || s.phase == kPhaseLimbs || (s.phase == kPhaseScreen && s.index > 0 && s.keep_cost[0] < 1e300)) {
    out = s.keep_pose[0];
    have_out = true;
  }
  if (have_out) evaluate_built(final_stage, voxels, out, report);
  report.iterations = lm;
  report.searching = true;
  report.lost = true;
  return {};
}

Status PoseFitter::initialize(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  if (!ws_) return make_error("fit", "", "initialize before init");
  InitSearchState state;
  search_begin(state, nullptr);
  state.budgeted = false;
  bool have_out = false, done = false;
  return search_step(state, voxels, kUnlimited, out, have_out, done, report);
}

// --------------------------------------------------------- PostureTracker

void PostureTracker::reseed_arms(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  const FitConfig& cfg = fitter_.config();
  const bool full = cfg.mode == FitMode::kFull;
  const Stage stage = full ? Stage::kMesh : Stage::kObe;
  const double skip_rad = full ? cfg.full_mode_arm_reseed_skip_rad : cfg.arm_reseed_skip_rad;
  const int iterations = full ? cfg.full_mode_arm_reseed_iterations : cfg.arm_reseed_iterations;
  const double warm_cost = report.cost;
  double best = report.cost;
  bool changed = false;
  int it = 0;
  // The lowest arm-only restart, kept or not (the whole-body refit's start).
  Pose lowest = out;
  double lowest_cost = std::numeric_limits<double>::infinity();
  // One arm per frame, in turn: half the cost, and a stuck arm waits one frame.
  reseed_turn_ ^= 1;
  for (int a = 0; a < 2; ++a) {
    if (cfg.arm_reseed_alternate && a != reseed_turn_) continue;
    const std::span<const int, kArmDofCount> arm(kLimbDofs[a], kArmDofCount);
    std::array<bool, kDofs> mask{};
    Pose q = out;
    for (int k : arm) {
      mask[k] = true;
      q[k] = 0.0;
    }
    q[arm[1]] = 0.15;  // slightly away from the trunk
    q[arm[3]] = 0.2;
    // An arm already near the restart would only converge to the same place.
    double away = 0;
    for (int k : arm) away = std::max(away, std::abs(std::remainder(out[k] - q[k], 2 * kPi)));
    if (away < skip_rad) continue;
    it += fitter_.fit_stage(stage, voxels, q, iterations, &mask);
    // D at q as the fit left it (what cost() would recompute).
    double c = fitter_.last_stage_cost();
    if (!std::isfinite(c)) c = fitter_.cost(stage, voxels, q);
    if (c < lowest_cost) {
      lowest_cost = c;
      lowest = q;
    }
    if (c < best * (1.0 - cfg.arm_reseed_margin)) {
      best = c;
      out = q;
      changed = true;
    }
  }
  if (changed) {
    const int total = report.iterations + it;
    fitter_.evaluate(stage, voxels, out, report);
    report.iterations = total;
  } else {
    report.iterations += it;
  }
  if (cfg.arm_reseed_refit && lowest_cost < warm_cost * (1.0 - cfg.arm_reseed_refit_margin)) {
    // An arm restart that lowers D, with the arm alone, may be the
    // right arm with the rest of the body still fitted around the wrong
    // one (the root pulled aside, the legs bent to match): a whole-body
    // fit from it, kept when its D is lower than what the frame has.
    Pose again;
    FitReport again_report;
    if (auto st = fitter_.fit(voxels, lowest, again, again_report); st && !again_report.lost && again_report.cost < report.cost) {
      again_report.iterations += report.iterations;
      out = again;
      report = again_report;
    } else {
      report.iterations += again_report.iterations;
    }
  }
}

void PostureTracker::reseed_legs(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  // Left/right swap: where the legs cross, each leg can lock onto the other
  // one's voxels. Restart with the two legs' angles exchanged.
  const FitConfig& cfg = fitter_.config();
  const Stage stage = cfg.mode == FitMode::kFull ? Stage::kMesh : Stage::kObe;
  const int left[6] = {body::kHipLFlexion, body::kHipLAbduction, body::kHipLRotation,
                       body::kKneeLFlexion, body::kAnkleLDorsiflexion, body::kAnkleLAbduction};
  const int right[6] = {body::kHipRFlexion, body::kHipRAbduction, body::kHipRRotation,
                        body::kKneeRFlexion, body::kAnkleRDorsiflexion, body::kAnkleRAbduction};
  double apart = 0;
  for (int i = 0; i < 6; ++i) apart = std::max(apart, std::abs(out[left[i]] - out[right[i]]));
  if (apart < cfg.leg_reseed_skip_rad) return;  // the swap would be the same pose
  std::array<bool, kDofs> mask{};
  Pose q = out;
  for (int i = 0; i < 6; ++i) {
    mask[left[i]] = mask[right[i]] = true;
    q[left[i]] = out[right[i]];
    q[right[i]] = out[left[i]];
  }
  const int it = fitter_.fit_stage(stage, voxels, q, cfg.leg_reseed_iterations, &mask);
  const double c = fitter_.cost(stage, voxels, q);
  if (c < report.cost * (1.0 - cfg.leg_reseed_margin)) {
    const int total = report.iterations + it;
    out = q;
    fitter_.evaluate(stage, voxels, out, report);
    report.iterations = total;
  } else {
    report.iterations += it;
  }
}

Status PostureTracker::restart_limbs(std::span<const Eigen::Vector3f> voxels, const Pose& from, Pose& out,
                                     FitReport& report, int& iterations, double margin) {
  // Each limb start of the search on the tracked pose: a short fit of that
  // limb alone, screened on its D; the kScreened lowest get the whole warm
  // fit (both stages in full mode), the lowest of those is the result.
  constexpr int kScreened = 3;
  std::array<Pose, kScreened> kept;
  std::array<double, kScreened> kept_cost;
  kept_cost.fill(std::numeric_limits<double>::infinity());
  const Pose tracked = from;  // from may be out itself
  int it = 0;
  for (const LimbStart& start : kLimbStarts) {
    Pose q = tracked;
    if (!apply_limb_start(start, q)) continue;
    std::array<bool, kDofs> mask{};
    for (const int k : kLimbDofs[start.limb])
      if (k >= 0) mask[std::size_t(k)] = true;
    body::clamp_to_bounds(q);
    it += fitter_.fit_stage(Stage::kObe, voxels, q, kLimbRestartLimbIterations, &mask);
    it += fitter_.fit_stage(Stage::kObe, voxels, q, kLimbRestartAllIterations);
    double c = fitter_.last_stage_cost();
    if (!std::isfinite(c)) c = fitter_.cost(Stage::kObe, voxels, q);
    const auto worst = std::max_element(kept_cost.begin(), kept_cost.end());
    if (c < *worst) {
      *worst = c;
      kept[std::size_t(worst - kept_cost.begin())] = q;
    }
  }
  for (int i = 0; i < kScreened; ++i) {
    if (!std::isfinite(kept_cost[std::size_t(i)])) continue;
    Pose q;
    FitReport r;
    if (auto st = fitter_.fit(voxels, kept[std::size_t(i)], q, r); !st) return st;
    it += r.iterations;
    if (r.cost < report.cost * (1.0 - margin)) {
      out = q;
      report = r;
    }
  }
  iterations += it;
  return {};
}

Status PostureTracker::search_one_frame(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  if (auto st = fitter_.initialize(voxels, out, report); !st) return st;
  // A limb far from the search's starts can stay behind while the rest
  // fits (a forearm across the belly: the bend at 15 s).
  if (fitter_.config().init_limb_restarts) {
    int it = report.iterations;
    if (auto st = restart_limbs(voxels, out, out, report, it); !st) return st;
    report.iterations = it;
    report.initialized = true;
  }
  return {};
}

Status PostureTracker::init(const body::BodyShape& shape, const FitConfig& config) {
  reset();
  frozen_masks_.clear();
  frozen_views_.clear();
  frozen_voxels_.assign(std::size_t(std::max(1, config.max_voxels)), Eigen::Vector3f::Zero());
  return fitter_.init(shape, config);
}

Status PostureTracker::set_cameras(std::span<const Camera> cameras) {
  if (auto st = fitter_.set_cameras(cameras); !st) return st;
  frozen_masks_.assign(cameras.size(), Image<std::uint8_t>());
  frozen_views_.assign(cameras.size(), ConstMaskView{});
  for (std::size_t k = 0; k < cameras.size(); ++k) {
    frozen_masks_[k].reset(std::max(0, cameras[k].intrinsics.width), std::max(0, cameras[k].intrinsics.height), 0);
    frozen_views_[k] = static_cast<const Image<std::uint8_t>&>(frozen_masks_[k]).view();
  }
  return {};
}

void PostureTracker::freeze_frame(std::span<const Eigen::Vector3f> voxels) {
  frozen_count_ = int(std::min(voxels.size(), frozen_voxels_.size()));
  std::copy_n(voxels.begin(), frozen_count_, frozen_voxels_.begin());
  frozen_box_ = live_box_;
  frozen_cameras_ = 0;
  frozen_has_masks_ = !live_masks_.empty() && fitter_.camera_count() > 0;
  if (frozen_has_masks_) {
    for (std::size_t k = 0; k < live_masks_.size() && k < frozen_masks_.size(); ++k) {
      const ConstMaskView& m = live_masks_[k];
      Image<std::uint8_t>& f = frozen_masks_[k];
      if (!((live_cameras_ >> k) & 1u) || m.empty() || m.width != f.width() || m.height != f.height()) continue;
      for (int y = 0; y < m.height; ++y) std::copy_n(m.row(y), m.width, f.data() + std::ptrdiff_t(y) * f.width());
      frozen_cameras_ |= 1u << k;
    }
  }
  frozen_ = true;
}

void PostureTracker::use_live_silhouettes() {
  if (!live_masks_.empty() && fitter_.camera_count() > 0)
    fitter_.set_silhouettes(live_masks_, live_cameras_, &live_box_);
  else
    fitter_.clear_silhouettes();
}

Status PostureTracker::set_shape(const body::BodyShape& shape) {
  if (auto st = fitter_.set_shape(shape); !st) return st;
  // A budgeted search under way scored its hypotheses with the old body:
  // it starts again.
  search_.active = false;
  frozen_ = catching_up_ = false;
  good_count_ = good_next_ = 0;
  previous_cost_per_residual_ = 0;
  suspect_frames_left_ = 0;
  return {};
}

void PostureTracker::reset() {
  have_previous_ = false;
  suspect_frames_left_ = 0;
  have_velocity_ = false;
  have_last_good_ = false;
  search_.active = false;
  frozen_ = catching_up_ = false;
  good_count_ = good_next_ = 0;
}

double PostureTracker::reference_cost_per_residual() const {
  // Two good frames suffice: with four, the cartwheel lost on its third
  // frame had no reference, so the wrong poses after its re-initialisation
  // (3-6 x the truth's D per residual) passed as good for 25 frames and
  // became the reference themselves.
  if (good_count_ < 2) return 0.0;  // no reference yet
  std::array<double, kGoodHistory> v = good_cost_per_residual_;
  auto mid = v.begin() + good_count_ / 2;
  std::nth_element(v.begin(), mid, v.begin() + good_count_);
  return *mid;
}

void PostureTracker::inject_pose(const Pose& wrong_pose) {
  previous_ = wrong_pose;
  have_previous_ = true;
  have_velocity_ = false;
  // As if tracking had drifted there: that is also the last pose it trusted.
  last_good_ = wrong_pose;
  have_last_good_ = true;
  suspect_frames_left_ = 0;
  search_.active = false;
  frozen_ = catching_up_ = false;
}

Status PostureTracker::search_frame(std::span<const Eigen::Vector3f> voxels, int budget, Pose& out, FitReport& report) {
  Pose candidate;
  bool have_out = false, done = false;
  // The screen and the refinement run on the frame frozen when the screen
  // began (the seeds, from a recent pose, on the live frames). Tried: the
  // refinement on a second frame frozen when it begins (a fresher result):
  // worse (the box walk at N = 40: 104 mm instead of 13.9), the screened
  // hypotheses' limbs were too old to refine on a newer frame.
  const bool use_frozen = frozen_ && search_.active;
  search_.same_frame = use_frozen;
  if (use_frozen) {
    if (frozen_has_masks_)
      fitter_.set_silhouettes(std::span<const ConstMaskView>(frozen_views_.data(), frozen_views_.size()), frozen_cameras_,
                              &frozen_box_);
    else
      fitter_.clear_silhouettes();
  }
  const std::span<const Eigen::Vector3f> data =
      use_frozen ? std::span<const Eigen::Vector3f>(frozen_voxels_.data(), std::size_t(frozen_count_)) : voxels;
  if (auto st = fitter_.search_step(search_, data, budget, candidate, have_out, done, report); !st) return st;
  // A catch-up whose seeds all failed (the person changed posture too much
  // while the frozen search ran: a bend, not a walk): the one-frame search
  // on this frame, a stall as with a budget of 0, rather than another
  // budgeted search that would be as old again.
  const auto fall_back = [&]() -> Status {
    const int spent = report.iterations;
    search_.active = false;
    catching_up_ = frozen_ = false;
    // With the limb restarts, as on a first frame: the cartwheel in full
    // mode, frame 17 after a loss induced at 10, left the left hand 467 mm
    // off at 16 x the truth's D without them, lost again on the next frame.
    if (auto st = search_one_frame(voxels, candidate, report); !st) return st;
    report.iterations += spent;
    have_out = done = true;
    return {};
  };
  if (catching_up_ && search_.active && search_.phase >= kPhaseScreen) {
    if (auto st = fall_back(); !st) return st;
  }
  if (!use_frozen && search_.active && search_.phase >= kPhaseScreen) {
    freeze_frame(voxels);
    frozen_phase_ = search_.phase;
  }
  if (done && use_frozen && report.lost) {
    // The frozen search found nothing that passes the loss test there:
    // the one-frame search on this frame (as N = 0 tries every frame).
    use_live_silhouettes();
    search_.active = true;
    if (auto st = fall_back(); !st) return st;
  } else if (done && use_frozen) {
    // The result is the frozen frame's: carry it to the live one. Seeded
    // starts from it (as found, heading + pi, legs and arms swapped) on
    // the live frames, the lowest accepted within kCatchUpAcceptRatio of
    // the result's own D per residual on its frame; if none is, the
    // one-frame search (fall_back).
    frozen_ = false;
    use_live_silhouettes();
    const double result_cost = cost_per_residual(report);
    const int spent = report.iterations;
    fitter_.search_begin(search_, nullptr);
    search_.seed = candidate;
    search_.seeds = kSeedStarts;
    search_.phase = kPhaseSeed;
    search_.seed_max_cost_per_residual = kCatchUpAcceptRatio * result_cost;
    search_.seed_pick_best = true;
    search_.same_frame = false;
    catching_up_ = true;
    if (auto st = fitter_.search_step(search_, voxels, std::max(0, budget - spent), candidate, have_out, done, report); !st)
      return st;
    report.iterations += spent;
    if (search_.active && search_.phase >= kPhaseScreen) {
      if (auto st = fall_back(); !st) return st;
    }
    if (!done) have_out = false;  // nothing on the live frame yet
  }
  if (done) catching_up_ = false;
  if (have_out) {
    out = candidate;
  } else {
    out = have_previous_ ? previous_ : candidate;  // the last tracked pose until the search has one
  }
  return {};
}

Status PostureTracker::track(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  if (!fitter_.initialized()) return make_error("fit", "", "track before init");
  fitter_.clear_silhouettes();
  live_masks_ = {};
  live_cameras_ = 0;
  const Status st = track_frame(voxels, out, report);
  previous_step_ = pending_step_;
  pending_step_ = 1.0;
  return st;
}

Status PostureTracker::track(const FitInput& input, Pose& out, FitReport& report) {
  if (!fitter_.initialized()) return make_error("fit", "", "track before init");
  if (input.masks.empty() || fitter_.camera_count() == 0) {
    fitter_.clear_silhouettes();
    live_masks_ = {};
    live_cameras_ = 0;
  } else {
    // An empty box: the whole images (full mode, a negative margin).
    live_box_.setEmpty();
    const FitConfig& fc = fitter_.config();
    const float margin = float(fc.silhouette_model_obe_person_margin_m);
    if (fc.mode == FitMode::kObe && margin >= 0) {
      for (const Eigen::Vector3f& v : input.voxels) live_box_.extend(v);
      if (!live_box_.isEmpty()) {
        live_box_.min().array() -= margin;
        live_box_.max().array() += margin;
      }
    }
    fitter_.set_silhouettes(input.masks, input.cameras, &live_box_);
    live_masks_ = input.masks;
    live_cameras_ = input.cameras;
  }
  const Status st = track_frame(input.voxels, out, report);
  live_masks_ = {};
  previous_step_ = pending_step_;
  pending_step_ = 1.0;
  return st;
}

Status PostureTracker::track_frame(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  report = FitReport{};
  if (voxels.empty()) {
    // Nobody in the volume: keep the last pose, initialise when they return.
    out = have_previous_ ? previous_ : Pose::Zero();
    report.lost = true;
    reset();
    return {};
  }
  const FitConfig& cfg = fitter_.config();
  const int budget = cfg.init_iterations_per_frame;
  if (search_.active) {
    // A budgeted (re)initialisation under way: advance it on this frame.
    if (auto st = search_frame(voxels, budget, out, report); !st) return st;
    if (report.searching) return {};  // the output holds; the tracking state waits for the result
  } else if (!have_previous_ && budget > 0) {
    fitter_.search_begin(search_, nullptr);
    if (auto st = search_frame(voxels, budget, out, report); !st) return st;
    if (report.searching) return {};
  } else if (!have_previous_) {
    if (auto st = search_one_frame(voxels, out, report); !st) return st;
  } else {
    Pose start = previous_;
    if (cfg.predict_constant_velocity && have_velocity_) {
      Pose velocity = previous_ - before_previous_;
      for (int k = 0; k < kDofs; ++k)
        if (wraps(k)) velocity[k] = std::remainder(velocity[k], 2 * kPi);
      // By elapsed frames: the last motion was over previous_step_ frame
      // periods, this one is over pending_step_ (skipped sets), at most
      // kMaxPredictedFrames ahead (a constant velocity does not last).
      start += cfg.prediction_gain * (std::min(pending_step_, kMaxPredictedFrames) / previous_step_) * velocity;
    }
    if (auto st = fitter_.fit(voxels, start, out, report); !st) return st;
    const bool cost_jumped = cfg.retry_cost_ratio > 0 && previous_cost_per_residual_ > 0 &&
                             cost_per_residual(report) > cfg.retry_cost_ratio * previous_cost_per_residual_;
    // The fit pulled the root back against the predicted step: the motion
    // turned, and the prediction may have led the limbs into a wrong basin.
    bool overshot = false;
    if (cfg.retry_overshoot > 0 && cfg.predict_constant_velocity && have_velocity_) {
      const Eigen::Vector3d step = (start - previous_).head<3>();
      const Eigen::Vector3d correction = (out - start).head<3>();
      overshot = step.squaredNorm() > kMinOvershootStep * kMinOvershootStep &&
                 -correction.dot(step) > cfg.retry_overshoot * step.squaredNorm();
    }
    if ((cfg.track_hypotheses >= 2 || cost_jumped || overshot) && cfg.predict_constant_velocity && have_velocity_) {
      // A second start, the previous pose itself: keeps the fit out of a
      // wrong basin that a bad prediction led into.
      Pose other;
      FitReport other_report;
      if (auto st = fitter_.fit(voxels, previous_, other, other_report); !st) return st;
      const int it = report.iterations + other_report.iterations;
      if (other_report.cost < report.cost) {
        out = other;
        report = other_report;
      }
      report.iterations = it;
    }
    // A warm fit that failed the loss test after a jump (frame sets skipped
    // behind a slow turn, a fast limb) mostly recovers when continued from
    // where it stopped, for a few ms instead of a re-initialisation's
    // 200-400 ms, which would skip the next sets and jump again.
    for (int retry = 0; retry < cfg.loss_retry_fits && report.lost; ++retry) {
      Pose again;
      FitReport again_report;
      if (auto st = fitter_.fit(voxels, out, again, again_report); !st) return st;
      again_report.iterations += report.iterations;
      if (!again_report.lost || again_report.cost < report.cost) {
        out = again;
        report = again_report;
      } else {
        report.iterations = again_report.iterations;
      }
    }
    // A fit that ended far above the last frame's D is often still on its
    // way (a fast limb): continue it while it keeps going down.
    if (cfg.jump_continue_ratio > 0 && !report.lost && previous_cost_per_residual_ > 0) {
      for (int again_i = 0; again_i < cfg.jump_continue_fits &&
                            cost_per_residual(report) > cfg.jump_continue_ratio * previous_cost_per_residual_;
           ++again_i) {
        Pose again;
        FitReport again_report;
        if (auto st = fitter_.fit(voxels, out, again, again_report); !st) return st;
        again_report.iterations += report.iterations;
        if (again_report.cost < report.cost) {
          out = again;
          report = again_report;
        } else {
          report.iterations = again_report.iterations;
          break;
        }
      }
    }
    // Rays that miss the model where the voxels are content: a limb fitted
    // into the hull while its image is elsewhere. Restart the limbs.
    if (cfg.ray_share_restart > 0 && !report.lost && report.silhouette_cost > cfg.ray_share_restart * report.cost) {
      int it = report.iterations;
      const Pose tracked = out;
      if (auto st = restart_limbs(voxels, tracked, out, report, it, cfg.ray_share_restart_margin); !st) return st;
      report.iterations = it;
    }
    if (!report.lost && cfg.loss_cost_ratio > 0) {
      const double reference = reference_cost_per_residual();
      if (reference > 0 && cost_per_residual(report) > cfg.loss_cost_ratio * reference) report.lost = true;
    }
    if (cfg.arm_reseed_iterations > 0 && !report.lost) reseed_arms(voxels, out, report);
    if (cfg.leg_reseed_iterations > 0 && !report.lost) reseed_legs(voxels, out, report);
    if (report.lost && budget > 0) {
      // Loss detected: a budgeted search, begun on this frame with what the
      // warm fit and its continuations left of the budget.
      const int warm_iterations = report.iterations;
      // Seeds only with a reference of good frames to accept them against
      // (the loss test alone accepts a body turned round).
      const double reference = reference_cost_per_residual();
      fitter_.search_begin(search_, have_last_good_ && reference > 0 ? &last_good_ : nullptr);
      if (reference > 0) search_.seed_max_cost_per_residual = cfg.init_seed_accept_ratio * reference;
      if (auto st = search_frame(voxels, std::max(0, budget - warm_iterations), out, report); !st) return st;
      report.iterations += warm_iterations;
      report.lost = true;  // a loss was detected on this frame
      if (report.searching) return {};
      have_velocity_ = false;
      before_previous_ = out;
      previous_ = out;
      have_previous_ = true;
      return {};
    }
    // The pose a re-initialisation left costs far more than the frames before
    // the loss did: search again (a body turned round passes the loss test).
    bool suspect = false;
    if (budget == 0 && !report.lost && suspect_frames_left_ > 0) {
      --suspect_frames_left_;
      suspect = cost_per_residual(report) > cfg.reinit_suspect_cost_ratio * suspect_reference_;
      if (!suspect) suspect_frames_left_ = 0;
    }
    if (report.lost || suspect) {
      if (report.lost) {
        const double reference = reference_cost_per_residual();
        suspect_frames_left_ = cfg.reinit_suspect_cost_ratio > 0 && reference > 0 ? cfg.reinit_suspect_frames : 0;
        suspect_reference_ = reference;
      }
      // Loss detected: re-initialise on this very frame, keep the better fit.
      Pose again;
      FitReport again_report;
      if (auto st = fitter_.initialize(voxels, again, again_report); !st) return st;
      int it = report.iterations + again_report.iterations;
      const Pose tracked = out;
      if (again_report.cost < report.cost) {
        out = again;
        report = again_report;
      }
      if (cfg.loss_limb_restarts)
        if (auto st = restart_limbs(voxels, tracked, out, report, it); !st) return st;
      report.iterations = it;
      report.initialized = true;
      report.lost = true;  // a loss was detected on this frame
      if (suspect_frames_left_ > 0 && cost_per_residual(report) <= cfg.reinit_suspect_cost_ratio * suspect_reference_)
        suspect_frames_left_ = 0;  // this one costs what the frames before the loss did
      have_velocity_ = false;
      before_previous_ = out;
      previous_ = out;
      have_previous_ = true;
      return {};
    }
  }
  before_previous_ = have_previous_ ? previous_ : out;
  have_velocity_ = have_previous_;
  previous_cost_per_residual_ = cost_per_residual(report);
  previous_ = out;
  have_previous_ = true;
  if (report.initialized) have_velocity_ = false;
  if (!report.lost) {
    // The seed of a later re-initialisation: a pose that costs what a
    // right one costs here (not one of the drifting frames before a loss).
    const double reference = reference_cost_per_residual();
    if (!have_last_good_ || good_count_ < 4 || previous_cost_per_residual_ <= cfg.init_seed_accept_ratio * reference) {
      last_good_ = out;
      have_last_good_ = true;
    }
    good_cost_per_residual_[std::size_t(good_next_)] = previous_cost_per_residual_;
    good_next_ = (good_next_ + 1) % kGoodHistory;
    good_count_ = std::min(good_count_ + 1, kGoodHistory);
  }
  return {};
}

}  // namespace hullcap::fit
