// Posture recovery: automatic initialisation (PoseFitter::initialize) and
// frame-to-frame tracking (PostureTracker), built on the fitting stages of
// fit.cpp (fit_stages.hpp). See fit.hpp for the contract and
// docs/fitting.md for the design.

#include <algorithm>
#include <cmath>
#include <numbers>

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

Status PoseFitter::initialize(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  if (!ws_) return make_error("fit", "", "initialize before init");
  report = FitReport{};
  if (voxels.empty()) {
    out = body::rest_pose(ws_->shape);
    report.lost = true;
    return {};
  }
  const FitConfig& cfg = ws_->config;
  build_hull(*ws_, voxels);
  set_priors(*ws_, nullptr);
  ws_->robust_active = false;  // the search: every voxel (and ray) pulls
  const int rays = ws_->sil.active_count;
  // Find the person: the centroid on the floor plane and the lowest voxel.
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double zmin = 1e300;
  for (const Eigen::Vector3f& v : voxels) {
    sum += v.cast<double>();
    zmin = std::min(zmin, static_cast<double>(v.z()));
  }
  const Eigen::Vector3d centroid = sum / static_cast<double>(voxels.size());
  // Standing on the lowest voxel (whose centre is about half a voxel up).
  const double root_z = std::max(0.0, zmin - 0.02) + body::standing_root_height(ws_->shape);

  // Hierarchical: root and trunk first (limbs frozen), then everything.
  std::array<bool, kDofs> torso{};
  for (int k = 0; k <= body::kLumbarRotation; ++k) torso[k] = true;

  // Hypotheses: headings x leg configurations (which leg is forward is
  // ambiguous from a standing start), screened with a short fit; the best
  // few are refined with the full budget.
  constexpr int kLegConfigs = 3;
  constexpr int kKeep = 3;
  const double leg_swing[kLegConfigs] = {0.0, 0.45, -0.45};
  const bool full = cfg.mode == FitMode::kFull && ws_->tables_built;
  int iterations = 0;
  Pose chosen = body::rest_pose(ws_->shape, centroid.x(), centroid.y());
  double chosen_cost = 1e300;
  // Two searches when silhouettes are given, on the voxels alone and with the
  // rays; each winner gets the robust refinement with everything on, and the
  // combined objective picks (neither search alone initialises every
  // measured clip: docs/fitting.md).
  for (int pass = 0; pass < (rays > 0 ? 2 : 1); ++pass) {
    ws_->robust_active = false;
    ws_->sil.active_count = pass == 0 ? 0 : rays;
    std::array<double, kKeep> keep_cost;
    std::array<Pose, kKeep> keep_pose;
    keep_cost.fill(1e300);
    for (auto& p : keep_pose) p = body::rest_pose(ws_->shape, centroid.x(), centroid.y());
      const int screen_iterations = std::max(4, cfg.init_iterations / 3);
    for (int h = 0; h < cfg.init_headings; ++h) {
      for (int l = 0; l < kLegConfigs; ++l) {
        Pose q = body::rest_pose(ws_->shape, centroid.x(), centroid.y());
        q[body::kRootZ] = root_z;
        q[body::kPelvisRotation] = -kPi + 2 * kPi * (h + 0.5) / cfg.init_headings;
        // Arms slightly away from the body so that they can find their voxels.
        q[body::kShoulderLAbduction] = q[body::kShoulderRAbduction] = 0.25;
        q[body::kHipLFlexion] = leg_swing[l];
        q[body::kHipRFlexion] = -leg_swing[l];
        q[body::kKneeLFlexion] = q[body::kKneeRFlexion] = l == 0 ? 0.0 : 0.3;
        iterations += run_lm(*ws_, Stage::kObe, voxels, q, 4, &torso);
        iterations += run_lm(*ws_, Stage::kObe, voxels, q, screen_iterations, nullptr);
        const double c = evaluate_cost(*ws_, Stage::kObe, voxels, q) + prior_cost(*ws_, q);
        // Insert into the kept list (sorted, ascending cost).
        for (int k = 0; k < kKeep; ++k) {
          if (c < keep_cost[k]) {
            for (int m = kKeep - 1; m > k; --m) {
              keep_cost[m] = keep_cost[m - 1];
              keep_pose[m] = keep_pose[m - 1];
            }
            keep_cost[k] = c;
            keep_pose[k] = q;
            break;
          }
        }
      }
    }
    double best_cost = 1e300;
    Pose best = keep_pose[0];
    for (int k = 0; k < kKeep; ++k) {
      if (keep_cost[k] >= 1e300) continue;
      Pose q = keep_pose[k];
      iterations += run_lm(*ws_, Stage::kObe, voxels, q, cfg.init_iterations, nullptr);
      const double c = evaluate_cost(*ws_, Stage::kObe, voxels, q) + prior_cost(*ws_, q);
      if (c < best_cost) {
        best_cost = c;
        best = q;
      }
    }
    ws_->robust_active = true;  // then the robust refinement, as in tracking
    ws_->sil.active_count = rays;
    iterations += run_lm(*ws_, Stage::kObe, voxels, best, cfg.obe_iterations, nullptr);
    if (full) iterations += run_lm(*ws_, Stage::kMesh, voxels, best, cfg.mesh_iterations * 2, nullptr);
    const double c = evaluate_cost(*ws_, full ? Stage::kMesh : Stage::kObe, voxels, best) + prior_cost(*ws_, best);
    if (c < chosen_cost) {
      chosen_cost = c;
      chosen = best;
    }
  }
  const Pose& best = chosen;
  out = best;
  evaluate_built(full ? Stage::kMesh : Stage::kObe, voxels, out, report);
  report.iterations = iterations;
  report.initialized = true;
  return {};
}

// --------------------------------------------------------- PostureTracker

void PostureTracker::reseed_arms(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  const FitConfig& cfg = fitter_.config();
  const Stage stage = cfg.mode == FitMode::kFull ? Stage::kMesh : Stage::kObe;
  const int arms[2][4] = {{body::kShoulderLFlexion, body::kShoulderLAbduction, body::kShoulderLRotation, body::kElbowLFlexion},
                          {body::kShoulderRFlexion, body::kShoulderRAbduction, body::kShoulderRRotation, body::kElbowRFlexion}};
  double best = report.cost;
  bool changed = false;
  int it = 0;
  // One arm per frame, in turn: half the cost, and a stuck arm waits one frame.
  reseed_turn_ ^= 1;
  for (int a = 0; a < 2; ++a) {
    if (cfg.arm_reseed_alternate && a != reseed_turn_) continue;
    const auto& arm = arms[a];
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
    if (away < cfg.arm_reseed_skip_rad) continue;
    it += fitter_.fit_stage(stage, voxels, q, cfg.arm_reseed_iterations, &mask);
    // D at q as the fit left it (what cost() would recompute).
    double c = fitter_.last_stage_cost();
    if (!std::isfinite(c)) c = fitter_.cost(stage, voxels, q);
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

Status PostureTracker::init(const body::BodyShape& shape, const FitConfig& config) {
  reset();
  return fitter_.init(shape, config);
}

void PostureTracker::reset() {
  have_previous_ = false;
  have_velocity_ = false;
}

void PostureTracker::inject_pose(const Pose& wrong_pose) {
  previous_ = wrong_pose;
  have_previous_ = true;
  have_velocity_ = false;
}

Status PostureTracker::track(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  if (!fitter_.initialized()) return make_error("fit", "", "track before init");
  fitter_.clear_silhouettes();
  return track_frame(voxels, out, report);
}

Status PostureTracker::track(const FitInput& input, Pose& out, FitReport& report) {
  if (!fitter_.initialized()) return make_error("fit", "", "track before init");
  if (input.masks.empty() || fitter_.camera_count() == 0) {
    fitter_.clear_silhouettes();
  } else {
    fitter_.set_silhouettes(input.masks, input.cameras);
  }
  return track_frame(input.voxels, out, report);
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
  if (!have_previous_) {
    if (auto st = fitter_.initialize(voxels, out, report); !st) return st;
  } else {
    Pose start = previous_;
    if (cfg.predict_constant_velocity && have_velocity_) {
      Pose velocity = previous_ - before_previous_;
      for (int k = 0; k < kDofs; ++k)
        if (wraps(k)) velocity[k] = std::remainder(velocity[k], 2 * kPi);
      start += cfg.prediction_gain * velocity;
    }
    if (auto st = fitter_.fit(voxels, start, out, report); !st) return st;
    const auto cost_per_residual = [](const FitReport& r) {
      return r.cost / std::max(1, r.voxels_used + r.silhouette_rays);
    };
    const bool cost_jumped = cfg.retry_cost_ratio > 0 && previous_cost_per_residual_ > 0 &&
                             cost_per_residual(report) > cfg.retry_cost_ratio * previous_cost_per_residual_;
    if ((cfg.track_hypotheses >= 2 || cost_jumped) && cfg.predict_constant_velocity && have_velocity_) {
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
    if (cfg.arm_reseed_iterations > 0 && !report.lost) reseed_arms(voxels, out, report);
    if (cfg.leg_reseed_iterations > 0 && !report.lost) reseed_legs(voxels, out, report);
    if (report.lost) {
      // Loss detected: re-initialise on this very frame, keep the better fit.
      Pose again;
      FitReport again_report;
      if (auto st = fitter_.initialize(voxels, again, again_report); !st) return st;
      const int it = report.iterations + again_report.iterations;
      if (again_report.cost < report.cost) {
        out = again;
        report = again_report;
      }
      report.iterations = it;
      report.initialized = true;
      report.lost = true;  // a loss was detected on this frame
      have_velocity_ = false;
      before_previous_ = out;
      previous_ = out;
      have_previous_ = true;
      return {};
    }
  }
  before_previous_ = have_previous_ ? previous_ : out;
  have_velocity_ = have_previous_;
  previous_cost_per_residual_ = report.cost / std::max(1, report.voxels_used + report.silhouette_rays);
  previous_ = out;
  have_previous_ = true;
  if (report.initialized) have_velocity_ = false;
  return {};
}

}  // namespace hullcap::fit
