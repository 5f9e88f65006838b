// Performer calibration (paper section 5.2): shape parameters from a short
// initialisation sequence, by alternating pose fits (warm-started) and a
// pattern search over a few scale factors of the default shape.
//
// What the search minimises. With the silhouettes: the share of pixels where
// the model's mesh, projected into every camera, and the foreground disagree
// (either way), the pose of every frame re-fitted by D for each candidate.
// D itself is no measure of size on carved hulls: the hull encloses the body
// with extra volume and the OBEs enclose the mesh, so a fatter, taller model
// explains both (docs/fitting.md, fifteenth and sixteenth sessions). The
// disagreement counts the model's overflow as much as its shortfall. Without
// silhouettes (exact volumes, tests): the mean per-voxel D.

#include <algorithm>
#include <cmath>
#include <memory>
#include <vector>

#include "fit_workspace.hpp"

namespace hullcap::fit {

// SilhouetteAgreement: the model's mesh rasterized at every pixel centre of
// each camera's window, against the mask.
SilhouetteAgreement::SilhouetteAgreement(std::span<const Camera> cameras, std::uint32_t enabled)
    : cameras_(cameras), enabled_(enabled), mesh_(std::make_unique<body::BodyMesh>()) {
  world_.resize(body::kMaxMeshVertices);
  pixel_.resize(body::kMaxMeshVertices);
  in_front_.resize(body::kMaxMeshVertices);
}

SilhouetteAgreement::~SilhouetteAgreement() = default;

void SilhouetteAgreement::set_shape(const body::BodyShape& shape) {
  shape_ = shape;
  body::build_mesh(shape, *mesh_);
}

void SilhouetteAgreement::add_frame(const body::Pose& pose, std::span<const ConstMaskView> masks,
                                    const Eigen::AlignedBox3f& box, long& mismatched, long& foreground) {
  body::Skeleton sk;
  body::forward_kinematics(shape_, pose, sk);
  body::pose_mesh(*mesh_, sk, world_);
  const int nv = mesh_->vertex_count;
  for (int c = 0; c < static_cast<int>(cameras_.size()) && c < static_cast<int>(masks.size()); ++c) {
    if (!((enabled_ >> c) & 1u) || masks[std::size_t(c)].empty()) continue;
    const Camera& cam = cameras_[std::size_t(c)];
    const ConstMaskView& mask = masks[std::size_t(c)];
    int x0, y0, x1, y1;
    if (!window(cam, box, mask, x0, y0, x1, y1)) continue;
    const int w = x1 - x0 + 1, h = y1 - y0 + 1;
    cover_.assign(static_cast<std::size_t>(w) * static_cast<std::size_t>(h), 0);
    for (int v = 0; v < nv; ++v) in_front_[std::size_t(v)] = cam.project(world_[std::size_t(v)], pixel_[std::size_t(v)]);
    for (int t = 0; t < mesh_->triangle_count; ++t) {
      const auto& tri = mesh_->triangles[std::size_t(t)];
      if (!in_front_[tri[0]] || !in_front_[tri[1]] || !in_front_[tri[2]]) continue;
      fill_triangle(pixel_[tri[0]], pixel_[tri[1]], pixel_[tri[2]], x0, y0, w, h);
    }
    for (int y = 0; y < h; ++y) {
      const std::uint8_t* m = mask.row(y0 + y) + x0;
      const std::uint8_t* k = cover_.data() + static_cast<std::size_t>(y) * static_cast<std::size_t>(w);
      for (int x = 0; x < w; ++x) {
        if (m[x] == kDoubtful) continue;  // neither side is sure there
        const bool fg = is_foreground(m[x]);
        foreground += fg ? 1 : 0;
        mismatched += (fg != (k[x] != 0)) ? 1 : 0;
      }
    }
  }
}

// The box's corners projected, with a margin for a model larger than the
// person, clipped to the image. False when the box is not in view.
bool SilhouetteAgreement::window(const Camera& cam, const Eigen::AlignedBox3f& box, const ConstMaskView& mask, int& x0,
                                 int& y0, int& x1, int& y1) const {
  constexpr double kMargin = 0.35;  // metres around the voxels' box
  double lo_x = 1e30, lo_y = 1e30, hi_x = -1e30, hi_y = -1e30;
  for (int k = 0; k < 8; ++k) {
    Eigen::Vector3d p((k & 1) ? box.max().x() + kMargin : box.min().x() - kMargin,
                      (k & 2) ? box.max().y() + kMargin : box.min().y() - kMargin,
                      (k & 4) ? box.max().z() + kMargin : std::max(0.0, box.min().z() - kMargin));
    Eigen::Vector2d px;
    if (!cam.project(p, px)) return false;
    lo_x = std::min(lo_x, px.x());
    lo_y = std::min(lo_y, px.y());
    hi_x = std::max(hi_x, px.x());
    hi_y = std::max(hi_y, px.y());
  }
  x0 = std::max(0, static_cast<int>(std::floor(lo_x)));
  y0 = std::max(0, static_cast<int>(std::floor(lo_y)));
  x1 = std::min(mask.width - 1, static_cast<int>(std::ceil(hi_x)));
  y1 = std::min(mask.height - 1, static_cast<int>(std::ceil(hi_y)));
  return x1 >= x0 && y1 >= y0;
}

// The pixel centres (integer coordinates) inside the triangle, in the
// distorted image (the mesh's triangles are small: their edges stay
// straight to well under a pixel).
void SilhouetteAgreement::fill_triangle(const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Eigen::Vector2d& c,
                                        int x0, int y0, int w, int h) {
  const double area = (b.x() - a.x()) * (c.y() - a.y()) - (b.y() - a.y()) * (c.x() - a.x());
  if (std::abs(area) < 1e-12) return;
  const int bx0 = std::max(x0, static_cast<int>(std::ceil(std::min({a.x(), b.x(), c.x()}))));
  const int bx1 = std::min(x0 + w - 1, static_cast<int>(std::floor(std::max({a.x(), b.x(), c.x()}))));
  const int by0 = std::max(y0, static_cast<int>(std::ceil(std::min({a.y(), b.y(), c.y()}))));
  const int by1 = std::min(y0 + h - 1, static_cast<int>(std::floor(std::max({a.y(), b.y(), c.y()}))));
  const double s = area > 0 ? 1.0 : -1.0;
  for (int y = by0; y <= by1; ++y) {
    for (int x = bx0; x <= bx1; ++x) {
      const double e0 = s * ((b.x() - a.x()) * (y - a.y()) - (b.y() - a.y()) * (x - a.x()));
      const double e1 = s * ((c.x() - b.x()) * (y - b.y()) - (c.y() - b.y()) * (x - b.x()));
      const double e2 = s * ((a.x() - c.x()) * (y - c.y()) - (a.y() - c.y()) * (x - c.x()));
      if (e0 >= 0 && e1 >= 0 && e2 >= 0)
        cover_[static_cast<std::size_t>(y - y0) * static_cast<std::size_t>(w) + static_cast<std::size_t>(x - x0)] = 1;
    }
  }
}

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

namespace {
// The legs' share of the stature in the default body (thigh + shin; the
// body's proportions do not depend on its height).
double default_leg_share() {
  const body::BodyShape s = body::default_body_shape(1.0);
  return s.segment[body::kThighL].length + s.segment[body::kShinL].length;
}
}  // namespace

body::BodyShape performer_shape(const PerformerBuild& b) {
  const double height = b.stature_m / (1.0 + default_leg_share() * (b.leg_scale - 1.0));
  return scaled_shape(height, b.arm_scale, b.leg_scale, b.girth_scale);
}

Status check_performer_build(const PerformerBuild& b) {
  const auto out = [](const char* field, double v, double lo, double hi) {
    return make_error("performer", field,
                      std::to_string(v) + " is outside " + std::to_string(lo) + ".." + std::to_string(hi));
  };
  if (!(b.stature_m >= kMinStatureM && b.stature_m <= kMaxStatureM))
    return out("stature_m", b.stature_m, kMinStatureM, kMaxStatureM);
  if (!(b.arm_scale >= kMinLimbScale && b.arm_scale <= kMaxLimbScale))
    return out("arm_scale", b.arm_scale, kMinLimbScale, kMaxLimbScale);
  if (!(b.leg_scale >= kMinLimbScale && b.leg_scale <= kMaxLimbScale))
    return out("leg_scale", b.leg_scale, kMinLimbScale, kMaxLimbScale);
  if (!(b.girth_scale >= kMinGirthScale && b.girth_scale <= kMaxGirthScale))
    return out("girth_scale", b.girth_scale, kMinGirthScale, kMaxGirthScale);
  return {};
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
  // The search's coordinates: stature, arm, leg and girth scales. A leg
  // change at the same stature shortens the trunk: height and leg length
  // trade along a valley that single-axis steps in (height, leg) cross
  // badly: they stopped half-way (1.98 m performer: height 1.068, legs
  // 1.06 instead of 1.10, 1.00).
  double p[4] = {1.0, 1.0, 1.0, 1.0};
  const double leg_share = default_leg_share();
  const auto height_scale_of = [&](const double* x) { return x[0] / (1.0 + leg_share * (x[2] - 1.0)); };
  const auto build_of = [&](const double* x) {
    return PerformerBuild{nominal_height_m * x[0], x[1], x[2], x[3]};
  };
  const auto shape_of = [&](const double* x) { return performer_shape(build_of(x)); };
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
  std::vector<Eigen::AlignedBox3f> boxes(n);
  for (int i = 0; i < n; ++i)
    for (const auto& v : frames.frames[i]) boxes[i].extend(v);
  const auto select_frame = [&](int i) {
    if (!silhouettes) return;
    Eigen::AlignedBox3f box = boxes[i];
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
  // Objective after re-fitting every frame's pose by D: the silhouettes'
  // disagreement when there are silhouettes, else the mean per-voxel D.
  std::unique_ptr<SilhouetteAgreement> agreement;
  if (silhouettes) agreement = std::make_unique<SilhouetteAgreement>(frames.cameras, frames.cameras_enabled);
  const auto objective = [&](const double* x, std::vector<body::Pose>& fitted) {
    const body::BodyShape shape = shape_of(x);
    if (!fitter.set_shape(shape)) return 1e300;
    if (agreement) agreement->set_shape(shape);
    double total = 0;
    long mismatched = 0, foreground = 0;
    for (int i = 0; i < n; ++i) {
      select_frame(i);
      fitted[i] = poses[i];
      fitter.fit_stage(PoseFitter::Stage::kObe, frames.frames[i], fitted[i], 8);
      if (agreement)
        agreement->add_frame(fitted[i], frames.masks[i], boxes[i], mismatched, foreground);
      else
        total += fitter.cost(PoseFitter::Stage::kObe, frames.frames[i], fitted[i]);
    }
    if (agreement) return static_cast<double>(mismatched) / static_cast<double>(std::max(1L, foreground));
    return total / static_cast<double>(voxel_total);
  };
  std::vector<body::Pose> trial_poses(n);
  double best = objective(p, trial_poses);
  poses = trial_poses;
  const double lo[4] = {std::max(0.8, kMinStatureM / nominal_height_m), kMinLimbScale, kMinLimbScale, kMinGirthScale};
  const double hi[4] = {std::min(1.25, kMaxStatureM / nominal_height_m), kMaxLimbScale, kMaxLimbScale, kMaxGirthScale};
  double step[4] = {0.06, 0.06, 0.06, 0.08};
  for (int round = 0; round < 40; ++round) {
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
  e.height_scale = height_scale_of(p);
  e.arm_scale = p[1];
  e.leg_scale = p[2];
  e.girth_scale = p[3];
  e.shape = shape_of(p);
  e.build = build_of(p);
  e.cost = best;
  return e;
}

}  // namespace hullcap::fit
