// Posture recovery: the distance function of the paper's section 4, its
// Levenberg-Marquardt and gradient minimisers, initialisation and tracking.
// See fit.hpp for the contract and docs/fitting.md for the design.

#include "hullcap/core/fit.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <numbers>

#include "fit_workspace.hpp"

namespace hullcap::fit {

using body::kDofs;
using body::kSegments;
using body::Pose;
using Eigen::Matrix3d;
using Eigen::Vector3d;
using Stage = PoseFitter::Stage;
using Hessian = Eigen::Matrix<double, kDofs, kDofs>;

std::array<double, kSegments> default_segment_weights() {
  // Relative weights w_j, pelvis .. foot_r. Small parts count more so that
  // a forearm's few voxels are not outvoted by the trunk's many (section 4);
  // see docs/fitting.md for how they were chosen.
  return {1.0, 1.0, 1.5,   // pelvis, trunk, head
          2.0, 3.0, 4.0,   // upper arm, forearm, hand (left)
          2.0, 3.0, 4.0,   // right
          1.5, 2.0, 3.0,   // thigh, shin, foot (left)
          1.5, 2.0, 3.0};  // right
}

namespace {

constexpr double kPi = std::numbers::pi;

bool wraps(int k) {
  const body::DofInfo& d = body::kDofTable[k];
  return d.unit == body::DofUnit::kRadian && d.max - d.min >= 2 * kPi - 1e-9;
}

void prepare(FitWorkspace& ws, const Pose& pose, bool with_twists) {
  body::forward_kinematics(ws.shape, pose, ws.skeleton);
  for (int s = 0; s < kSegments; ++s) {
    const Eigen::Isometry3d& t = ws.skeleton.world_T_segment[s];
    ws.segment_R_world[s] = t.linear().transpose();
    ws.segment_t[s] = t.translation();
    ws.obe_centre_world[s] = t * ws.obe[s].center_local;
  }
  if (with_twists) {
    if (ws.numeric_twists) {
      numeric_twists(ws.shape, pose, ws.twist_v, ws.twist_w);
    } else {
      analytic_twists(ws.shape, pose, ws.skeleton, ws.twist_v, ws.twist_w);
    }
  }
}

// Signed distance from world point c to segment s; gradient in world frame.
inline double segment_distance(const FitWorkspace& ws, Stage stage, int s, const Vector3d& c, Vector3d* grad_world) {
  const Vector3d p = ws.segment_R_world[s] * (c - ws.segment_t[s]);
  Vector3d g;
  double d;
  if (stage == Stage::kMesh && ws.tables_built && ws.tables[s].sample(p, d, grad_world ? &g : nullptr)) {
    // mesh distance from the table
  } else {
    d = ellipsoid_distance(p - ws.obe[s].center_local, ws.obe[s].semi_axes, grad_world ? &g : nullptr);
  }
  if (grad_world) *grad_world = ws.segment_R_world[s].transpose() * g;
  return d;
}

// Closest segment (smallest signed distance) of voxel c.
inline int closest_segment(const FitWorkspace& ws, Stage stage, const Vector3d& c, double& best_d) {
  best_d = 1e300;
  int best = 0;
  for (int s = 0; s < kSegments; ++s) {
    const double lower = (c - ws.obe_centre_world[s]).norm() - ws.cull_radius[s];
    if (lower > best_d) continue;
    const double d = segment_distance(ws, stage, s, c, nullptr);
    if (d < best_d) {
      best_d = d;
      best = s;
    }
  }
  return best;
}

inline double residual_scale(const FitWorkspace& ws, int s, double d) {
  return ws.sqrt_weight[s] * (d < 0 ? ws.config.inside_weight : 1.0);
}

int used_count(const FitWorkspace& ws, std::span<const Eigen::Vector3f> voxels) {
  return std::min<int>(static_cast<int>(voxels.size()), ws.config.max_voxels);
}
// Voxel i of the used subset (a uniform stride when over capacity).
inline Vector3d voxel_at(std::span<const Eigen::Vector3f> voxels, int i, int used) {
  const std::size_t n = voxels.size();
  const std::size_t idx = used == static_cast<int>(n) ? static_cast<std::size_t>(i)
                                                      : static_cast<std::size_t>(i) * n / static_cast<std::size_t>(used);
  return voxels[idx].cast<double>();
}

// D at a pose, re-assigning every voxel; fills ws.assignment / ws.distance.
double evaluate_cost(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose) {
  prepare(ws, pose, false);
  const int n = used_count(ws, voxels);
  double cost = 0;
  for (int i = 0; i < n; ++i) {
    double d;
    const int s = closest_segment(ws, stage, voxel_at(voxels, i, n), d);
    ws.assignment[i] = static_cast<std::uint8_t>(s);
    ws.distance[i] = static_cast<float>(d);
    const double r = residual_scale(ws, s, d) * d;
    cost += r * r;
  }
  return cost;
}

// Normal equations at a pose. Each residual's Jacobian row factors as
// phi_i^T S_k with phi_i = -scale [grad; c x grad] (6) and S_k = [v_k; w_k]
// the twist of DOF k, so per segment only the 6x6 sum of phi phi^T (and the
// 6-vector sum of phi r) is accumulated, then mapped onto the segment's DOF
// chain. `reuse` keeps the assignment of the last evaluate_cost() at `pose`.
double assemble(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose, Hessian& h,
                Eigen::Matrix<double, kDofs, 1>& g, bool reuse) {
  prepare(ws, pose, true);
  using Mat6 = Eigen::Matrix<double, 6, 6>;
  using Vec6 = Eigen::Matrix<double, 6, 1>;
  std::array<Mat6, kSegments> a;
  std::array<Vec6, kSegments> b;
  for (int s = 0; s < kSegments; ++s) {
    a[s].setZero();
    b[s].setZero();
  }
  const int n = used_count(ws, voxels);
  double cost = 0;
  for (int i = 0; i < n; ++i) {
    const Vector3d c = voxel_at(voxels, i, n);
    int s;
    if (reuse) {
      s = ws.assignment[i];
    } else {
      double dmin;
      s = closest_segment(ws, stage, c, dmin);
      ws.assignment[i] = static_cast<std::uint8_t>(s);
    }
    Vector3d grad;
    const double d = segment_distance(ws, stage, s, c, &grad);
    ws.distance[i] = static_cast<float>(d);
    const double scale = residual_scale(ws, s, d);
    const double r = scale * d;
    cost += r * r;
    Vec6 phi;
    phi.head<3>() = -scale * grad;
    phi.tail<3>() = -scale * c.cross(grad);
    a[s].selfadjointView<Eigen::Lower>().rankUpdate(phi);
    b[s] += phi * r;
  }
  h.setZero();
  g.setZero();
  for (int s = 0; s < kSegments; ++s) {
    const int len = ws.chain_length[s];
    const auto& chain = ws.chain[s];
    const Mat6 full = a[s].selfadjointView<Eigen::Lower>();
    Eigen::Matrix<double, 6, kDofs> twists;
    for (int x = 0; x < len; ++x) {
      twists.col(x).head<3>() = ws.twist_v[chain[x]];
      twists.col(x).tail<3>() = ws.twist_w[chain[x]];
    }
    for (int x = 0; x < len; ++x) {
      const Vec6 at = full * twists.col(x);
      g[chain[x]] += twists.col(x).dot(b[s]);
      for (int y = 0; y <= x; ++y) {
        const double v = twists.col(y).dot(at);
        h(chain[x], chain[y]) += v;
        if (y != x) h(chain[y], chain[x]) += v;
      }
    }
  }
  return cost;
}

void clamp_pose(Pose& q) { body::clamp_to_bounds(q); }

bool at_lower(const Pose& q, int k) { return !wraps(k) && q[k] <= body::kDofTable[k].min + 1e-12; }
bool at_upper(const Pose& q, int k) { return !wraps(k) && q[k] >= body::kDofTable[k].max - 1e-12; }

// Projected Levenberg-Marquardt. Returns iterations run.
int run_lm(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, Pose& q, int iterations,
           const std::array<bool, kDofs>* mask) {
  Hessian h;
  Eigen::Matrix<double, kDofs, 1> g;
  double lambda = 1e-3;
  int it = 0;
  clamp_pose(q);
  for (; it < iterations; ++it) {
    const double cost = assemble(ws, stage, voxels, q, h, g, it > 0);
    if (cost <= 0) break;
    std::array<bool, kDofs> free{};
    for (int k = 0; k < kDofs; ++k) {
      bool f = mask ? (*mask)[k] : true;
      if (h(k, k) <= 1e-14) f = false;
      // Active set: a DOF on a bound whose descent direction leaves it stays.
      if (at_lower(q, k) && g[k] > 0) f = false;
      if (at_upper(q, k) && g[k] < 0) f = false;
      free[k] = f;
    }
    bool accepted = false;
    double new_cost = cost;
    for (int attempt = 0; attempt < 6 && !accepted; ++attempt) {
      Hessian a = h;
      Eigen::Matrix<double, kDofs, 1> b = -g;
      for (int k = 0; k < kDofs; ++k) {
        if (!free[k]) {
          a.row(k).setZero();
          a.col(k).setZero();
          a(k, k) = 1;
          b[k] = 0;
        } else {
          a(k, k) += lambda * (h(k, k) + 1e-9);
        }
      }
      const Eigen::Matrix<double, kDofs, 1> delta = a.ldlt().solve(b);
      Pose trial = q + delta;
      clamp_pose(trial);
      new_cost = evaluate_cost(ws, stage, voxels, trial);
      if (std::isfinite(new_cost) && new_cost < cost) {
        q = trial;
        accepted = true;
        lambda = std::max(1e-7, lambda / 3);
      } else {
        lambda *= 8;
      }
    }
    if (!accepted) {
      ++it;
      break;
    }
    if (cost - new_cost < ws.config.stop_relative_delta * cost) {
      ++it;
      break;
    }
  }
  return it;
}

// The paper's reference: gradient descent (diagonally scaled, projected on
// the bounds, backtracking step), stopped when the change of D is small.
int run_gradient(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, Pose& q, int iterations,
                 const std::array<bool, kDofs>* mask) {
  Hessian h;
  Eigen::Matrix<double, kDofs, 1> g;
  double step = 1.0;
  int it = 0;
  clamp_pose(q);
  for (; it < iterations; ++it) {
    const double cost = assemble(ws, stage, voxels, q, h, g, it > 0);
    if (cost <= 0) break;
    Eigen::Matrix<double, kDofs, 1> dir;
    for (int k = 0; k < kDofs; ++k) {
      const bool f = mask ? (*mask)[k] : true;
      dir[k] = f && h(k, k) > 1e-14 ? -g[k] / h(k, k) : 0.0;
    }
    bool accepted = false;
    double new_cost = cost;
    for (int attempt = 0; attempt < 8; ++attempt) {
      Pose trial = q + step * 0.25 * dir;
      clamp_pose(trial);
      new_cost = evaluate_cost(ws, stage, voxels, trial);
      if (new_cost < cost) {
        q = trial;
        accepted = true;
        step = std::min(1.0, step * 1.5);
        break;
      }
      step *= 0.5;
    }
    if (!accepted || cost - new_cost < ws.config.stop_relative_delta * cost) {
      ++it;
      break;
    }
  }
  return it;
}

}  // namespace

// ------------------------------------------------------------- PoseFitter

PoseFitter::PoseFitter() = default;
PoseFitter::~PoseFitter() = default;

const FitConfig& PoseFitter::config() const { return ws_->config; }
const body::BodyShape& PoseFitter::shape() const { return ws_->shape; }

Status PoseFitter::init(const body::BodyShape& shape, const FitConfig& config) {
  if (config.max_voxels < 1) return make_error("fit", "max_voxels", "must be at least 1");
  if (config.obe_iterations < 0 || config.mesh_iterations < 0 || config.init_iterations < 1)
    return make_error("fit", "iterations", "must not be negative");
  if (config.init_headings < 1) return make_error("fit", "init_headings", "must be at least 1");
  if (!(config.inside_weight >= 0)) return make_error("fit", "inside_weight", "must not be negative");
  for (int s = 0; s < kSegments; ++s)
    if (!(config.segment_weights[s] > 0))
      return make_error("fit", "segment_weights", "every weight must be positive");
  if (!(config.mesh_table_cell_m > 0.002) || !(config.mesh_table_margin_m >= 0))
    return make_error("fit", "mesh_table_cell_m", "must be above 2 mm");
  auto ws = std::make_unique<FitWorkspace>();
  ws->config = config;
  ws->mesh = std::make_unique<body::BodyMesh>();
  ws->assignment.assign(static_cast<std::size_t>(config.max_voxels), 0);
  ws->distance.assign(static_cast<std::size_t>(config.max_voxels), 0.0f);
  for (int s = 0; s < kSegments; ++s) ws->sqrt_weight[s] = std::sqrt(config.segment_weights[s]);
  // DOF chains: the DOFs of a segment and of all its ancestors.
  for (int s = 0; s < kSegments; ++s) {
    int len = 0;
    for (int k = 0; k < kDofs; ++k) {
      int a = s;
      while (a >= 0 && a != body::kDofTable[k].segment) a = body::kParent[a];
      if (a >= 0) ws->chain[s][len++] = static_cast<std::int8_t>(k);
    }
    ws->chain_length[s] = len;
  }
  ws_ = std::move(ws);
  return set_shape(shape);
}

Status PoseFitter::set_shape(const body::BodyShape& shape) {
  if (!ws_) return make_error("fit", "", "set_shape before init");
  for (int s = 0; s < kSegments; ++s)
    if (!(shape.segment[s].length > 0) || !(shape.segment[s].width > 0) || !(shape.segment[s].depth > 0))
      return make_error("fit", "shape", "every segment needs a positive length, width and depth");
  FitWorkspace& ws = *ws_;
  ws.shape = shape;
  body::build_mesh(shape, *ws.mesh);
  if (ws.mesh->vertex_count == 0) return make_error("fit", "shape", "the shape builds no mesh");
  ws.obe = body::bounding_ellipsoids(*ws.mesh);
  for (int s = 0; s < kSegments; ++s) ws.cull_radius[s] = ws.obe[s].semi_axes.norm() + 1e-3;
  ws.tables_built = false;
  if (ws.config.mode == FitMode::kFull) {
    for (int s = 0; s < kSegments; ++s)
      build_distance_table(*ws.mesh, s, ws.config.mesh_table_cell_m, ws.config.mesh_table_margin_m, ws.tables[s]);
    ws.tables_built = true;
  }
  // The analytic twists encode body_model.hpp's rotation orders: check them
  // against forward kinematics once, fall back to numeric ones on mismatch.
  Pose probe;
  for (int k = 0; k < kDofs; ++k) probe[k] = 0.1 + 0.37 * std::sin(1.7 * k + 0.3);
  body::Skeleton sk;
  body::forward_kinematics(shape, probe, sk);
  std::array<Vector3d, kDofs> va, wa, vn, wn;
  analytic_twists(shape, probe, sk, va, wa);
  numeric_twists(shape, probe, vn, wn);
  double worst = 0;
  for (int k = 0; k < kDofs; ++k) worst = std::max({worst, (va[k] - vn[k]).norm(), (wa[k] - wn[k]).norm()});
  ws.numeric_twists = worst > 1e-5;
  return {};
}

int PoseFitter::fit_stage(Stage stage, std::span<const Eigen::Vector3f> voxels, Pose& pose, int iterations,
                          const std::array<bool, kDofs>* dof_mask) {
  if (!ws_ || voxels.empty() || iterations <= 0) return 0;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  if (ws_->config.optimizer == Optimizer::kGradient)
    return run_gradient(*ws_, stage, voxels, pose, iterations, dof_mask);
  return run_lm(*ws_, stage, voxels, pose, iterations, dof_mask);
}

double PoseFitter::cost(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose) {
  if (!ws_) return 0;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  return evaluate_cost(*ws_, stage, voxels, pose);
}

void PoseFitter::evaluate(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose, FitReport& report) {
  report.voxels_per_segment.fill(0);
  report.voxels_used = 0;
  report.cost = 0;
  report.rms_m = 0;
  report.coverage = 0;
  if (!ws_ || voxels.empty()) return;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  FitWorkspace& ws = *ws_;
  report.cost = evaluate_cost(ws, stage, voxels, pose);
  const int n = used_count(ws, voxels);
  double sq = 0;
  int covered = 0;
  for (int i = 0; i < n; ++i) {
    const double d = ws.distance[i];
    if (d > 0) sq += d * d;
    if (d < ws.config.coverage_radius_m) ++covered;
    ++report.voxels_per_segment[ws.assignment[i]];
  }
  report.voxels_used = n;
  report.rms_m = std::sqrt(sq / n);
  report.coverage = static_cast<double>(covered) / n;
}

Status PoseFitter::fit(std::span<const Eigen::Vector3f> voxels, const Pose& start, Pose& out, FitReport& report) {
  if (!ws_) return make_error("fit", "", "fit before init");
  report = FitReport{};
  out = start;
  clamp_pose(out);
  if (voxels.empty()) {
    report.lost = true;
    return {};
  }
  const FitConfig& cfg = ws_->config;
  const bool full = cfg.mode == FitMode::kFull && ws_->tables_built;
  int it = 0;
  if (cfg.optimizer == Optimizer::kGradient) {
    it += fit_stage(Stage::kObe, voxels, out, cfg.gradient_iterations);
    if (full) it += fit_stage(Stage::kMesh, voxels, out, cfg.gradient_iterations);
  } else {
    it += fit_stage(Stage::kObe, voxels, out, full ? cfg.full_mode_obe_iterations : cfg.obe_iterations);
    if (full) it += fit_stage(Stage::kMesh, voxels, out, cfg.mesh_iterations);
  }
  evaluate(full ? Stage::kMesh : Stage::kObe, voxels, out, report);
  report.iterations = it;
  report.lost = report.rms_m > cfg.loss_rms_m || report.coverage < cfg.loss_min_coverage;
  return {};
}

int PoseFitter::residuals_at(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& assignment_pose,
                             const Pose& pose, Eigen::VectorXd& residuals) {
  if (!ws_) return 0;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  FitWorkspace& ws = *ws_;
  evaluate_cost(ws, stage, voxels, assignment_pose);
  const int n = used_count(ws, voxels);
  prepare(ws, pose, false);
  residuals.resize(n);
  for (int i = 0; i < n; ++i) {
    const int s = ws.assignment[i];
    const double d = segment_distance(ws, stage, s, voxel_at(voxels, i, n), nullptr);
    // The inside/outside factor is that of the assignment pose (fixed).
    residuals[i] = residual_scale(ws, s, ws.distance[i]) * d;
  }
  return n;
}

int PoseFitter::residuals_and_jacobian(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose,
                                       Eigen::VectorXd& residuals, Eigen::MatrixXd& jacobian) {
  if (!ws_) return 0;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  FitWorkspace& ws = *ws_;
  evaluate_cost(ws, stage, voxels, pose);
  prepare(ws, pose, true);
  const int n = used_count(ws, voxels);
  residuals.resize(n);
  jacobian.setZero(n, kDofs);
  for (int i = 0; i < n; ++i) {
    const Vector3d c = voxel_at(voxels, i, n);
    const int s = ws.assignment[i];
    Vector3d grad;
    const double d = segment_distance(ws, stage, s, c, &grad);
    const double scale = residual_scale(ws, s, d);
    residuals[i] = scale * d;
    const Vector3d cxg = c.cross(grad);
    for (int a = 0; a < ws.chain_length[s]; ++a) {
      const int k = ws.chain[s][a];
      jacobian(i, k) = -scale * (grad.dot(ws.twist_v[k]) + cxg.dot(ws.twist_w[k]));
    }
  }
  return n;
}

Status PoseFitter::initialize(std::span<const Eigen::Vector3f> voxels, Pose& out, FitReport& report) {
  if (!ws_) return make_error("fit", "", "initialize before init");
  report = FitReport{};
  if (voxels.empty()) {
    out = body::rest_pose(ws_->shape);
    report.lost = true;
    return {};
  }
  const FitConfig& cfg = ws_->config;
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

  double best_cost = 1e300;
  Pose best = body::rest_pose(ws_->shape, centroid.x(), centroid.y());
  int iterations = 0;
  for (int h = 0; h < cfg.init_headings; ++h) {
    Pose q = body::rest_pose(ws_->shape, centroid.x(), centroid.y());
    q[body::kRootZ] = root_z;
    q[body::kPelvisRotation] = -kPi + 2 * kPi * (h + 0.5) / cfg.init_headings;
    // Arms slightly away from the body so that they can find their voxels.
    q[body::kShoulderLAbduction] = q[body::kShoulderRAbduction] = 0.25;
    iterations += run_lm(*ws_, Stage::kObe, voxels, q, 6, &torso);
    iterations += run_lm(*ws_, Stage::kObe, voxels, q, cfg.init_iterations, nullptr);
    const double c = evaluate_cost(*ws_, Stage::kObe, voxels, q);
    if (c < best_cost) {
      best_cost = c;
      best = q;
    }
  }
  const bool full = cfg.mode == FitMode::kFull && ws_->tables_built;
  if (full) iterations += run_lm(*ws_, Stage::kMesh, voxels, best, cfg.mesh_iterations * 2, nullptr);
  out = best;
  evaluate(full ? Stage::kMesh : Stage::kObe, voxels, out, report);
  report.iterations = iterations;
  report.initialized = true;
  report.lost = report.rms_m > cfg.loss_rms_m || report.coverage < cfg.loss_min_coverage;
  return {};
}

// --------------------------------------------------------- PostureTracker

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
  previous_ = out;
  have_previous_ = true;
  if (report.initialized) have_velocity_ = false;
  return {};
}

}  // namespace hullcap::fit
