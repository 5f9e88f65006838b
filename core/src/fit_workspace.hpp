#pragma once
// Private to the fitting code (core/src/fit*.cpp): the workspace sized at
// init and the building blocks (ellipsoid distance, mesh distance tables,
// kinematic twists) that tests reach through fit.hpp.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "fit_kernels.hpp"
#include "hullcap/core/body_model.hpp"
#include "hullcap/core/camera.hpp"
#include "hullcap/core/fit.hpp"

namespace hullcap::fit {

// First-order distance from p (ellipsoid frame, centred) to the ellipsoid
// with semi-axes a: (|p/a| - 1) / |grad |p/a||; exact on the axes, negative
// inside. Gradient (d/dp) in `grad` when not null.
double ellipsoid_distance(const Eigen::Vector3d& p, const Eigen::Vector3d& a, Eigen::Vector3d* grad);

// The same with the inverse semi-axes and the smallest semi-axis given
// (precomputed per shape: the hot path of the OBE stage). Same arithmetic.
inline double ellipsoid_distance_inv(const Eigen::Vector3d& p, const Eigen::Vector3d& inv_a, double min_axis,
                                     Eigen::Vector3d* grad) {
  const Eigen::Vector3d u = p.cwiseProduct(inv_a);
  const double r = u.norm();
  const Eigen::Vector3d q = u.cwiseProduct(inv_a);
  const double qn = q.norm();
  if (r < 1e-9 || qn < 1e-12) {
    if (grad) grad->setZero();
    return -min_axis;
  }
  const double d = (r - 1.0) * r / qn;
  if (grad) {
    const Eigen::Vector3d q_over_a2 = q.cwiseProduct(inv_a).cwiseProduct(inv_a);
    *grad = ((2.0 * r - 1.0) / (r * qn)) * q - ((r * r - r) / (qn * qn * qn)) * q_over_a2;
  }
  return d;
}

// Exact distance from p to the triangle (a, b, c) (unsigned).
double point_triangle_distance_sq(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                  const Eigen::Vector3d& b, const Eigen::Vector3d& c);

// Signed distance to one segment's mesh, sampled on a grid in the segment's
// frame (negative inside; sign by ray parity), read back trilinearly.
struct DistanceTable {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // centre of cell (0, 0, 0)
  double cell = 0.015;
  int nx = 0, ny = 0, nz = 0;
  std::vector<float> value;  // x fastest
  // False when p is outside the table (then d and grad are untouched).
  bool sample(const Eigen::Vector3d& p, double& d, Eigen::Vector3d* grad) const;
};
void build_distance_table(const body::BodyMesh& mesh, int segment, double cell, double margin,
                          DistanceTable& out);

// Inline: the mesh stage samples it for every voxel and along every ray.
inline bool DistanceTable::sample(const Eigen::Vector3d& p, double& d, Eigen::Vector3d* grad) const {
  if (nx < 2 || ny < 2 || nz < 2) return false;
  const Eigen::Vector3d g = (p - origin) / cell;
  if (!(g.x() >= 0 && g.y() >= 0 && g.z() >= 0)) return false;
  const int ix = static_cast<int>(g.x()), iy = static_cast<int>(g.y()), iz = static_cast<int>(g.z());
  if (ix >= nx - 1 || iy >= ny - 1 || iz >= nz - 1) return false;
  const double fx = g.x() - ix, fy = g.y() - iy, fz = g.z() - iz;
  const std::size_t sx = 1, sy = static_cast<std::size_t>(nx), sz = static_cast<std::size_t>(nx) * ny;
  const std::size_t i0 = ix + sy * iy + sz * iz;
  const double c000 = value[i0], c100 = value[i0 + sx], c010 = value[i0 + sy], c110 = value[i0 + sx + sy];
  const double c001 = value[i0 + sz], c101 = value[i0 + sx + sz], c011 = value[i0 + sy + sz],
               c111 = value[i0 + sx + sy + sz];
  const double c00 = c000 + fx * (c100 - c000), c10 = c010 + fx * (c110 - c010);
  const double c01 = c001 + fx * (c101 - c001), c11 = c011 + fx * (c111 - c011);
  const double c0 = c00 + fy * (c10 - c00), c1 = c01 + fy * (c11 - c01);
  d = c0 + fz * (c1 - c0);
  if (grad) {
    const double dz = c1 - c0;
    const double dy = (1 - fz) * (c10 - c00) + fz * (c11 - c01);
    const double dx0 = (1 - fy) * (c100 - c000) + fy * (c110 - c010);
    const double dx1 = (1 - fy) * (c101 - c001) + fy * (c111 - c011);
    const double dx = (1 - fz) * dx0 + fz * dx1;
    *grad = Eigen::Vector3d(dx, dy, dz) / cell;
  }
  return true;
}


// The silhouette term's rays (sized by set_cameras(); per frame: the active
// subset; per pose: the camera centres in each segment's normalised frame).
struct SilhouetteRays {
  int cameras = 0;
  std::array<Eigen::Vector3d, kMaxFitCameras> centre{};  // camera centres, world
  std::array<int, kMaxFitCameras> width{}, height{};
  std::array<int, kMaxFitCameras> first{}, count{};      // the camera's grid rays in normalized/pixel
  std::array<int, kMaxFitCameras> grid_cols{};            // grid rays per image row (row-major from first)
  std::vector<std::int16_t> pixel_x, pixel_y;
  std::vector<std::uint8_t> camera;                       // camera of every grid ray
  std::vector<Eigen::Vector2f> normalized;                // (x, y) of the ray (x, y, 1) in the camera frame
  std::array<Eigen::Matrix3d, kMaxFitCameras> world_R_camera{};
  // Per frame.
  std::vector<std::int32_t> active;                       // grid rays of foreground pixels
  int active_count = 0;
  std::vector<std::uint8_t> assignment;                   // per active ray: its segment
  std::vector<float> score;                               // per active ray: k_s (m - 1)
  // Per frame, per active ray (padded to kernels::kPad): its camera-frame
  // direction (x, y, 1), for the vectorised kernel; the active rays of
  // camera c are the slots [camera_begin[c], camera_begin[c + 1]).
  std::vector<float> ray_x, ray_y;
  std::array<int, kMaxFitCameras + 1> camera_begin{};
  // Partial fits (some segments frozen): per active ray, the best of the
  // frozen segments (score <= 0: one of them hits, the ray costs nothing).
  std::vector<float> fixed_score;
  std::vector<std::uint8_t> fixed_segment;
  // Per pose: A^-1 (R (o_c - t_s) - c_s) and diag(1/a) R per segment.
  std::array<std::array<Eigen::Vector3d, body::kSegments>, kMaxFitCameras> centre_local{};
  std::array<std::array<Eigen::Vector3d, body::kSegments>, kMaxFitCameras> to_obe_centre{};
  std::array<Eigen::Matrix3d, body::kSegments> normalise{};
  // Per pose, per camera and segment: the kernel's float parameters, and
  // N = diag(1/a) segment_R_world world_R_camera in double (a camera-frame
  // direction d into the OBE's normalised frame: the double re-score).
  std::array<std::array<kernels::RaySegment, kernels::kSlots>, kMaxFitCameras> kernel{};
  std::array<std::array<Eigen::Matrix3d, body::kSegments>, kMaxFitCameras> camera_to_normalised{};
  // Per shape: metric scale k_s of the normalised miss and the largest semi-axis.
  std::array<double, body::kSegments> scale{}, max_axis{};
  std::array<Eigen::Vector3d, body::kSegments> inv_axes{};  // 1 / (OBE semi-axes x silhouette_axis_scale)
  // Per shape: the ray ellipsoid's frame in the segment frame (identity but
  // for a segment whose mesh is not symmetric about its OBE's axes: the foot,
  // tilted along the slope of its centre line) and its centre (segment frame).
  std::array<Eigen::Matrix3d, body::kSegments> ellipsoid_R_segment{};
  std::array<Eigen::Vector3d, body::kSegments> centre_segment{};
  // Mesh-tight rays (FitConfig::silhouette_mesh_rays, mesh stage), per shape,
  // in the OBE's frame (segment axes, centred on the OBE): the bound
  // ellipsoid (the OBE scaled to hold every mesh vertex) and sphere (radius
  // about the OBE centre), which pre-filter the segments a ray is marched
  // against, and the inner ellipsoid (inside the table's negative region: a
  // ray through it hits without a march).
  bool mesh_ready = false;
  std::array<Eigen::Vector3d, body::kSegments> mesh_bound_inv_axes{}, mesh_inner_inv_axes{};
  std::array<double, body::kSegments> mesh_bound_min_axis{}, mesh_bound_radius{};
  // Per pose: camera centre c in segment s's OBE frame, R_s (o_c - t_s) - centre_s.
  std::array<std::array<Eigen::Vector3d, body::kSegments>, kMaxFitCameras> mesh_camera_local{};
  // Per active ray, from the last full (not partial) mesh-ray cost: its score
  // in double and the minimising point's t along it, so that the normal
  // equations at that pose need not march the missing rays again.
  std::vector<double> mesh_score, mesh_t;
  bool mesh_cache_valid = false;
  // Model -> silhouette term (FitConfig::silhouette_model_weight): per
  // camera, the intrinsics and camera_R_world, and per frame, on the rays'
  // grid (same indexing: first[c] + row * grid_cols[c] + col), the distance
  // in pixels from each grid pixel to the nearest foreground grid pixel.
  std::array<Intrinsics, kMaxFitCameras> intrinsics{};
  std::array<Eigen::Matrix3d, kMaxFitCameras> camera_R_world{};
  std::array<int, kMaxFitCameras> grid_rows{};
  std::vector<float> outside_px;
  std::array<bool, kMaxFitCameras> outside_valid{};
  // The grid window each map was computed over (inclusive; empty when lo >
  // hi): every cell outside it is at the plateau (set_silhouettes).
  std::array<int, kMaxFitCameras> outside_row_lo{}, outside_row_hi{}, outside_col_lo{}, outside_col_hi{};
  float outside_plateau_px = 0;
  int outside_cameras = 0;  // cameras with a valid map this frame
};

struct FitWorkspace {
  FitConfig config;
  body::BodyShape shape;
  std::unique_ptr<body::BodyMesh> mesh;
  std::array<body::Ellipsoid, body::kSegments> obe{};
  std::array<DistanceTable, body::kSegments> tables;
  bool tables_built = false;
  std::array<Eigen::Vector3d, body::kSegments> obe_inv_axes{};  // 1 / OBE semi-axes (per shape)
  std::array<double, body::kSegments> obe_min_axis{};
  std::array<double, body::kSegments> cull_radius{};  // |semi axes|: bounds the segment around the OBE centre
  std::array<double, body::kSegments> sqrt_weight{};
  // DOFs that move each segment (its own and its ancestors'), in order.
  std::array<std::array<std::int8_t, body::kDofs>, body::kSegments> chain{};
  std::array<int, body::kSegments> chain_length{};
  bool numeric_twists = false;  // fall back when the analytic twists disagree with FK
  bool mesh_wide_pass = false;  // the mesh stage with robust_scale_m (PoseFitter::fit's first mesh pass)
  bool robust_active = true;    // off during the initialisation search (far voxels must pull)

  // Per pose (filled by prepare()).
  body::Skeleton skeleton;
  std::array<Eigen::Matrix3d, body::kSegments> segment_R_world;
  std::array<Eigen::Vector3d, body::kSegments> segment_t;      // world position of the origin
  std::array<Eigen::Vector3d, body::kSegments> obe_centre_world;
  // The same as float arrays of 16 (the 16th far away), for the vectorised
  // bounding-sphere pre-test of the voxel assignment; cull_radius_f per shape.
  Eigen::Array<float, 16, 1> cull_cx = Eigen::Array<float, 16, 1>::Constant(1e18f);
  Eigen::Array<float, 16, 1> cull_cy = Eigen::Array<float, 16, 1>::Constant(1e18f);
  Eigen::Array<float, 16, 1> cull_cz = Eigen::Array<float, 16, 1>::Constant(1e18f);
  Eigen::Array<float, 16, 1> cull_radius_f = Eigen::Array<float, 16, 1>::Zero();
  std::array<Eigen::Vector3d, body::kDofs> twist_v, twist_w;  // point velocity v + w x p per unit DOF

  // The visual hull as a grid (per frame): 0 inside, distance outside.
  struct HullGrid {
    Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // centre of cell (0, 0, 0)
    double cell = 0.04;
    int nx = 0, ny = 0, nz = 0;
    bool valid = false;
    std::vector<float> distance;
    std::vector<std::uint8_t> state;   // 0 unknown, 1 hull, 2 exterior
    std::vector<std::int32_t> queue;
  } hull;
  std::vector<Eigen::Vector3d> vertices;  // posed mesh vertices (per pose)
  // Priors of the current fit: cost sum_k w_k (q_k - target_k)^2, two terms.
  body::Pose temporal_target = body::Pose::Zero();
  std::array<double, body::kDofs> temporal_weight{};
  std::array<double, body::kDofs> axial_weight{};

  SilhouetteRays sil;

  // Per voxel (capacity max_voxels + kernels::kPad).
  std::vector<std::uint8_t> assignment;
  std::vector<float> distance;

  // The vectorised OBE stage (fit_kernels.hpp): the kernels the CPU runs,
  // the per-pose segment parameters, the used voxels as float arrays
  // (loaded once per call into the fitter: `voxels_loaded` is cleared at
  // every entry) and the same sorted by segment for the normal equations.
  const kernels::Kernels* kern = nullptr;
  std::array<kernels::VoxelSegment, kernels::kSlots> voxel_kernel{};
  std::array<std::int8_t, body::kSegments> all_segments{};
  bool voxels_loaded = false;
  const Eigen::Vector3f* voxels_source = nullptr;
  std::size_t voxels_source_size = 0;
  int voxels_used = 0;
  std::vector<float> vx, vy, vz;
  std::vector<float> sorted_x, sorted_y, sorted_z;

  // Partial fit (a DOF mask that freezes whole segments, e.g. the arm
  // re-seeding): the frozen segments do not move, so every voxel's best
  // frozen segment and distance are computed once per fit and only the
  // moving segments are tested per pose. Same argmin, less work.
  double last_data_cost = 0;  // D (no priors) at the pose the last run_lm / run_gradient left
  bool partial = false;
  std::array<bool, body::kSegments> moving{};
  std::array<std::int8_t, body::kSegments> moving_list{}, fixed_list{};
  int moving_count = 0, fixed_count = 0;
  // ... and the model-inside-the-silhouettes term over the frozen
  // segments' vertices (they do not move: their sum is a constant).
  double fixed_model_silhouette_cost = 0;
  double last_ray_cost = 0;  // the silhouette rays' part of the last evaluate_cost()
  std::vector<double> fixed_distance;        // per voxel (mesh stage)
  std::vector<float> fixed_distance_f;       // per voxel (OBE stage, the kernel's start)
  std::vector<std::uint8_t> fixed_segment;   // per voxel
};

// Silhouette rays (core/src/fit_silhouette.cpp). Per pose (after the
// segment frames are set): the per-camera, per-segment quantities.
void silhouette_prepare(FitWorkspace& ws);
// Score of active ray `slot` against segment s: k_s (m - 1), m = the
// smallest normalised distance of the ray from the segment's OBE centre
// (m < 1: the ray hits). With `grad`: the world gradient of the score with
// respect to a motion of the segment, evaluated at the ray's closest point
// `point` (d score / d q_k = -grad . (v_k + w_k x point)).
double ray_score(const FitWorkspace& ws, int slot, int s, Eigen::Vector3d* grad, Eigen::Vector3d* point);
// The segment with the lowest score in double, in each ellipsoid's frame
// (bounding-sphere culling, `guess` first, which is returned when it hits):
// the reference for the float kernel (fit_kernels.hpp), for tests.
int closest_segment_ray_reference(const FitWorkspace& ws, int slot, int guess, double& best);
// Per-shape constants (scale, max_axis) from the OBEs.
void silhouette_shape(FitWorkspace& ws);
// Mesh-tight rays (FitConfig::silhouette_mesh_rays): per shape, once the
// distance tables are built, the bound and inner ellipsoids.
void silhouette_mesh_shape(FitWorkspace& ws);
// Score of active ray `slot` against segment s's mesh: the smallest value of
// its distance table along the ray (<= 0: the ray hits; a ray through the
// inner ellipsoid scores -kMeshRayInnerHit without a march), at most the
// table's margin (flat beyond). grad / point as for ray_score, at the
// minimising point.
// `t_out`: the minimising point's distance along the ray (marched rays only).
double mesh_ray_score(const FitWorkspace& ws, int slot, int s, Eigen::Vector3d* grad, Eigen::Vector3d* point,
                      double* t_out = nullptr);
// grad / point of mesh_ray_score at the point t along the ray (its t_out).
void mesh_ray_gradient(const FitWorkspace& ws, int slot, int s, double t, Eigen::Vector3d* grad,
                       Eigen::Vector3d* point);
// The segment of `list` with the lowest mesh score, from (start_segment,
// start_score) (a ray that hits its start costs nothing: returned at once).
int closest_segment_mesh_ray(const FitWorkspace& ws, int slot, const std::int8_t* list, int count,
                             int start_segment, double start_score, double& best, double* best_t);
constexpr double kMeshRayInnerHit = 1e-3;

// Twists of every DOF at a pose: analytic (from the joint rotation orders of
// body_model.hpp) or by central differences of forward_kinematics.
void analytic_twists(const body::BodyShape& shape, const body::Pose& pose, const body::Skeleton& sk,
                     std::array<Eigen::Vector3d, body::kDofs>& v, std::array<Eigen::Vector3d, body::kDofs>& w);
void numeric_twists(const body::BodyShape& shape, const body::Pose& pose,
                    std::array<Eigen::Vector3d, body::kDofs>& v, std::array<Eigen::Vector3d, body::kDofs>& w);

}  // namespace hullcap::fit
