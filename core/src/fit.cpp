// Posture recovery: the distance function of the paper's section 4, its
// Levenberg-Marquardt and gradient minimisers (initialisation and tracking:
// fit_tracking.cpp). See fit.hpp for the contract and docs/fitting.md for the design.

#include "hullcap/core/fit.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <numbers>

#include "fit_stages.hpp"
#include "fit_workspace.hpp"

namespace hullcap::fit {

using body::kDofs;
using body::kSegments;
using body::Pose;
using Eigen::Matrix3d;
using Eigen::Vector3d;
using Stage = PoseFitter::Stage;
using Hessian = Eigen::Matrix<double, kDofs, kDofs>;

// a += phi phi^T on the lower triangle (Eigen's rankUpdate is a generic,
// out-of-line product for a 6x6: this is 21 multiply-adds inline).
inline void rank_update_lower(Eigen::Matrix<double, 6, 6>& a, const Eigen::Matrix<double, 6, 1>& phi) {
  for (int col = 0; col < 6; ++col)
    for (int row = col; row < 6; ++row) a(row, col) += phi[row] * phi[col];
}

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

std::array<double, kSegments> default_silhouette_segment_scale() {
  // The trunk's ray ellipsoid passes through the median of the trunk mesh's
  // vertices (their median normalised radius in the OBE is 1.118 for the
  // default shape: the OBE, inscribed in the box of a boxy tube widest at
  // the chest, lies inside most of its surface). With the OBE itself the
  // true pose's rays at the chest and shoulders miss it and pull the trunk
  // forward, the pelvis back and the thighs with it, by 2-3 degrees per fit
  // from the true pose, which tracking accumulates to 4-8 degrees. The
  // limbs' caps are covered by their neighbours (scaling them was worse).
  // docs/fitting.md, "Angle errors, fourth session".
  std::array<double, kSegments> f;
  f.fill(1.0);
  f[body::kTrunk] = 1.12;
  return f;
}

namespace {

constexpr double kPi = std::numbers::pi;

bool wraps(int k) {
  const body::DofInfo& d = body::kDofTable[k];
  return d.unit == body::DofUnit::kRadian && d.max - d.min >= 2 * kPi - 1e-9;
}

bool model_silhouette_on(const FitWorkspace& ws);  // below, with the silhouette terms

void prepare(FitWorkspace& ws, const Pose& pose, bool with_twists) {
  body::forward_kinematics(ws.shape, pose, ws.skeleton);
  for (int s = 0; s < kSegments; ++s) {
    const Eigen::Isometry3d& t = ws.skeleton.world_T_segment[s];
    ws.segment_R_world[s] = t.linear().transpose();
    ws.segment_t[s] = t.translation();
    ws.obe_centre_world[s] = t * ws.obe[s].center_local;
    ws.cull_cx[s] = static_cast<float>(ws.obe_centre_world[s].x());
    ws.cull_cy[s] = static_cast<float>(ws.obe_centre_world[s].y());
    ws.cull_cz[s] = static_cast<float>(ws.obe_centre_world[s].z());
    // The kernel's p = R c + o in the OBE's centred frame.
    kernels::VoxelSegment& k = ws.voxel_kernel[s];
    const Matrix3d& r = ws.segment_R_world[s];
    const Vector3d o = -(r * ws.segment_t[s]) - ws.obe[s].center_local;
    for (int row = 0; row < 3; ++row) {
      for (int col = 0; col < 3; ++col) k.r[row * 3 + col] = static_cast<float>(r(row, col));
      k.o[row] = static_cast<float>(o[row]);
      k.inv_a[row] = static_cast<float>(ws.obe_inv_axes[s][row]);
    }
    k.min_axis = static_cast<float>(ws.obe_min_axis[s]);
    k.sqrt_w = static_cast<float>(ws.sqrt_weight[s]);
    for (int j = 0; j < 3; ++j) k.centre[j] = static_cast<float>(ws.obe_centre_world[s][j]);
    k.reach = static_cast<float>(ws.cull_radius[s]);
  }
  if ((ws.config.model_weight > 0 && ws.hull.valid) || model_silhouette_on(ws))
    body::pose_mesh(*ws.mesh, ws.skeleton, ws.vertices);
  if (ws.sil.active_count > 0 && ws.config.silhouette_weight > 0) silhouette_prepare(ws);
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
    d = ellipsoid_distance_inv(p - ws.obe[s].center_local, ws.obe_inv_axes[s], ws.obe_min_axis[s],
                               grad_world ? &g : nullptr);
  }
  if (grad_world) *grad_world = ws.segment_R_world[s].transpose() * g;
  return d;
}

// Closest segment (smallest signed distance) of voxel c. `guess` (the
// voxel's segment at the previous iteration) is tried first so that the
// bounding-sphere test rejects most other segments.
inline int closest_segment(const FitWorkspace& ws, Stage stage, const Vector3d& c, int guess, double& best_d) {
  int best = guess;
  best_d = segment_distance(ws, stage, guess, c, nullptr);
  // Vectorised pre-test of all 16 spheres in float against the guess's
  // distance, 1 mm looser than the exact test below (float rounding is far
  // below that): a superset of the segments the exact test keeps.
  using Array16f = Eigen::Array<float, 16, 1>;
  const Array16f dx = ws.cull_cx - static_cast<float>(c.x());
  const Array16f dy = ws.cull_cy - static_cast<float>(c.y());
  const Array16f dz = ws.cull_cz - static_cast<float>(c.z());
  const Array16f reach_f = (ws.cull_radius_f + static_cast<float>(best_d + 1e-3)).max(0.0f);
  const Array16f excess = dx * dx + dy * dy + dz * dz - reach_f * reach_f;
  for (int s = 0; s < kSegments; ++s) {
    if (s == guess || excess[s] > 0) continue;
    // d_s >= |c - centre_s| - R_s: skip when that bound exceeds best_d.
    const double reach = best_d + ws.cull_radius[s];
    if (reach <= 0 || (c - ws.obe_centre_world[s]).squaredNorm() > reach * reach) continue;
    const double d = segment_distance(ws, stage, s, c, nullptr);
    if (d < best_d) {
      best_d = d;
      best = s;
    }
  }
  return best;
}

// Partial fit: the best frozen segment of voxel i is known; only the moving
// segments can beat it.
inline int closest_segment_partial(const FitWorkspace& ws, Stage stage, const Vector3d& c, int i, double& best_d) {
  int best = ws.fixed_segment[i];
  best_d = ws.fixed_distance[i];
  for (int m = 0; m < ws.moving_count; ++m) {
    const int s = ws.moving_list[m];
    const double reach = best_d + ws.cull_radius[s];
    if (reach <= 0 || (c - ws.obe_centre_world[s]).squaredNorm() > reach * reach) continue;
    const double d = segment_distance(ws, stage, s, c, nullptr);
    if (d < best_d) {
      best_d = d;
      best = s;
    }
  }
  return best;
}

inline int assign_voxel(const FitWorkspace& ws, Stage stage, const Vector3d& c, int i, double& d) {
  return ws.partial ? closest_segment_partial(ws, stage, c, i, d) : closest_segment(ws, stage, c, ws.assignment[i], d);
}

inline double residual_scale(const FitWorkspace& ws, Stage stage, int s, double d) {
  if (d >= 0) return ws.sqrt_weight[s];
  return ws.sqrt_weight[s] * (stage == Stage::kMesh && ws.config.mesh_inside_weight > 0 ? ws.config.mesh_inside_weight
                                                                                        : ws.config.inside_weight);
}

// Robust data residual r = k d f(d), f = 1 / sqrt(1 + (d / sigma)^2);
// dr/dd = k f^3. Returns r, sets the derivative factor.
inline double voxel_sigma(const FitWorkspace& ws, Stage stage) {
  if (!ws.robust_active) return 0.0;
  return stage == Stage::kMesh && ws.config.mesh_robust_scale_m > 0 && !ws.mesh_wide_pass ? ws.config.mesh_robust_scale_m
                                                                     : ws.config.robust_scale_m;
}

inline double robust_residual(const FitWorkspace& ws, Stage stage, int s, double d, double& dr_dd) {
  const double k = residual_scale(ws, stage, s, d);
  const double sigma = voxel_sigma(ws, stage);
  if (sigma <= 0) {
    dr_dd = k;
    return k * d;
  }
  const double u = d / sigma;
  const double f = 1.0 / std::sqrt(1.0 + u * u);
  dr_dd = k * f * f * f;
  return k * d * f;
}

bool silhouette_on(const FitWorkspace& ws) { return ws.sil.active_count > 0 && ws.config.silhouette_weight > 0; }

// The model -> silhouette term (FitConfig::silhouette_model_weight).
// Its distance maps' plateau, in grid cells (set_silhouettes).
constexpr int kChamferPlateauCells = 16;
// Every how many mesh vertices the term tests, in this mode.
int model_vertex_stride(const FitConfig& c) {
  return std::max(1, c.mode == FitMode::kObe ? c.silhouette_model_obe_vertex_stride : c.silhouette_model_vertex_stride);
}
bool model_silhouette_on(const FitWorkspace& ws) {
  return ws.config.silhouette_model_weight > 0 && ws.sil.outside_cameras > 0;
}

// A world point in camera c's image, with the intermediate terms the
// term's gradient needs; false behind (or within 10 cm of) the camera.
struct ImagePoint {
  Vector3d pc;               // camera frame
  double iz, x, y, r2, radial;  // normalised, before distortion
  double px, py;             // pixels
};
bool project_point(const SilhouetteRays& r, int c, const Vector3d& p, ImagePoint& q) {
  const Intrinsics& k = r.intrinsics[c];
  q.pc = r.camera_R_world[c] * (p - r.centre[c]);
  if (q.pc.z() < 0.1) return false;
  q.iz = 1.0 / q.pc.z(), q.x = q.pc.x() * q.iz, q.y = q.pc.y() * q.iz;
  const double x = q.x, y = q.y, r2 = x * x + y * y;
  q.r2 = r2;
  q.radial = 1 + r2 * (k.k1 + r2 * (k.k2 + r2 * k.k3));
  const double xd = x * q.radial + 2 * k.p1 * x * y + k.p2 * (r2 + 2 * x * x);
  const double yd = y * q.radial + k.p1 * (r2 + 2 * y * y) + 2 * k.p2 * x * y;
  q.px = k.fx * xd + k.cx, q.py = k.fy * yd + k.cy;
  return true;
}

// The residual of world point p in camera c (metres at p's depth, weighted)
// and, with grad, its gradient in p; 0 when p projects within the tolerance
// of the silhouette, behind the camera or outside the image.
double model_silhouette_residual(const FitWorkspace& ws, int c, const Vector3d& p, Vector3d* grad) {
  const SilhouetteRays& r = ws.sil;
  const Intrinsics& k = r.intrinsics[c];
  const Eigen::Matrix3d& rot = r.camera_R_world[c];
  ImagePoint q;
  if (!project_point(r, c, p, q)) return 0.0;
  const Vector3d& pc = q.pc;
  const double iz = q.iz, x = q.x, y = q.y, r2 = q.r2, radial = q.radial, px = q.px, py = q.py;
  const int step = ws.config.silhouette_grid_px;
  const double u = (px - step / 2) / step, v = (py - step / 2) / step;
  const int cols = r.grid_cols[c], rows = r.grid_rows[c];
  if (!(u >= 0 && v >= 0 && u < cols - 1 && v < rows - 1)) return 0.0;
  const int iu = static_cast<int>(u), iv = static_cast<int>(v);
  const double fu = u - iu, fv = v - iv;
  const float* d = r.outside_px.data() + r.first[c] + iv * cols + iu;
  double d00, d10, d01, d11;
  if (iv >= r.outside_row_lo[c] && iv + 1 <= r.outside_row_hi[c] && iu >= r.outside_col_lo[c] &&
      iu + 1 <= r.outside_col_hi[c]) {
    d00 = d[0], d10 = d[1], d01 = d[cols], d11 = d[cols + 1];
  } else {  // at or beyond the window's edge: the cells outside it are at the plateau
    const auto at = [&](int col, int row, const float* p) {
      return row >= r.outside_row_lo[c] && row <= r.outside_row_hi[c] && col >= r.outside_col_lo[c] &&
                     col <= r.outside_col_hi[c]
                 ? double(*p)
                 : double(r.outside_plateau_px);
    };
    d00 = at(iu, iv, d), d10 = at(iu + 1, iv, d + 1), d01 = at(iu, iv + 1, d + cols), d11 = at(iu + 1, iv + 1, d + cols + 1);
  }
  const double dist = (1 - fv) * ((1 - fu) * d00 + fu * d10) + fv * ((1 - fu) * d01 + fu * d11);
  const double excess = dist - ws.config.silhouette_model_tolerance_px;
  if (excess <= 0) return 0.0;
  const double sw = std::sqrt(ws.config.silhouette_model_weight);
  const double metres_per_px = pc.z() / k.fx;
  // Robust: r = sw e / sqrt(1 + (e / sigma)^2) of the metric excess e.
  const double sigma = ws.config.silhouette_model_robust_m;
  const double e_m = excess * metres_per_px;
  const double robust = sigma > 0 ? 1.0 / std::sqrt(1.0 + (e_m / sigma) * (e_m / sigma)) : 1.0;
  const double dfactor = robust * robust * robust;  // d (e / sqrt(1 + e^2/s^2)) / de
  if (grad) {
    // d dist / d pixel (bilinear), d pixel / d (x, y) (distortion), d (x, y) / d pc, d pc / d p = rot.
    const double ddu = (1 - fv) * (d10 - d00) + fv * (d11 - d01), ddv = (1 - fu) * (d01 - d00) + fu * (d11 - d10);
    const double dpx = ddu / step, dpy = ddv / step;
    const double dradial = 2 * (k.k1 + r2 * (2 * k.k2 + 3 * r2 * k.k3));  // d radial / d r2
    const double dxd_dx = radial + x * dradial * x + 2 * k.p1 * y + 6 * k.p2 * x;
    const double dxd_dy = x * dradial * y + 2 * k.p1 * x + 2 * k.p2 * y;
    const double dyd_dx = y * dradial * x + 2 * k.p1 * x + 2 * k.p2 * y;
    const double dyd_dy = radial + y * dradial * y + 6 * k.p1 * y + 2 * k.p2 * x;
    const double gx = dpx * k.fx * dxd_dx + dpy * k.fy * dyd_dx;  // d dist / d x
    const double gy = dpx * k.fx * dxd_dy + dpy * k.fy * dyd_dy;  // d dist / d y
    const Vector3d ddist_dpc(gx * iz, gy * iz, -(gx * x + gy * y) * iz);
    // residual = sw * excess * z / fx
    const Vector3d dres_dpc = dfactor * sw / k.fx * (pc.z() * ddist_dpc + Vector3d(0, 0, excess));
    *grad = rot.transpose() * dres_dpc;
  }
  return sw * e_m * robust;
}

// A vertex's residual: the second largest over the cameras (with its
// gradient), so that one camera whose silhouette lost a part of the body
// (a hand against a background of its colour) does not push the true pose
// away; a limb where there is none is outside in two cameras or more.
double vertex_silhouette_residual(const FitWorkspace& ws, const Vector3d& p, Vector3d* grad) {
  double first = 0, second = 0;
  int first_camera = -1, second_camera = -1;
  // Most vertices are inside: once all but one camera said so, the second
  // largest is 0 whatever the last one says.
  int inside_left = ws.sil.outside_cameras - 1;
  for (int c = 0; c < ws.sil.cameras; ++c) {
    if (!ws.sil.outside_valid[c]) continue;
    const double r = model_silhouette_residual(ws, c, p, nullptr);
    if (r <= 0 && --inside_left <= 0) return 0.0;
    if (r > first) {
      second = first;
      second_camera = first_camera;
      first = r;
      first_camera = c;
    } else if (r > second) {
      second = r;
      second_camera = c;
    }
  }
  if (second_camera < 0 || second <= 0) return 0.0;
  return grad ? model_silhouette_residual(ws, second_camera, p, grad) : second;
}

// The mesh stage's rays test the meshes (FitConfig::silhouette_mesh_rays).
inline bool mesh_rays_on(const FitWorkspace& ws, Stage stage) {
  return stage == Stage::kMesh && ws.config.silhouette_mesh_rays && ws.sil.mesh_ready;
}
inline double ray_weight(const FitWorkspace& ws, Stage stage) {
  return mesh_rays_on(ws, stage) && ws.config.silhouette_mesh_weight > 0 ? ws.config.silhouette_mesh_weight
                                                                          : ws.config.silhouette_weight;
}

// Silhouette ray residual: sqrt(w) times the robust miss distance (0 when
// the ray hits the model). Sets d r / d score.
inline double ray_residual(const FitWorkspace& ws, Stage stage, double score, double& dr_ds) {
  if (score <= 0) {
    dr_ds = 0;
    return 0;
  }
  const double k = std::sqrt(ray_weight(ws, stage));
  const double sigma = ws.robust_active ? ws.config.silhouette_robust_m : 0.0;
  if (sigma <= 0) {
    dr_ds = k;
    return k * score;
  }
  const double u = score / sigma;
  const double f = 1.0 / std::sqrt(1.0 + u * u);
  dr_ds = k * f * f * f;
  return k * score * f;
}

inline double stage_ray_score(const FitWorkspace& ws, Stage stage, int slot, int s, Vector3d* grad, Vector3d* point) {
  return mesh_rays_on(ws, stage) ? mesh_ray_score(ws, slot, s, grad, point) : ray_score(ws, slot, s, grad, point);
}

// ---- the visual hull grid (model -> data term)

// Voxel spacing of the data: the smallest non-zero coordinate step between
// consecutive centres (carvers emit rows of the grid), else the configured one.
double estimate_spacing(std::span<const Eigen::Vector3f> voxels, double fallback) {
  double best = 1e300;
  const std::size_t n = std::min<std::size_t>(voxels.size(), 4096);
  for (std::size_t i = 1; i < n; ++i) {
    for (int k = 0; k < 3; ++k) {
      const double step = std::abs(static_cast<double>(voxels[i][k]) - voxels[i - 1][k]);
      if (step > 1e-4 && step < best) best = step;
    }
  }
  if (best > 0.004 && best < 0.5 && best < 1.6 * fallback && best > 0.4 * fallback) return best;
  if (best > 0.004 && best < 0.5 && best < 1e299) return best;
  return fallback;
}

// Every entry into the fitter with a frame's voxels starts here (so it also
// marks the kernels' float copy of the voxels stale).
void build_hull(FitWorkspace& ws, std::span<const Eigen::Vector3f> voxels) {
  ws.voxels_loaded = false;
  FitWorkspace::HullGrid& g = ws.hull;
  g.valid = false;
  if (ws.config.model_weight <= 0 || voxels.empty()) return;
  const double cell = estimate_spacing(voxels, ws.config.voxel_size_m);
  Eigen::Vector3d lo = voxels[0].cast<double>(), hi = lo;
  for (const Eigen::Vector3f& v : voxels) {
    lo = lo.cwiseMin(v.cast<double>());
    hi = hi.cwiseMax(v.cast<double>());
  }
  const int margin = 4;
  g.cell = cell;
  g.origin = lo - Eigen::Vector3d::Constant(margin * cell);
  g.nx = static_cast<int>(std::lround((hi.x() - lo.x()) / cell)) + 2 * margin + 1;
  g.ny = static_cast<int>(std::lround((hi.y() - lo.y()) / cell)) + 2 * margin + 1;
  g.nz = static_cast<int>(std::lround((hi.z() - lo.z()) / cell)) + 2 * margin + 1;
  const long cells = static_cast<long>(g.nx) * g.ny * g.nz;
  if (cells > static_cast<long>(g.distance.size())) return;  // over capacity: no model term this frame
  std::fill(g.state.begin(), g.state.begin() + cells, 0);
  const int sx = 1, sy = g.nx;
  const long sz = static_cast<long>(g.nx) * g.ny;
  for (const Eigen::Vector3f& v : voxels) {
    const Eigen::Vector3d q = (v.cast<double>() - g.origin) / cell;
    const int ix = static_cast<int>(std::lround(q.x())), iy = static_cast<int>(std::lround(q.y())),
              iz = static_cast<int>(std::lround(q.z()));
    g.state[ix + static_cast<long>(iy) * sy + iz * sz] = 1;
  }
  // Exterior: flood fill (6-neighbours) from the grid's border, which the
  // margin keeps clear of the hull. A shell of boundary voxels is closed for
  // 6-connected paths, so its inside stays unknown (= inside the hull).
  long head = 0, tail = 0;
  g.queue[tail++] = 0;
  g.state[0] = 2;
  while (head < tail) {
    const long c = g.queue[head++];
    const int ix = static_cast<int>(c % g.nx), iy = static_cast<int>((c / g.nx) % g.ny), iz = static_cast<int>(c / sz);
    const long nb[6] = {ix > 0 ? c - sx : -1,          ix + 1 < g.nx ? c + sx : -1, iy > 0 ? c - sy : -1,
                        iy + 1 < g.ny ? c + sy : -1,   iz > 0 ? c - sz : -1,         iz + 1 < g.nz ? c + sz : -1};
    for (long n : nb) {
      if (n < 0 || g.state[n] != 0) continue;
      g.state[n] = 2;
      g.queue[tail++] = static_cast<std::int32_t>(n);
    }
  }
  // Chamfer distance (26 neighbours, weights 1, sqrt 2, sqrt 3) to the hull.
  const float big = 1e9f;
  for (long c = 0; c < cells; ++c) g.distance[c] = g.state[c] == 2 ? big : 0.0f;
  const float w1 = static_cast<float>(cell), w2 = static_cast<float>(cell * std::sqrt(2.0)),
              w3 = static_cast<float>(cell * std::sqrt(3.0));
  for (int pass = 0; pass < 2; ++pass) {
    const int step = pass == 0 ? 1 : -1;
    const int z0 = pass == 0 ? 0 : g.nz - 1, y0 = pass == 0 ? 0 : g.ny - 1, x0 = pass == 0 ? 0 : g.nx - 1;
    for (int iz = z0; iz >= 0 && iz < g.nz; iz += step)
      for (int iy = y0; iy >= 0 && iy < g.ny; iy += step)
        for (int ix = x0; ix >= 0 && ix < g.nx; ix += step) {
          const long c = ix + static_cast<long>(iy) * sy + iz * sz;
          float d = g.distance[c];
          if (d == 0.0f) continue;
          // The 13 neighbours already visited in this pass direction.
          for (int dz = -1; dz <= 0; ++dz)
            for (int dy = -1; dy <= 1; ++dy)
              for (int dx = -1; dx <= 1; ++dx) {
                if (dz == 0 && (dy > 0 || (dy == 0 && dx >= 0))) continue;
                const int jx = ix + step * dx, jy = iy + step * dy, jz = iz + step * dz;
                if (jx < 0 || jy < 0 || jz < 0 || jx >= g.nx || jy >= g.ny || jz >= g.nz) continue;
                const int order = (dx != 0) + (dy != 0) + (dz != 0);
                const float w = order == 1 ? w1 : order == 2 ? w2 : w3;
                d = std::min(d, g.distance[jx + static_cast<long>(jy) * sy + jz * sz] + w);
              }
          g.distance[c] = d;
        }
  }
  g.valid = true;
}

// Distance outside the hull at p (0 inside), trilinear, with its gradient.
inline double hull_distance(const FitWorkspace& ws, const Vector3d& p, Vector3d* grad) {
  const FitWorkspace::HullGrid& g = ws.hull;
  Vector3d q = (p - g.origin) / g.cell;
  const Vector3d lim(g.nx - 1.000001, g.ny - 1.000001, g.nz - 1.000001);
  const Vector3d qc = q.cwiseMax(Vector3d::Zero()).cwiseMin(lim);
  const Vector3d outside = (q - qc) * g.cell;  // beyond the grid: add the straight distance
  const int ix = static_cast<int>(qc.x()), iy = static_cast<int>(qc.y()), iz = static_cast<int>(qc.z());
  const double fx = qc.x() - ix, fy = qc.y() - iy, fz = qc.z() - iz;
  const long sy = g.nx, sz = static_cast<long>(g.nx) * g.ny;
  const long i0 = ix + iy * sy + iz * sz;
  const float* v = g.distance.data();
  const double c000 = v[i0], c100 = v[i0 + 1], c010 = v[i0 + sy], c110 = v[i0 + 1 + sy];
  const double c001 = v[i0 + sz], c101 = v[i0 + 1 + sz], c011 = v[i0 + sy + sz], c111 = v[i0 + 1 + sy + sz];
  const double c00 = c000 + fx * (c100 - c000), c10 = c010 + fx * (c110 - c010);
  const double c01 = c001 + fx * (c101 - c001), c11 = c011 + fx * (c111 - c011);
  const double c0 = c00 + fy * (c10 - c00), c1 = c01 + fy * (c11 - c01);
  // One cell of tolerance: the grid marks voxel centres, which lie up to
  // half a voxel inside the hull's surface, and trilinear reads ramp over a cell.
  double d = c0 + fz * (c1 - c0) - g.cell;
  const double out = outside.norm();
  if (d + out <= 0) {
    if (grad) grad->setZero();
    return 0.0;
  }
  if (d < 0) d = 0;
  if (grad) {
    if (out > 0) {
      *grad = outside / out;
    } else {
      const double dz = c1 - c0;
      const double dy = (1 - fz) * (c10 - c00) + fz * (c11 - c01);
      const double dx = (1 - fz) * ((1 - fy) * (c100 - c000) + fy * (c110 - c010)) +
                        fz * ((1 - fy) * (c101 - c001) + fy * (c111 - c011));
      *grad = Vector3d(dx, dy, dz) / g.cell;
    }
  }
  return d + out;
}

bool model_term_on(const FitWorkspace& ws) { return ws.config.model_weight > 0 && ws.hull.valid; }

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

// The used voxels as float arrays for the kernels, once per call into the
// fitter (entries clear `voxels_loaded`: the caller's buffer may hold
// another frame by the next call).
void load_voxels(FitWorkspace& ws, std::span<const Eigen::Vector3f> voxels) {
  if (ws.voxels_loaded && ws.voxels_source == voxels.data() && ws.voxels_source_size == voxels.size()) return;
  const int n = used_count(ws, voxels);
  const std::size_t total = voxels.size();
  for (int i = 0; i < n; ++i) {
    const std::size_t idx = n == static_cast<int>(total) ? static_cast<std::size_t>(i)
                                                        : static_cast<std::size_t>(i) * total / static_cast<std::size_t>(n);
    ws.vx[i] = voxels[idx].x();
    ws.vy[i] = voxels[idx].y();
    ws.vz[i] = voxels[idx].z();
  }
  for (int i = n; i < n + kernels::kPad; ++i) ws.vx[i] = ws.vy[i] = ws.vz[i] = 0.0f;
  ws.voxels_used = n;
  ws.voxels_source = voxels.data();
  ws.voxels_source_size = voxels.size();
  ws.voxels_loaded = true;
}

float inverse_or_zero(double sigma) { return sigma > 0 ? static_cast<float>(1.0 / sigma) : 0.0f; }

// The voxel term of D in the OBE stage (vectorised): every voxel assigned
// to the segment with the smallest distance; in a partial fit only the
// moving segments are tested against the best frozen one.
double voxel_cost_obe(FitWorkspace& ws) {
  kernels::VoxelCost p;
  p.seg = ws.voxel_kernel.data();
  p.inside_weight = static_cast<float>(ws.config.inside_weight);
  p.inv_sigma = ws.robust_active ? inverse_or_zero(ws.config.robust_scale_m) : 0.0f;
  if (ws.partial) {
    p.list = ws.moving_list.data();
    p.count = ws.moving_count;
    return ws.kern->assign_voxels(p, ws.vx.data(), ws.vy.data(), ws.vz.data(), ws.voxels_used, nullptr,
                                  ws.fixed_distance_f.data(), ws.fixed_segment.data(), ws.distance.data(),
                                  ws.assignment.data());
  }
  p.list = ws.all_segments.data();
  p.count = kSegments;
  return ws.kern->assign_voxels(p, ws.vx.data(), ws.vy.data(), ws.vz.data(), ws.voxels_used, ws.assignment.data(),
                                nullptr, nullptr, ws.distance.data(), ws.assignment.data());
}

// The silhouette term of D (vectorised, both stages: the rays always test
// the OBEs), camera by camera; in a partial fit against the best frozen
// segment. `list` / `count`: the segments tested; init: the start scores.
double ray_cost(FitWorkspace& ws, const std::int8_t* list, int count, const float* init_score,
                const std::uint8_t* init_segment, float* out_score, std::uint8_t* out_segment) {
  SilhouetteRays& sil = ws.sil;
  sil.mesh_cache_valid = false;
  kernels::RayCost p;
  p.list = list;
  p.count = count;
  p.sqrt_weight = static_cast<float>(std::sqrt(ws.config.silhouette_weight));
  p.inv_sigma = ws.robust_active ? inverse_or_zero(ws.config.silhouette_robust_m) : 0.0f;
  // In camera order: a camera's last block writes into the next camera's
  // first slots (padding), which that camera then overwrites.
  for (int c = 0; c < sil.cameras; ++c) {
    const int b = sil.camera_begin[c], n = sil.camera_begin[c + 1] - b;
    if (n <= 0) continue;
    p.seg = sil.kernel[c].data();
    ws.kern->assign_rays(p, sil.ray_x.data() + b, sil.ray_y.data() + b, n, init_score ? init_score + b : nullptr,
                         init_segment ? init_segment + b : nullptr, out_score + b, out_segment + b);
  }
  // The rays that miss (a few hundred) are scored again in double: their
  // float scores (1e-6 m) made D noisy enough (1e-5, against the stopping
  // rule's 1e-4 D) to change the optimiser's decisions. The hits cost 0.
  double cost = 0;
  for (int i = 0; i < sil.active_count; ++i) {
    if (out_score[i] <= 0) continue;
    // ray_score's m in the camera frame: the line u0 + t N d, m = |u0 x e| / |e|.
    const int ray = sil.active[i], c = sil.camera[ray], s = out_segment[i];
    const Vector3d e = sil.camera_to_normalised[c][s] * Vector3d(sil.normalized[ray].x(), sil.normalized[ray].y(), 1.0);
    const double m = std::sqrt(sil.centre_local[c][s].cross(e).squaredNorm() / e.squaredNorm());
    const double score = sil.scale[s] * (m - 1.0);
    out_score[i] = static_cast<float>(score);
    double unused;
    const double r = ray_residual(ws, Stage::kObe, score, unused);
    cost += r * r;
  }
  return cost;
}

// The silhouette term of D with the mesh-tight rays (mesh stage, in double):
// each ray starts from its segment of the last pose (or, in a partial fit,
// the best frozen one) and tests the others of `list` only when that misses.
double mesh_ray_cost(FitWorkspace& ws, const std::int8_t* list, int count, const float* init_score,
                     const std::uint8_t* init_segment, float* out_score, std::uint8_t* out_segment) {
  SilhouetteRays& sil = ws.sil;
  std::array<bool, kSegments> listed{};
  for (int i = 0; i < count; ++i) listed[list[i]] = true;
  double cost = 0;
  // Only the full assignment of the rays fills the cache (a partial fit's
  // frozen-segment pass and its moving-segment passes do not).
  const bool cache = init_score == nullptr && count == kSegments;
  sil.mesh_cache_valid = false;
  for (int i = 0; i < sil.active_count; ++i) {
    int start;
    double start_score, t = 0;
    if (init_score) {
      start = init_segment[i];
      start_score = init_score[i];
    } else {
      start = listed[out_segment[i]] ? out_segment[i] : list[0];
      start_score = mesh_ray_score(ws, i, start, nullptr, nullptr, &t);
    }
    double best;
    const int s = closest_segment_mesh_ray(ws, i, list, count, start, start_score, best, &t);
    if (cache) {
      sil.mesh_score[i] = best;
      sil.mesh_t[i] = t;
    }
    out_score[i] = static_cast<float>(best);
    out_segment[i] = static_cast<std::uint8_t>(s);
    if (best <= 0) continue;
    double unused;
    const double r = ray_residual(ws, Stage::kMesh, best, unused);
    cost += r * r;
  }
  sil.mesh_cache_valid = cache;
  return cost;
}

// Either ray term of D for the stage.
double stage_ray_cost(FitWorkspace& ws, Stage stage, const std::int8_t* list, int count, const float* init_score,
                      const std::uint8_t* init_segment, float* out_score, std::uint8_t* out_segment) {
  if (mesh_rays_on(ws, stage))
    return mesh_ray_cost(ws, list, count, init_score, init_segment, out_score, out_segment);
  return ray_cost(ws, list, count, init_score, init_segment, out_score, out_segment);
}

// D at a pose, re-assigning every voxel; fills ws.assignment / ws.distance.
double evaluate_cost(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose) {
  prepare(ws, pose, false);
  load_voxels(ws, voxels);
  const int n = used_count(ws, voxels);
  double cost = 0;
  if (stage == Stage::kObe) {
    cost = voxel_cost_obe(ws);
  } else {
    for (int i = 0; i < n; ++i) {
      double d;
      const int s = assign_voxel(ws, stage, voxel_at(voxels, i, n), i, d);
      ws.assignment[i] = static_cast<std::uint8_t>(s);
      ws.distance[i] = static_cast<float>(d);
      double unused;
      const double r = robust_residual(ws, stage, s, d, unused);
      cost += r * r;
    }
  }
  if (model_term_on(ws)) {
    double sum = 0;
    for (int v = 0; v < ws.mesh->vertex_count; ++v) {
      const double h = hull_distance(ws, ws.vertices[v], nullptr);
      sum += h * h;
    }
    cost += ws.config.model_weight * sum;
  }
  if (model_silhouette_on(ws)) {
    const int stride = model_vertex_stride(ws.config);
    if (ws.partial) cost += ws.fixed_model_silhouette_cost;
    for (int v = 0; v < ws.mesh->vertex_count; v += stride) {
      if (ws.partial && !ws.moving[ws.mesh->vertex_segment[v]]) continue;  // in the constant above
      const double r = vertex_silhouette_residual(ws, ws.vertices[v], nullptr);
      cost += r * r;
    }
  }
  ws.last_ray_cost = 0;
  if (silhouette_on(ws)) {
    SilhouetteRays& sil = ws.sil;
    const double before_rays = cost;
    if (ws.partial) {
      cost += stage_ray_cost(ws, stage, ws.moving_list.data(), ws.moving_count, sil.fixed_score.data(),
                             sil.fixed_segment.data(), sil.score.data(), sil.assignment.data());
    } else {
      cost += stage_ray_cost(ws, stage, ws.all_segments.data(), kSegments, nullptr, nullptr, sil.score.data(),
                             sil.assignment.data());
    }
    ws.last_ray_cost = cost - before_rays;
  }
  return cost;
}

// Normal equations at the pose of the last evaluate_cost(), whose
// assignment, distances and ray scores they use (the segment frames and
// the silhouette parameters are current; only the twists are new). Each
// residual's Jacobian row factors as phi_i^T S_k with
// phi_i = -scale [grad; c x grad] (6) and S_k = [v_k; w_k] the twist of
// DOF k, so per segment only the 6x6 sum of phi phi^T (and the 6-vector
// sum of phi r) is accumulated, then mapped onto the segment's DOF chain.
void assemble(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose, Hessian& h,
              Eigen::Matrix<double, kDofs, 1>& g) {
  if (ws.numeric_twists) {
    numeric_twists(ws.shape, pose, ws.twist_v, ws.twist_w);
  } else {
    analytic_twists(ws.shape, pose, ws.skeleton, ws.twist_v, ws.twist_w);
  }
  using Mat6 = Eigen::Matrix<double, 6, 6>;
  using Vec6 = Eigen::Matrix<double, 6, 1>;
  std::array<Mat6, kSegments> a;
  std::array<Vec6, kSegments> b;
  for (int s = 0; s < kSegments; ++s) {
    a[s].setZero();
    b[s].setZero();
  }
  const int n = used_count(ws, voxels);
  if (stage == Stage::kObe) {
    // Voxels sorted by segment (counting sort), then per moving segment one
    // vectorised pass of gradients and 6x6 sums.
    std::array<int, kSegments + 1> begin{};
    for (int i = 0; i < n; ++i) ++begin[ws.assignment[i] + 1];
    for (int s = 0; s < kSegments; ++s) begin[s + 1] += begin[s];
    std::array<int, kSegments> next;
    for (int s = 0; s < kSegments; ++s) next[s] = begin[s];
    for (int i = 0; i < n; ++i) {
      const int at = next[ws.assignment[i]]++;
      ws.sorted_x[at] = ws.vx[i];
      ws.sorted_y[at] = ws.vy[i];
      ws.sorted_z[at] = ws.vz[i];
    }
    for (int i = n; i < n + kernels::kPad; ++i) ws.sorted_x[i] = ws.sorted_y[i] = ws.sorted_z[i] = 0.0f;
    const float inside = static_cast<float>(ws.config.inside_weight);
    const float inv_sigma = ws.robust_active ? inverse_or_zero(ws.config.robust_scale_m) : 0.0f;
    for (int s = 0; s < kSegments; ++s) {
      const int count = begin[s + 1] - begin[s];
      if (count == 0 || (ws.partial && !ws.moving[s])) continue;  // frozen: no gradient on a free DOF
      double sums[27] = {};
      ws.kern->accumulate_voxels(ws.voxel_kernel[s], inside, inv_sigma, ws.sorted_x.data() + begin[s],
                                 ws.sorted_y.data() + begin[s], ws.sorted_z.data() + begin[s], count, sums);
      int at = 0;
      for (int col = 0; col < 6; ++col)
        for (int row = col; row < 6; ++row) a[s](row, col) = sums[at++];
      for (int j = 0; j < 6; ++j) b[s][j] = sums[21 + j];
    }
  } else {
    for (int i = 0; i < n; ++i) {
      const int s = ws.assignment[i];
      if (ws.partial && !ws.moving[s]) continue;  // a frozen segment: no gradient on a free DOF
      const Vector3d c = voxel_at(voxels, i, n);
      Vector3d grad;
      const double d = segment_distance(ws, stage, s, c, &grad);
      double scale;
      const double r = robust_residual(ws, stage, s, d, scale);
      Vec6 phi;
      phi.head<3>() = -scale * grad;
      phi.tail<3>() = -scale * c.cross(grad);
      rank_update_lower(a[s], phi);
      b[s] += phi * r;
    }
  }
  if (model_term_on(ws)) {
    // Mesh vertices move with their segment: d p / d q_k = v_k + w_k x p.
    const double sw = std::sqrt(ws.config.model_weight);
    for (int v = 0; v < ws.mesh->vertex_count; ++v) {
      const Vector3d& p = ws.vertices[v];
      Vector3d grad;
      const double hd = hull_distance(ws, p, &grad);
      if (hd <= 0) continue;
      const int s = ws.mesh->vertex_segment[v];
      const double r = sw * hd;
      Vec6 phi;
      phi.head<3>() = sw * grad;
      phi.tail<3>() = sw * p.cross(grad);
      rank_update_lower(a[s], phi);
      b[s] += phi * r;
    }
  }
  if (model_silhouette_on(ws)) {
    const int stride = model_vertex_stride(ws.config);
    for (int v = 0; v < ws.mesh->vertex_count; v += stride) {
      const int s = ws.mesh->vertex_segment[v];
      if (ws.partial && !ws.moving[s]) continue;  // a frozen segment: no gradient on a free DOF
      const Vector3d& p = ws.vertices[v];
      Vector3d grad;
      const double r = vertex_silhouette_residual(ws, p, &grad);
      if (r <= 0) continue;
      Vec6 phi;
      phi.head<3>() = grad;
      phi.tail<3>() = p.cross(grad);
      rank_update_lower(a[s], phi);
      b[s] += phi * r;
    }
  }
  if (silhouette_on(ws)) {
    // Only the rays that miss (score > 0) have a residual; in double.
    SilhouetteRays& sil = ws.sil;
    for (int i = 0; i < sil.active_count; ++i) {
      if (sil.score[i] <= 0) continue;
      const int s = sil.assignment[i];
      if (ws.partial && !ws.moving[s]) continue;
      Vector3d grad, x;
      double score;
      if (mesh_rays_on(ws, stage) && sil.mesh_cache_valid && !ws.partial) {
        // The cost at this pose marched the ray already (same score, same point).
        score = sil.mesh_score[i];
        if (score >= ws.config.mesh_table_margin_m) continue;  // flat: no gradient
        mesh_ray_gradient(ws, i, s, sil.mesh_t[i], &grad, &x);
      } else {
        score = stage_ray_score(ws, stage, i, s, &grad, &x);
      }
      double scale;
      const double r = ray_residual(ws, stage, score, scale);
      if (r <= 0) continue;
      Vec6 phi;
      phi.head<3>() = -scale * grad;
      phi.tail<3>() = -scale * x.cross(grad);
      rank_update_lower(a[s], phi);
      b[s] += phi * r;
    }
  }
  h.setZero();
  g.setZero();
  for (int s = 0; s < kSegments; ++s) {
    if (ws.partial && !ws.moving[s]) continue;  // nothing accumulated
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
}

void clamp_pose(Pose& q) { body::clamp_to_bounds(q); }

bool at_lower(const Pose& q, int k) { return !wraps(k) && q[k] <= body::kDofTable[k].min + 1e-12; }
bool at_upper(const Pose& q, int k) { return !wraps(k) && q[k] >= body::kDofTable[k].max - 1e-12; }

double prior_cost(const FitWorkspace& ws, const Pose& q) {
  double c = 0;
  for (int k = 3; k < kDofs; ++k) {
    const double dt = q[k] - ws.temporal_target[k];
    c += ws.temporal_weight[k] * dt * dt + ws.axial_weight[k] * q[k] * q[k];
  }
  return c;
}
void prior_add(const FitWorkspace& ws, const Pose& q, Hessian& h, Eigen::Matrix<double, kDofs, 1>& g) {
  for (int k = 3; k < kDofs; ++k) {
    h(k, k) += ws.temporal_weight[k] + ws.axial_weight[k];
    g[k] += ws.temporal_weight[k] * (q[k] - ws.temporal_target[k]) + ws.axial_weight[k] * q[k];
  }
}
void set_priors(FitWorkspace& ws, const Pose* temporal_target) {
  ws.temporal_weight.fill(0);
  ws.axial_weight.fill(0);
  if (temporal_target) {
    ws.temporal_target = *temporal_target;
    for (int k = 3; k < kDofs; ++k) ws.temporal_weight[k] = wraps(k) ? 0.0 : ws.config.temporal_prior_weight;
  }
  for (int k : {body::kLumbarRotation, body::kNeckRotation, body::kShoulderLRotation, body::kShoulderRRotation,
                body::kHipLRotation, body::kHipRRotation})
    ws.axial_weight[k] = ws.config.axial_prior_weight;
  if (ws.config.neck_axial_prior_weight >= 0) ws.axial_weight[body::kNeckRotation] = ws.config.neck_axial_prior_weight;
}

// A fit with a DOF mask that freezes whole segments (the arm re-seeding:
// 4 DOFs, 3 moving segments): precompute every voxel's and ray's best
// frozen segment at the start pose (frozen segments keep their frames), so
// that each pose tests only the moving segments. The assignment's argmin is
// the same as with every segment tested.
class PartialFit {
 public:
  PartialFit(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& q,
             const std::array<bool, kDofs>* mask)
      : ws_(ws) {
    if (!mask || ws.config.model_weight > 0) return;  // the hull term is over every vertex
    ws.moving_count = ws.fixed_count = 0;
    for (int s = 0; s < kSegments; ++s) {
      bool moves = false;
      for (int x = 0; x < ws.chain_length[s]; ++x) moves = moves || (*mask)[ws.chain[s][x]];
      ws.moving[s] = moves;
      if (moves) {
        ws.moving_list[ws.moving_count++] = static_cast<std::int8_t>(s);
      } else {
        ws.fixed_list[ws.fixed_count++] = static_cast<std::int8_t>(s);
      }
    }
    if (ws.fixed_count == 0 || ws.moving_count == 0) return;
    prepare(ws, q, false);
    load_voxels(ws, voxels);
    const int n = used_count(ws, voxels);
    if (stage == Stage::kObe) {
      kernels::VoxelCost p;
      p.seg = ws.voxel_kernel.data();
      p.list = ws.fixed_list.data();
      p.count = ws.fixed_count;
      ws.kern->assign_voxels(p, ws.vx.data(), ws.vy.data(), ws.vz.data(), ws.voxels_used, ws.assignment.data(), nullptr,
                             nullptr, ws.fixed_distance_f.data(), ws.fixed_segment.data());
    }
    for (int i = 0; i < n && stage != Stage::kObe; ++i) {
      const Vector3d c = voxel_at(voxels, i, n);
      int best = ws.moving[ws.assignment[i]] ? ws.fixed_list[0] : ws.assignment[i];
      double best_d = segment_distance(ws, stage, best, c, nullptr);
      for (int f = 0; f < ws.fixed_count; ++f) {
        const int s = ws.fixed_list[f];
        if (s == best) continue;
        const double reach = best_d + ws.cull_radius[s];
        if (reach <= 0 || (c - ws.obe_centre_world[s]).squaredNorm() > reach * reach) continue;
        const double d = segment_distance(ws, stage, s, c, nullptr);
        if (d < best_d) {
          best_d = d;
          best = s;
        }
      }
      ws.fixed_segment[i] = static_cast<std::uint8_t>(best);
      ws.fixed_distance[i] = best_d;
    }
    if (silhouette_on(ws))
      stage_ray_cost(ws, stage, ws.fixed_list.data(), ws.fixed_count, nullptr, nullptr, ws.sil.fixed_score.data(),
                     ws.sil.fixed_segment.data());
    ws.fixed_model_silhouette_cost = 0;
    if (model_silhouette_on(ws)) {
      const int stride = model_vertex_stride(ws.config);
      for (int v = 0; v < ws.mesh->vertex_count; v += stride) {
        if (ws.moving[ws.mesh->vertex_segment[v]]) continue;
        const double r = vertex_silhouette_residual(ws, ws.vertices[v], nullptr);
        ws.fixed_model_silhouette_cost += r * r;
      }
    }
    ws.partial = true;
  }
  ~PartialFit() { ws_.partial = false; }
  PartialFit(const PartialFit&) = delete;
  PartialFit& operator=(const PartialFit&) = delete;

 private:
  FitWorkspace& ws_;
};

// Projected Levenberg-Marquardt. Returns iterations run.
int run_lm(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, Pose& q, int iterations,
           const std::array<bool, kDofs>* mask) {
  Hessian h;
  Eigen::Matrix<double, kDofs, 1> g;
  double lambda = 1e-3;
  int it = 0;
  clamp_pose(q);
  const PartialFit partial(ws, stage, voxels, q, mask);
  // D at q; then after every accepted step D at the new q (the last
  // evaluate_cost ran there, which assemble() relies on).
  double data_cost_at_q = iterations > 0 ? evaluate_cost(ws, stage, voxels, q) : 0.0;
  for (; it < iterations; ++it) {
    assemble(ws, stage, voxels, q, h, g);
    ws.last_data_cost = data_cost_at_q;
    const double cost = ws.last_data_cost + prior_cost(ws, q);
    prior_add(ws, q, h, g);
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
      Eigen::Matrix<double, kDofs, 1> delta = a.ldlt().solve(b);
      // Trust region: no DOF moves more than max_step per iteration (near a
      // gimbal configuration the system is ill-conditioned and an unbounded
      // step jumps to an equivalent but twisted limb pose).
      double ratio = 1.0;
      for (int k = 0; k < kDofs; ++k) {
        const double limit = k < 3 ? ws.config.max_step_m : ws.config.max_step_rad;
        if (std::abs(delta[k]) * ratio > limit) ratio = limit / std::abs(delta[k]);
      }
      delta *= ratio;
      Pose trial = q + delta;
      clamp_pose(trial);
      const double data_cost = evaluate_cost(ws, stage, voxels, trial);
      new_cost = data_cost + prior_cost(ws, trial);
      if (std::isfinite(new_cost) && new_cost < cost) {
        ws.last_data_cost = data_cost_at_q = data_cost;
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
  const PartialFit partial(ws, stage, voxels, q, mask);
  double data_cost_at_q = iterations > 0 ? evaluate_cost(ws, stage, voxels, q) : 0.0;
  for (; it < iterations; ++it) {
    assemble(ws, stage, voxels, q, h, g);
    ws.last_data_cost = data_cost_at_q;
    const double cost = ws.last_data_cost + prior_cost(ws, q);
    prior_add(ws, q, h, g);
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
      const double data_cost = evaluate_cost(ws, stage, voxels, trial);
      new_cost = data_cost + prior_cost(ws, trial);
      if (new_cost < cost) {
        ws.last_data_cost = data_cost_at_q = data_cost;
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

// The building blocks the initialisation and the tracker (fit_tracking.cpp)
// are made of; declared in fit_stages.hpp.
namespace stages {
bool wraps(int k) { return fit::wraps(k); }
void build_hull(FitWorkspace& ws, std::span<const Eigen::Vector3f> voxels) { fit::build_hull(ws, voxels); }
void set_priors(FitWorkspace& ws, const Pose* temporal_target) { fit::set_priors(ws, temporal_target); }
double prior_cost(const FitWorkspace& ws, const Pose& q) { return fit::prior_cost(ws, q); }
// Calls from outside this file may bring another frame in the same buffer.
double evaluate_cost(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose) {
  ws.voxels_loaded = false;
  return fit::evaluate_cost(ws, stage, voxels, pose);
}
int run_lm(FitWorkspace& ws, Stage stage, std::span<const Eigen::Vector3f> voxels, Pose& q, int iterations,
           const std::array<bool, kDofs>* mask) {
  ws.voxels_loaded = false;
  return fit::run_lm(ws, stage, voxels, q, iterations, mask);
}
}  // namespace stages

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
  if (config.init_axis_fronts < 1 || config.init_axis_fronts > 6)
    return make_error("fit", "init_axis_fronts", "must be within 1 .. 6");
  if (!(config.silhouette_model_weight >= 0) || !(config.silhouette_model_tolerance_px >= 0) ||
      !(config.silhouette_model_robust_m >= 0))
    return make_error("fit", "silhouette_model_weight", "weight, tolerance and robust scale must not be negative");
  if (config.silhouette_model_vertex_stride < 1)
    return make_error("fit", "silhouette_model_vertex_stride", "must be at least 1");
  if (config.silhouette_model_obe_vertex_stride < 1)
    return make_error("fit", "silhouette_model_obe_vertex_stride", "must be at least 1");
  if (!(config.inside_weight >= 0)) return make_error("fit", "inside_weight", "must not be negative");
  if (!(config.jump_continue_ratio >= 0) || config.jump_continue_fits < 0)
    return make_error("fit", "jump_continue_ratio", "the ratio and the number of fits must not be negative");
  if (!(config.ray_share_restart >= 0) || !(config.ray_share_restart_margin >= 0 && config.ray_share_restart_margin < 1))
    return make_error("fit", "ray_share_restart", "the share must not be negative, the margin within 0 .. 1");
  for (int s = 0; s < kSegments; ++s)
    if (!(config.silhouette_segment_scale[s] >= 0.5 && config.silhouette_segment_scale[s] <= 2))
      return make_error("fit", "silhouette_segment_scale", "every factor must be within 0.5 .. 2");
  if (!(config.silhouette_weight >= 0)) return make_error("fit", "silhouette_weight", "must not be negative");
  if (!(config.silhouette_mesh_weight >= 0)) return make_error("fit", "silhouette_mesh_weight", "must not be negative");
  if (!(config.silhouette_axis_scale >= 0.3 && config.silhouette_axis_scale <= 3))
    return make_error("fit", "silhouette_axis_scale", "must be within 0.3 .. 3");
  for (int s = 0; s < kSegments; ++s)
    if (!(config.segment_weights[s] > 0))
      return make_error("fit", "segment_weights", "every weight must be positive");
  if (!(config.silhouette_mesh_step_m >= 5e-4 && config.silhouette_mesh_step_m <= 0.05))
    return make_error("fit", "silhouette_mesh_step_m", "must be within 0.5 .. 50 mm");
  if (!(config.mesh_table_cell_m > 0.002) || !(config.mesh_table_margin_m >= 0))
    return make_error("fit", "mesh_table_cell_m", "must be above 2 mm");
  auto ws = std::make_unique<FitWorkspace>();
  ws->config = config;
  ws->mesh = std::make_unique<body::BodyMesh>();
  const std::size_t padded = static_cast<std::size_t>(config.max_voxels) + kernels::kPad;
  ws->assignment.assign(padded, 0);
  ws->distance.assign(padded, 0.0f);
  ws->fixed_distance.assign(padded, 0.0);
  ws->fixed_distance_f.assign(padded, 0.0f);
  ws->fixed_segment.assign(padded, 0);
  for (std::vector<float>* v : {&ws->vx, &ws->vy, &ws->vz, &ws->sorted_x, &ws->sorted_y, &ws->sorted_z})
    v->assign(padded, 0.0f);
  ws->kern = &kernels::best_kernels();
  for (int s = 0; s < kSegments; ++s) ws->all_segments[s] = static_cast<std::int8_t>(s);
  ws->vertices.assign(body::kMaxMeshVertices, Vector3d::Zero());
  if (config.model_weight > 0) {
    if (config.max_grid_cells < 1000) return make_error("fit", "max_grid_cells", "must be at least 1000");
    ws->hull.distance.assign(static_cast<std::size_t>(config.max_grid_cells), 0.0f);
    ws->hull.state.assign(static_cast<std::size_t>(config.max_grid_cells), 0);
    ws->hull.queue.assign(static_cast<std::size_t>(config.max_grid_cells), 0);
  }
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
  for (int s = 0; s < kSegments; ++s) {
    ws.cull_radius[s] = ws.obe[s].semi_axes.norm() + 1e-3;
    ws.obe_inv_axes[s] = ws.obe[s].semi_axes.cwiseInverse();
    ws.obe_min_axis[s] = ws.obe[s].semi_axes.minCoeff();
    ws.cull_radius_f[s] = static_cast<float>(ws.cull_radius[s]);
  }
  silhouette_shape(ws);
  // Per-segment ray ellipsoids: the OBE scaled again by the segment's
  // silhouette_segment_scale (docs/fitting.md, "Angle errors, fourth session").
  for (int s = 0; s < kSegments; ++s) {
    const double f = ws.config.silhouette_segment_scale[s];
    ws.sil.inv_axes[s] /= f;
    ws.sil.scale[s] *= f;
    ws.sil.max_axis[s] *= f;
  }
  ws.tables_built = false;
  if (ws.config.mode == FitMode::kFull) {
    for (int s = 0; s < kSegments; ++s)
      build_distance_table(*ws.mesh, s, ws.config.mesh_table_cell_m, ws.config.mesh_table_margin_m, ws.tables[s]);
    ws.tables_built = true;
  }
  ws.sil.mesh_ready = false;
  if (ws.config.silhouette_mesh_rays) silhouette_mesh_shape(ws);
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
  if (ws_) ws_->last_data_cost = std::numeric_limits<double>::quiet_NaN();
  if (!ws_ || voxels.empty() || iterations <= 0) return 0;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  build_hull(*ws_, voxels);
  set_priors(*ws_, nullptr);
  return run_stage(stage, voxels, pose, iterations, dof_mask);
}

double PoseFitter::last_stage_cost() const {
  return ws_ ? ws_->last_data_cost : std::numeric_limits<double>::quiet_NaN();
}

int PoseFitter::run_stage(Stage stage, std::span<const Eigen::Vector3f> voxels, Pose& pose, int iterations,
                          const std::array<bool, kDofs>* dof_mask) {
  if (ws_->config.optimizer == Optimizer::kGradient)
    return run_gradient(*ws_, stage, voxels, pose, iterations, dof_mask);
  return run_lm(*ws_, stage, voxels, pose, iterations, dof_mask);
}

double PoseFitter::cost(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose) {
  if (!ws_) return 0;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  build_hull(*ws_, voxels);
  return evaluate_cost(*ws_, stage, voxels, pose);
}

void PoseFitter::evaluate(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose, FitReport& report) {
  if (ws_) build_hull(*ws_, voxels);
  evaluate_built(stage, voxels, pose, report);
}

void PoseFitter::evaluate_built(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose,
                                FitReport& report) {
  report.voxels_per_segment.fill(0);
  report.model_outside = 0;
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
  if (model_term_on(ws)) {
    int outside = 0;
    for (int v = 0; v < ws.mesh->vertex_count; ++v)
      outside += hull_distance(ws, ws.vertices[v], nullptr) > ws.config.coverage_radius_m ? 1 : 0;
    report.model_outside = static_cast<double>(outside) / ws.mesh->vertex_count;
  }
  report.silhouette_rays = 0;
  report.silhouette_missed = 0;
  report.silhouette_cost = ws.last_ray_cost;
  if (silhouette_on(ws)) {
    int missed = 0;
    for (int i = 0; i < ws.sil.active_count; ++i) missed += ws.sil.score[i] > ws.config.coverage_radius_m ? 1 : 0;
    report.silhouette_rays = ws.sil.active_count;
    report.silhouette_missed = static_cast<double>(missed) / ws.sil.active_count;
  }
  const FitConfig& cfg = ws.config;
  report.lost = report.rms_m > cfg.loss_rms_m || report.coverage < cfg.loss_min_coverage ||
                report.model_outside > cfg.loss_max_outside ||
                report.silhouette_missed > cfg.loss_max_silhouette_missed;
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
  build_hull(*ws_, voxels);
  set_priors(*ws_, &out);
  int it = 0;
  if (cfg.optimizer == Optimizer::kGradient) {
    it += run_stage(Stage::kObe, voxels, out, cfg.gradient_iterations, nullptr);
    if (full) it += run_stage(Stage::kMesh, voxels, out, cfg.gradient_iterations, nullptr);
  } else {
    it += run_stage(Stage::kObe, voxels, out, full ? cfg.full_mode_obe_iterations : cfg.obe_iterations, nullptr);
    if (full && cfg.mesh_robust_scale_m > 0 && cfg.mesh_wide_iterations > 0) {
      ws_->mesh_wide_pass = true;
      it += run_stage(Stage::kMesh, voxels, out, cfg.mesh_wide_iterations, nullptr);
      ws_->mesh_wide_pass = false;
    }
    if (full) it += run_stage(Stage::kMesh, voxels, out, cfg.mesh_iterations, nullptr);
  }
  evaluate_built(full ? Stage::kMesh : Stage::kObe, voxels, out, report);
  report.iterations = it;
  return {};
}

int PoseFitter::residuals_at(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& assignment_pose,
                             const Pose& pose, Eigen::VectorXd& residuals) {
  if (!ws_) return 0;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  FitWorkspace& ws = *ws_;
  build_hull(ws, voxels);
  evaluate_cost(ws, stage, voxels, assignment_pose);
  const int n = used_count(ws, voxels);
  prepare(ws, pose, false);
  const int m = model_term_on(ws) ? ws.mesh->vertex_count : 0;
  const int rays = silhouette_on(ws) ? ws.sil.active_count : 0;
  residuals.resize(n + m + rays);
  for (int i = 0; i < n; ++i) {
    const int s = ws.assignment[i];
    const double d = segment_distance(ws, stage, s, voxel_at(voxels, i, n), nullptr);
    // The inside/outside factor is that of the assignment pose (fixed).
    const double k = residual_scale(ws, stage, s, ws.distance[i]);
    const double sigma = voxel_sigma(ws, stage);
    residuals[i] = k * d / (sigma > 0 ? std::sqrt(1.0 + (d / sigma) * (d / sigma)) : 1.0);
  }
  for (int v = 0; v < m; ++v)
    residuals[n + v] = std::sqrt(ws.config.model_weight) * hull_distance(ws, ws.vertices[v], nullptr);
  for (int i = 0; i < rays; ++i) {
    double unused;
    residuals[n + m + i] =
        ray_residual(ws, stage, stage_ray_score(ws, stage, i, ws.sil.assignment[i], nullptr, nullptr), unused);
  }
  const int stride = model_vertex_stride(ws.config);
  const int outside = model_silhouette_on(ws) ? (ws.mesh->vertex_count + stride - 1) / stride : 0;
  residuals.conservativeResize(n + m + rays + outside);
  for (int i = 0; i < outside; ++i)
    residuals[n + m + rays + i] = vertex_silhouette_residual(ws, ws.vertices[i * stride], nullptr);
  return n + m + rays + outside;
}

int PoseFitter::residuals_and_jacobian(Stage stage, std::span<const Eigen::Vector3f> voxels, const Pose& pose,
                                       Eigen::VectorXd& residuals, Eigen::MatrixXd& jacobian) {
  if (!ws_) return 0;
  if (stage == Stage::kMesh && !ws_->tables_built) stage = Stage::kObe;
  FitWorkspace& ws = *ws_;
  build_hull(ws, voxels);
  evaluate_cost(ws, stage, voxels, pose);
  prepare(ws, pose, true);
  const int n = used_count(ws, voxels);
  const int m = model_term_on(ws) ? ws.mesh->vertex_count : 0;
  const int rays = silhouette_on(ws) ? ws.sil.active_count : 0;
  residuals.resize(n + m + rays);
  jacobian.setZero(n + m + rays, kDofs);
  for (int i = 0; i < n; ++i) {
    const Vector3d c = voxel_at(voxels, i, n);
    const int s = ws.assignment[i];
    Vector3d grad;
    const double d = segment_distance(ws, stage, s, c, &grad);
    double scale;
    residuals[i] = robust_residual(ws, stage, s, d, scale);
    const Vector3d cxg = c.cross(grad);
    for (int a = 0; a < ws.chain_length[s]; ++a) {
      const int k = ws.chain[s][a];
      jacobian(i, k) = -scale * (grad.dot(ws.twist_v[k]) + cxg.dot(ws.twist_w[k]));
    }
  }
  const double sw = std::sqrt(ws.config.model_weight);
  for (int v = 0; v < m; ++v) {
    const Vector3d& p = ws.vertices[v];
    Vector3d grad;
    residuals[n + v] = sw * hull_distance(ws, p, &grad);
    if (residuals[n + v] <= 0) continue;
    const int s = ws.mesh->vertex_segment[v];
    const Vector3d pxg = p.cross(grad);
    for (int a = 0; a < ws.chain_length[s]; ++a) {
      const int k = ws.chain[s][a];
      jacobian(n + v, k) = sw * (grad.dot(ws.twist_v[k]) + pxg.dot(ws.twist_w[k]));
    }
  }
  for (int i = 0; i < rays; ++i) {
    const int s = ws.sil.assignment[i];
    Vector3d grad, x;
    double scale;
    residuals[n + m + i] = ray_residual(ws, stage, stage_ray_score(ws, stage, i, s, &grad, &x), scale);
    if (residuals[n + m + i] <= 0) continue;
    const Vector3d xg = x.cross(grad);
    for (int a = 0; a < ws.chain_length[s]; ++a) {
      const int k = ws.chain[s][a];
      jacobian(n + m + i, k) = -scale * (grad.dot(ws.twist_v[k]) + xg.dot(ws.twist_w[k]));
    }
  }
  const int stride = model_vertex_stride(ws.config);
  const int outside = model_silhouette_on(ws) ? (ws.mesh->vertex_count + stride - 1) / stride : 0;
  if (outside > 0) {
    residuals.conservativeResize(n + m + rays + outside);
    jacobian.conservativeResize(n + m + rays + outside, Eigen::NoChange);
    jacobian.bottomRows(outside).setZero();
  }
  for (int i = 0; i < outside; ++i) {
    const Vector3d& p = ws.vertices[i * stride];
    Vector3d grad;
    const int row = n + m + rays + i;
    residuals[row] = vertex_silhouette_residual(ws, p, &grad);
    if (residuals[row] <= 0) continue;
    const int s = ws.mesh->vertex_segment[i * stride];
    const Vector3d pxg = p.cross(grad);
    for (int a = 0; a < ws.chain_length[s]; ++a) {
      const int k = ws.chain[s][a];
      jacobian(row, k) = grad.dot(ws.twist_v[k]) + pxg.dot(ws.twist_w[k]);
    }
  }
  return n + m + rays + outside;
}


Status PoseFitter::set_cameras(std::span<const Camera> cameras) {
  if (!ws_) return make_error("fit", "", "set_cameras before init");
  if (cameras.size() > static_cast<std::size_t>(kMaxFitCameras))
    return make_error("fit", "cameras", "more than 16 cameras");
  const int step = ws_->config.silhouette_grid_px;
  if (step < 1) return make_error("fit", "silhouette_grid_px", "must be at least 1");
  if (ws_->config.silhouette_max_rays < 1) return make_error("fit", "silhouette_max_rays", "must be at least 1");
  if (ws_->config.silhouette_band_px < 0 || ws_->config.silhouette_interior_step < 0)
    return make_error("fit", "silhouette_band_px", "band and interior step must not be negative");
  SilhouetteRays& r = ws_->sil;
  r.normalized.clear();
  r.pixel_x.clear();
  r.pixel_y.clear();
  r.camera.clear();
  r.active_count = 0;
  r.cameras = static_cast<int>(cameras.size());
  for (int c = 0; c < r.cameras; ++c) {
    const Camera& cam = cameras[c];
    if (cam.intrinsics.width <= 0 || cam.intrinsics.height <= 0 || cam.intrinsics.width > 32767 ||
        cam.intrinsics.height > 32767)
      return make_error("fit", cam.name, "camera without a valid image size");
    r.centre[c] = cam.center_world();
    r.world_R_camera[c] = cam.world_T_camera.linear();
    r.width[c] = cam.intrinsics.width;
    r.height[c] = cam.intrinsics.height;
    r.first[c] = static_cast<int>(r.normalized.size());
    for (int y = step / 2; y < cam.intrinsics.height; y += step)
      for (int x = step / 2; x < cam.intrinsics.width; x += step) {
        const Eigen::Vector3d xy1 = cam.unproject(Eigen::Vector2d(x, y));
        r.normalized.emplace_back(static_cast<float>(xy1.x() / xy1.z()), static_cast<float>(xy1.y() / xy1.z()));
        r.pixel_x.push_back(static_cast<std::int16_t>(x));
        r.pixel_y.push_back(static_cast<std::int16_t>(y));
        r.camera.push_back(static_cast<std::uint8_t>(c));
      }
    r.count[c] = static_cast<int>(r.normalized.size()) - r.first[c];
    r.grid_cols[c] = cam.intrinsics.width > step / 2 ? (cam.intrinsics.width - step / 2 + step - 1) / step : 0;
    r.grid_rows[c] = r.grid_cols[c] > 0 ? r.count[c] / r.grid_cols[c] : 0;
    r.intrinsics[c] = cam.intrinsics;
    r.camera_R_world[c] = cam.world_T_camera.linear().transpose();
  }
  r.outside_px.assign(r.normalized.size(), 0.0f);
  r.outside_valid.fill(false);
  r.outside_cameras = 0;
  r.active.assign(r.normalized.size(), 0);
  const std::size_t slots = std::min(r.normalized.size(), static_cast<std::size_t>(ws_->config.silhouette_max_rays));
  const std::size_t padded = slots + kernels::kPad;  // the kernels' last block
  r.assignment.assign(padded, 1);
  r.score.assign(padded, 0.0f);
  r.fixed_score.assign(padded, 0.0f);
  r.fixed_segment.assign(padded, 0);
  r.ray_x.assign(padded, 0.0f);
  r.ray_y.assign(padded, 0.0f);
  r.mesh_score.assign(padded, 0.0);
  r.mesh_t.assign(padded, 0.0);
  r.mesh_cache_valid = false;
  r.camera_begin.fill(0);
  return {};
}

int PoseFitter::set_silhouettes(std::span<const ConstMaskView> masks, std::uint32_t enabled,
                                const Eigen::AlignedBox3f* person) {
  if (!ws_) return 0;
  SilhouetteRays& r = ws_->sil;
  int n = 0;
  const int cams = std::min(r.cameras, static_cast<int>(masks.size()));
  for (int c = 0; c < cams; ++c) {
    if (!((enabled >> c) & 1u)) continue;
    const ConstMaskView& m = masks[c];
    if (m.empty() || m.width != r.width[c] || m.height != r.height[c]) continue;  // not this camera's image
    const int band = ws_->config.silhouette_band_px;
    const int interior_step = ws_->config.silhouette_interior_step * ws_->config.silhouette_grid_px;
    // A filled hole (kFilledHole) is not foreground here: no ray through it,
    // and its edge is a contour with rays along it (docs/fitting.md, "Filled
    // holes cast no rays").
    const std::uint8_t lowest = ws_->config.silhouette_rays_in_filled_holes ? kFilledHole : kForeground;
    const auto fg = [&](int x, int y) {
      return x >= 0 && y >= 0 && x < m.width && y < m.height && m.at(x, y) >= lowest;
    };
    // Row by row over the grid (the order of set_cameras), skipping 8
    // background bytes at a time: most of an image is background.
    const int step = ws_->config.silhouette_grid_px;
    const int x0 = step / 2, y0 = step / 2;
    const int cols = r.grid_cols[c];
    const int skip = (8 + step - 1) / step;  // grid pixels within 8 bytes from x
    int g_row = r.first[c];
    for (int y = y0; y < m.height; y += step, g_row += cols) {
      const std::uint8_t* row = m.row(y);
      for (int j = 0; j < cols;) {
        const int x = x0 + j * step;
        if (step <= 8 && x + 8 <= m.width) {
          std::uint64_t eight;
          std::memcpy(&eight, row + x, sizeof eight);
          if (eight == 0) {
            j += skip;
            continue;
          }
        }
        ++j;
        if (row[x] < lowest) continue;
        // Dense near the contour (limbs are thin: all of a limb is near it),
        // sparse inside, where the trunk covers everything anyway.
        if (band > 0 && (interior_step <= 0 || x % interior_step != x0 || y % interior_step != y0) &&
            fg(x - band, y) && fg(x + band, y) && fg(x, y - band) && fg(x, y + band))
          continue;
        r.active[n++] = g_row + j - 1;
      }
    }
  }
  // Over capacity: a uniform subset (in place: i * n / cap >= i).
  const int cap = static_cast<int>(r.assignment.size()) - kernels::kPad;
  if (n > cap) {
    for (int i = 0; i < cap; ++i) r.active[i] = r.active[static_cast<std::size_t>(i) * n / cap];
    n = cap;
  }
  r.active_count = n;
  r.mesh_cache_valid = false;
  // The kernels' copy: directions in slot order, slots grouped by camera
  // (the scan above is camera by camera and the subset keeps the order).
  r.camera_begin.fill(n);
  int camera = -1;
  for (int i = 0; i < n; ++i) {
    const int ray = r.active[i];
    r.ray_x[i] = r.normalized[ray].x();
    r.ray_y[i] = r.normalized[ray].y();
    for (const int c = r.camera[ray]; camera < c;) r.camera_begin[++camera] = i;
  }
  for (int c = camera + 1; c <= kMaxFitCameras; ++c) r.camera_begin[c] = n;
  for (int i = n; i < n + kernels::kPad; ++i) r.ray_x[i] = r.ray_y[i] = 0.0f;
  // The model -> silhouette term's maps: any mask value but background is
  // inside (a filled hole too: the model may lie there; and doubtful
  // background, where the shadow rule may have taken a limb).
  r.outside_valid.fill(false);
  r.outside_cameras = 0;
  const bool model_term = ws_->config.silhouette_model_weight > 0 &&
                          (ws_->config.mode == FitMode::kFull || !ws_->config.silhouette_model_full_mode_only);
  if (model_term) {
    const int step = ws_->config.silhouette_grid_px;
    for (int c = 0; c < cams; ++c) {
      if (!((enabled >> c) & 1u)) continue;
      const ConstMaskView& m = masks[c];
      if (m.empty() || m.width != r.width[c] || m.height != r.height[c]) continue;
      float* d = r.outside_px.data() + r.first[c];
      const int cols = r.grid_cols[c], rows = r.grid_rows[c];
      const float w1 = float(step), w2 = float(step * std::sqrt(2.0));
      // Distances are kept up to a plateau kChamferPlateauCells grid cells
      // out: the robust excess is saturated there (32 px is 20 cm at 4 m,
      // 10 robust scales), and the passes then only need the window of
      // foreground cells grown by that much. Beyond it every cell is at
      // least that far (a chamfer distance is at least w1 times the
      // Chebyshev one), so the map is min(chamfer distance, plateau) exactly.
      const float plateau = float(kChamferPlateauCells) * w1;
      r.outside_plateau_px = plateau;
      // Where foreground counts: the person's box in this image (its 8
      // corners' cells, grown by a cell for the distortion between them),
      // or the whole image. The background model's masks keep stray
      // foreground across the image, which the carving does not keep: a
      // window grown around it was the whole grid (2.5 ms per set of 5).
      int use_row_lo = 0, use_row_hi = rows - 1, use_col_lo = 0, use_col_hi = cols - 1;
      if (person != nullptr && !person->isEmpty()) {
        double u_lo = 1e30, u_hi = -1e30, v_lo = 1e30, v_hi = -1e30;
        bool all_in_front = true;
        for (int corner = 0; corner < 8 && all_in_front; ++corner) {
          ImagePoint q;
          all_in_front = project_point(r, c, person->corner(Eigen::AlignedBox3f::CornerType(corner)).cast<double>(), q);
          if (!all_in_front) break;  // a corner behind the camera: the whole image
          const double u = (q.px - step / 2) / step, v = (q.py - step / 2) / step;
          u_lo = std::min(u_lo, u), u_hi = std::max(u_hi, u), v_lo = std::min(v_lo, v), v_hi = std::max(v_hi, v);
        }
        if (all_in_front) {
          const auto clamp_cell = [](double t, int n) { return int(std::clamp(t, -1.0, double(n))); };
          use_col_lo = std::max(0, clamp_cell(std::floor(u_lo), cols) - 1);
          use_col_hi = std::min(cols - 1, clamp_cell(std::ceil(u_hi), cols) + 1);
          use_row_lo = std::max(0, clamp_cell(std::floor(v_lo), rows) - 1);
          use_row_hi = std::min(rows - 1, clamp_cell(std::ceil(v_hi), rows) + 1);
        }
      }
      const auto used = [&](int row, int col) {
        return row >= use_row_lo && row <= use_row_hi && col >= use_col_lo && col <= use_col_hi;
      };
      // The foreground cells' bounding box there: whole 8-byte words of the
      // sampled rows tested at once (most of a frame is background).
      int row_lo = rows, row_hi = -1, col_lo = cols, col_hi = -1;
      for (int row = use_row_lo; row <= use_row_hi && use_col_lo <= use_col_hi; ++row) {
        const std::uint8_t* line = m.row(step / 2 + row * step);
        const int width = std::min(m.width, step / 2 + use_col_hi * step + 1);
        int first = -1, last = -1;
        int x = use_col_lo * step;
        for (; x + 8 <= width; x += 8) {
          std::uint64_t word;
          std::memcpy(&word, line + x, 8);
          if (word == 0) continue;
          for (int k = 0; k < 8; ++k)
            if (line[x + k] != 0 && (x + k) % step == step / 2) {
              if (first < 0) first = x + k;
              last = x + k;
            }
        }
        for (; x < width; ++x)
          if (line[x] != 0 && x % step == step / 2) {
            if (first < 0) first = x;
            last = x;
          }
        if (last >= 0) {
          row_lo = std::min(row_lo, row);
          row_hi = row;
          col_lo = std::min(col_lo, (first - step / 2) / step);
          col_hi = std::max(col_hi, (last - step / 2) / step);
        }
      }
      if (row_hi >= 0) {
        row_lo = std::max(0, row_lo - kChamferPlateauCells);
        row_hi = std::min(rows - 1, row_hi + kChamferPlateauCells);
        col_lo = std::max(0, col_lo - kChamferPlateauCells);
        col_hi = std::min(cols - 1, col_hi + kChamferPlateauCells);
        for (int row = row_lo; row <= row_hi; ++row) {
          const std::uint8_t* line = m.row(step / 2 + row * step);
          float* line_d = d + row * cols;
          for (int col = col_lo; col <= col_hi; ++col)
            line_d[col] = line[step / 2 + col * step] != 0 && used(row, col) ? 0.0f : plateau;
        }
        // Two-pass chamfer distance (8 neighbours), in pixels, over the
        // window. Each pass takes a row's three neighbours in the finished
        // row first (independent: vectorised), then runs along the row (the
        // one serial dependency); min is exact, so this is the textbook
        // two-pass result (a shortest 8-neighbour path between two cells
        // of a rectangle stays in it).
        for (int row = row_lo; row <= row_hi; ++row) {
          float* line_d = d + row * cols;
          if (row > row_lo) {
            const float* up = line_d - cols;
            line_d[col_lo] = std::min(line_d[col_lo], up[col_lo] + w1);
            if (col_hi > col_lo) line_d[col_lo] = std::min(line_d[col_lo], up[col_lo + 1] + w2);
            for (int col = col_lo + 1; col < col_hi; ++col)
              line_d[col] = std::min(std::min(line_d[col], up[col] + w1), std::min(up[col - 1], up[col + 1]) + w2);
            if (col_hi > col_lo)
              line_d[col_hi] = std::min(std::min(line_d[col_hi], up[col_hi] + w1), up[col_hi - 1] + w2);
          }
          for (int col = col_lo + 1; col <= col_hi; ++col) line_d[col] = std::min(line_d[col], line_d[col - 1] + w1);
        }
        for (int row = row_hi; row >= row_lo; --row) {
          float* line_d = d + row * cols;
          if (row < row_hi) {
            const float* down = line_d + cols;
            line_d[col_hi] = std::min(line_d[col_hi], down[col_hi] + w1);
            if (col_hi > col_lo) line_d[col_hi] = std::min(line_d[col_hi], down[col_hi - 1] + w2);
            for (int col = col_hi - 1; col > col_lo; --col)
              line_d[col] = std::min(std::min(line_d[col], down[col] + w1), std::min(down[col + 1], down[col - 1]) + w2);
            if (col_hi > col_lo)
              line_d[col_lo] = std::min(std::min(line_d[col_lo], down[col_lo] + w1), down[col_lo + 1] + w2);
          }
          for (int col = col_hi - 1; col >= col_lo; --col) line_d[col] = std::min(line_d[col], line_d[col + 1] + w1);
        }
      }
      r.outside_row_lo[c] = row_lo;
      r.outside_row_hi[c] = row_hi;
      r.outside_col_lo[c] = col_lo;
      r.outside_col_hi[c] = col_hi;
      r.outside_valid[c] = true;
      ++r.outside_cameras;
    }
  }
  return n;
}

void PoseFitter::clear_silhouettes() {
  if (ws_) {
    ws_->sil.active_count = 0;
    ws_->sil.outside_valid.fill(false);
    ws_->sil.outside_cameras = 0;
  }
}

int PoseFitter::camera_count() const { return ws_ ? ws_->sil.cameras : 0; }

}  // namespace hullcap::fit
