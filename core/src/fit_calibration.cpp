// Performer calibration (paper section 5.2): shape parameters from a short
// initialisation sequence, by alternating pose fits (warm-started) and a
// pattern search over a few scale factors of the default shape.

#include <algorithm>
#include <cmath>
#include <vector>

#include "fit_workspace.hpp"

namespace hullcap::fit {

body::BodyShape scaled_shape(double height_m, double arm_scale, double leg_scale, double girth_scale) {
  body::BodyShape s = body::default_body_shape(height_m);
  const int arms[] = {body::kUpperArmL, body::kForearmL, body::kHandL, body::kUpperArmR, body::kForearmR, body::kHandR};
  const int legs[] = {body::kThighL, body::kShinL, body::kThighR, body::kShinR};
  for (int seg : arms) s.segment[seg].length *= arm_scale;
  double leg_gain = 0;
  for (int seg : legs) {
    if (seg == body::kThighL || seg == body::kShinL) leg_gain += s.segment[seg].length * (leg_scale - 1);
    s.segment[seg].length *= leg_scale;
  }
  for (auto& seg : s.segment) {
    seg.width *= girth_scale;
    seg.depth *= girth_scale;
  }
  s.height = height_m + leg_gain;
  return s;
}

Result<ShapeEstimate> calibrate_shape(const CalibrationFrames& frames, const FitConfig& config,
                                      double nominal_height_m) {
  if (frames.frames.empty()) return make_error("calibration", "", "no frames");
  for (const auto& f : frames.frames)
    if (f.empty()) return make_error("calibration", "", "a frame without voxels");
  FitConfig cfg = config;
  cfg.mode = FitMode::kObe;  // the OBE stage is cheap enough to re-fit per candidate
  cfg.optimizer = Optimizer::kLevenbergMarquardt;
  PoseFitter fitter;
  double p[4] = {1.0, 1.0, 1.0, 1.0};  // height, arm, leg, girth scales
  const auto shape_of = [&](const double* x) {
    return scaled_shape(nominal_height_m * x[0], x[1], x[2], x[3]);
  };
  if (auto st = fitter.init(shape_of(p), cfg); !st) return st.error();

  const int n = static_cast<int>(frames.frames.size());
  const bool silhouettes = !frames.cameras.empty();
  if (silhouettes) {
    if (static_cast<int>(frames.masks.size()) != n)
      return make_error("calibration", "masks", "one set of masks per frame expected");
    if (auto st = fitter.set_cameras(frames.cameras); !st) return st.error();
  }
  // The frame's silhouettes for the fits and costs that follow (the maps'
  // window: the frame's voxels' bounds, as the tracker uses).
  const auto select_frame = [&](int i) {
    if (!silhouettes) return;
    Eigen::AlignedBox3f box;
    for (const auto& v : frames.frames[i]) box.extend(v);
    const float margin = static_cast<float>(std::max(0.0, cfg.silhouette_model_obe_person_margin_m));
    box.min().array() -= margin;
    box.max().array() += margin;
    fitter.set_silhouettes(frames.masks[i], frames.cameras_enabled, &box);
  };
  std::vector<body::Pose> poses(n);
  long voxel_total = 0;
  for (const auto& f : frames.frames) voxel_total += static_cast<long>(f.size());
  // Initial poses with the default shape: initialise frame 0, track the rest.
  {
    FitReport r;
    select_frame(0);
    if (auto st = fitter.initialize(frames.frames[0], poses[0], r); !st) return st.error();
    for (int i = 1; i < n; ++i) {
      select_frame(i);
      if (auto st = fitter.fit(frames.frames[i], poses[i - 1], poses[i], r); !st) return st.error();
    }
  }
  // Objective: mean per-voxel D after re-fitting every frame's pose.
  const auto objective = [&](const double* x, std::vector<body::Pose>& fitted) {
    if (!fitter.set_shape(shape_of(x))) return 1e300;
    double total = 0;
    for (int i = 0; i < n; ++i) {
      select_frame(i);
      fitted[i] = poses[i];
      fitter.fit_stage(PoseFitter::Stage::kObe, frames.frames[i], fitted[i], 8);
      total += fitter.cost(PoseFitter::Stage::kObe, frames.frames[i], fitted[i]);
    }
    return total / static_cast<double>(voxel_total);
  };
  std::vector<body::Pose> trial_poses(n);
  double best = objective(p, trial_poses);
  poses = trial_poses;
  const double lo[4] = {0.8, 0.8, 0.8, 0.7}, hi[4] = {1.25, 1.25, 1.25, 1.4};
  double step[4] = {0.06, 0.06, 0.06, 0.08};
  for (int round = 0; round < 12; ++round) {
    bool improved = false;
    for (int k = 0; k < 4; ++k) {
      for (int sign = -1; sign <= 1; sign += 2) {
        double x[4] = {p[0], p[1], p[2], p[3]};
        x[k] = std::clamp(x[k] + sign * step[k], lo[k], hi[k]);
        if (x[k] == p[k]) continue;
        const double c = objective(x, trial_poses);
        if (c < best) {
          best = c;
          std::copy(x, x + 4, p);
          poses = trial_poses;
          improved = true;
          break;
        }
      }
    }
    if (!improved) {
      for (double& s : step) s *= 0.5;
      if (step[0] < 0.004) break;
    }
  }
  ShapeEstimate e;
  e.height_scale = p[0];
  e.arm_scale = p[1];
  e.leg_scale = p[2];
  e.girth_scale = p[3];
  e.shape = shape_of(p);
  e.cost = best;
  return e;
}

}  // namespace hullcap::fit
