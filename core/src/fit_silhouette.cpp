// The silhouette-consistency term of the fit: the viewing ray through a
// sampled foreground pixel must hit the model. A ray's score against a
// segment is its normalised miss distance from the segment's oriented
// bounding ellipsoid, in closed form: in the ellipsoid's normalised frame
// (semi-axes scaled to 1) the ray is a line u(t) = u0 + t e, its closest
// approach to the centre is m = |u(t*)|, t* = -u0.e / e.e, and it hits
// when m < 1. The score k_s (m - 1) is in metres (k_s = the median semi-axis).
// Because t* minimises |u(t)|, dm/dq at the fixed point x = o + t* dir is
// the whole derivative (envelope theorem): the Jacobian has the same form as
// a voxel's, with the gradient (u / a) / m mapped to the world.
//
// Phantom volumes of the visual hull project inside every silhouette, so a
// model limb placed in one pays nothing in the voxel term; but then the
// true limb's pixels are not covered in some camera, and their rays miss.

#include <algorithm>
#include <cmath>

#include "fit_workspace.hpp"

namespace hullcap::fit {

namespace {
// Unit world direction of grid ray `ray` of camera c (not stored: memory).
inline Eigen::Vector3d ray_direction(const SilhouetteRays& r, int ray, int c) {
  const Eigen::Vector3d d(r.normalized[ray].x(), r.normalized[ray].y(), 1.0);
  return (r.world_R_camera[c] * d).normalized();
}
}  // namespace

using Eigen::Matrix3d;
using Eigen::Vector3d;

void silhouette_shape(FitWorkspace& ws) {
  for (int s = 0; s < body::kSegments; ++s) {
    Vector3d a = ws.obe[s].semi_axes * ws.config.silhouette_axis_scale;
    ws.sil.inv_axes[s] = a.cwiseInverse();
    std::sort(a.data(), a.data() + 3);
    ws.sil.scale[s] = a[1];
    ws.sil.max_axis[s] = a[2];
  }
}

void silhouette_prepare(FitWorkspace& ws) {
  SilhouetteRays& r = ws.sil;
  for (int s = 0; s < body::kSegments; ++s) {
    const Vector3d& inv_a = r.inv_axes[s];
    r.normalise[s] = inv_a.asDiagonal() * ws.segment_R_world[s];
    for (int c = 0; c < r.cameras; ++c) {
      const Vector3d p = ws.segment_R_world[s] * (r.centre[c] - ws.segment_t[s]) - ws.obe[s].center_local;
      r.centre_local[c][s] = p.cwiseProduct(inv_a);
      r.to_obe_centre[c][s] = ws.obe_centre_world[s] - r.centre[c];
      // The kernel's line: u0 + t N d with d = (x, y, 1) in the camera frame.
      const Matrix3d n = r.normalise[s] * r.world_R_camera[c];
      r.camera_to_normalised[c][s] = n;
      kernels::RaySegment& k = r.kernel[c][s];
      for (int row = 0; row < 3; ++row)
        for (int col = 0; col < 3; ++col) k.n[row * 3 + col] = static_cast<float>(n(row, col));
      for (int j = 0; j < 3; ++j) k.u0[j] = static_cast<float>(r.centre_local[c][s][j]);
      k.scale = static_cast<float>(r.scale[s]);
    }
  }
}

double ray_score(const FitWorkspace& ws, int slot, int s, Vector3d* grad, Vector3d* point) {
  const SilhouetteRays& r = ws.sil;
  const int ray = r.active[slot];
  const int c = r.camera[ray];
  const Vector3d dir = ray_direction(r, ray, c);
  const Vector3d e = r.normalise[s] * dir;
  const Vector3d& u0 = r.centre_local[c][s];
  const double t = -u0.dot(e) / e.squaredNorm();
  const Vector3d u = u0 + t * e;
  const double m = u.norm();
  const double k = r.scale[s];
  if (grad) {
    if (m > 1e-12) {
      const Vector3d g_local = u.cwiseProduct(r.inv_axes[s]) / m;
      *grad = k * (ws.segment_R_world[s].transpose() * g_local);
    } else {
      grad->setZero();
    }
  }
  if (point) *point = r.centre[c] + t * dir;
  return k * (m - 1.0);
}

int closest_segment_ray_reference(const FitWorkspace& ws, int slot, int guess, double& best) {
  const SilhouetteRays& r = ws.sil;
  const int ray = r.active[slot];
  const int c = r.camera[ray];
  const Vector3d dir = ray_direction(r, ray, c);
  int best_s = guess;
  best = ray_score(ws, slot, guess, nullptr, nullptr);
  // A ray that hits its guess costs nothing whichever segment is closest
  // (the residual is 0 for every score <= 0): most rays stop here.
  if (best <= 0) return best_s;
  for (int s = 0; s < body::kSegments; ++s) {
    if (s == guess) continue;
    // m >= (distance of the line from the OBE centre) / (largest semi-axis).
    const double delta = r.to_obe_centre[c][s].cross(dir).norm();
    const double bound = r.scale[s] * (delta / r.max_axis[s] - 1.0);
    if (bound >= best) continue;
    const double v = ray_score(ws, slot, s, nullptr, nullptr);
    if (v < best) {
      best = v;
      best_s = s;
    }
  }
  return best_s;
}

}  // namespace hullcap::fit
