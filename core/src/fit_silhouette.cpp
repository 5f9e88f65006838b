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
#include <numbers>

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
    ws.sil.ellipsoid_R_segment[s].setIdentity();
    ws.sil.centre_segment[s] = ws.obe[s].center_local;
    Vector3d half = ws.obe[s].semi_axes;
    if (ws.mesh && ws.config.silhouette_tilt) {
      // The OBE's long axis is the segment's; a mesh whose centre line slopes
      // in the segment frame (the foot: tall at the heel, flat at the toes)
      // leaves the OBE's ends off the surface, and at the true pose rays at
      // the toes and the heel miss it: the fit tilts the foot to cover them
      // (ankle dorsiflexion -3 deg from the truth, docs/fitting.md "Angle
      // errors per DOF"). Tilt the ray ellipsoid along the least-squares
      // slope of the other two coordinates over the long one, then bound
      // the vertices in that frame.
      int n = 0;
      int axis = 0;
      ws.obe[s].semi_axes.maxCoeff(&axis);
      const int o1 = (axis + 1) % 3, o2 = (axis + 2) % 3;
      double sx = 0, sxx = 0, s1 = 0, s2 = 0, sx1 = 0, sx2 = 0;
      for (int i = 0; i < ws.mesh->vertex_count; ++i) {
        if (ws.mesh->vertex_segment[i] != s) continue;
        const Vector3d v = ws.mesh->vertex_local[i];
        ++n;
        sx += v[axis];
        sxx += v[axis] * v[axis];
        s1 += v[o1];
        s2 += v[o2];
        sx1 += v[axis] * v[o1];
        sx2 += v[axis] * v[o2];
      }
      const double den = n * sxx - sx * sx;
      if (n > 3 && den > 1e-12) {
        const double k1 = (n * sx1 - sx * s1) / den, k2 = (n * sx2 - sx * s2) / den;
        if (std::hypot(k1, k2) > std::tan(0.5 * std::numbers::pi / 180.0)) {
          Vector3d long_axis = Vector3d::Zero();
          long_axis[axis] = 1;
          long_axis[o1] = k1;
          long_axis[o2] = k2;
          long_axis.normalize();
          // Rows: the ellipsoid's axes in the segment frame (the long one
          // tilted, the others kept as close to the segment's as possible).
          Vector3d e1 = Vector3d::Zero();
          e1[o1] = 1;
          e1 = (e1 - e1.dot(long_axis) * long_axis).normalized();
          const Vector3d e2 = long_axis.cross(e1);
          Matrix3d rows;
          rows.row(axis) = long_axis.transpose();
          rows.row(o1) = e1.transpose();
          rows.row(o2) = e2.transpose();
          // Keep a right-handed frame whatever the axis order.
          if (rows.determinant() < 0) rows.row(o2) = -rows.row(o2);
          Vector3d lo = Vector3d::Constant(1e300), hi = Vector3d::Constant(-1e300);
          for (int i = 0; i < ws.mesh->vertex_count; ++i) {
            if (ws.mesh->vertex_segment[i] != s) continue;
            const Vector3d u = rows * ws.mesh->vertex_local[i];
            lo = lo.cwiseMin(u);
            hi = hi.cwiseMax(u);
          }
          ws.sil.ellipsoid_R_segment[s] = rows;
          ws.sil.centre_segment[s] = rows.transpose() * (0.5 * (lo + hi));
          half = 0.5 * (hi - lo);
        }
      }
    }
    Vector3d a = half * ws.config.silhouette_axis_scale;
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
    const Matrix3d& tilt = r.ellipsoid_R_segment[s];
    r.normalise[s] = inv_a.asDiagonal() * tilt * ws.segment_R_world[s];
    const Vector3d centre_world = ws.segment_t[s] + ws.segment_R_world[s].transpose() * r.centre_segment[s];
    for (int c = 0; c < r.cameras; ++c) {
      const Vector3d p = tilt * (ws.segment_R_world[s] * (r.centre[c] - ws.segment_t[s]) - r.centre_segment[s]);
      r.centre_local[c][s] = p.cwiseProduct(inv_a);
      r.to_obe_centre[c][s] = centre_world - r.centre[c];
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
      *grad = k * (ws.segment_R_world[s].transpose() * (r.ellipsoid_R_segment[s].transpose() * g_local));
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
