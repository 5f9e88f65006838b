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
      if (r.mesh_ready)
        r.mesh_camera_local[c][s] = ws.segment_R_world[s] * (r.centre[c] - ws.segment_t[s]) - ws.obe[s].center_local;
    }
  }
}

void silhouette_mesh_shape(FitWorkspace& ws) {
  SilhouetteRays& r = ws.sil;
  r.mesh_ready = false;
  if (!ws.tables_built || !ws.mesh) return;
  // Directions on the unit sphere (Fibonacci lattice) for the inner scale.
  constexpr int kDirections = 400;
  const double golden = std::numbers::pi * (3.0 - std::sqrt(5.0));
  for (int s = 0; s < body::kSegments; ++s) {
    const Vector3d& a = ws.obe[s].semi_axes;
    const Vector3d& centre = ws.obe[s].center_local;
    // Bound: the OBE scaled to hold every vertex of the segment (so the mesh,
    // in their convex hull), and the sphere around the centre that does.
    double outer = 0, radius_out = 0;
    for (int i = 0; i < ws.mesh->vertex_count; ++i) {
      if (ws.mesh->vertex_segment[i] != s) continue;
      outer = std::max(outer, (ws.mesh->vertex_local[i] - centre).cwiseQuotient(a).norm());
      radius_out = std::max(radius_out, (ws.mesh->vertex_local[i] - centre).norm());
    }
    const Vector3d bound = a * std::max(outer, 1e-3);
    r.mesh_bound_inv_axes[s] = bound.cwiseInverse();
    r.mesh_bound_min_axis[s] = bound.minCoeff();
    r.mesh_bound_radius[s] = radius_out;
    // Inner: march out from the centre along each direction (in the OBE's
    // normalised frame) to the table's zero; the smallest such radius, less
    // 3 %, scales the OBE to an ellipsoid inside the mesh (as the table sees it).
    const DistanceTable& table = ws.tables[s];
    double inner = 0;
    double d0;
    if (table.sample(centre, d0, nullptr) && d0 < 0) {
      inner = 1e300;
      for (int k = 0; k < kDirections && inner > 0; ++k) {
        const double z = 1.0 - 2.0 * (k + 0.5) / kDirections, rho = std::sqrt(1.0 - z * z);
        const Vector3d u(rho * std::cos(golden * k), rho * std::sin(golden * k), z);
        double radius = 0;
        for (; radius < inner && radius < 2.0; radius += 0.01) {
          double d;
          if (!table.sample(centre + a.cwiseProduct(radius * u), d, nullptr) || d >= 0) break;
        }
        inner = std::min(inner, radius);
      }
      inner *= 0.97;
    }
    r.mesh_inner_inv_axes[s] = inner > 1e-3 ? Vector3d((a * inner).cwiseInverse()) : Vector3d::Constant(1e9);
  }
  r.mesh_ready = true;
}

void mesh_ray_gradient(const FitWorkspace& ws, int slot, int s, double t, Vector3d* grad, Vector3d* point) {
  const SilhouetteRays& r = ws.sil;
  const int ray = r.active[slot];
  const int c = r.camera[ray];
  const Vector3d dir = ray_direction(r, ray, c);
  const Matrix3d& segment_R_world = ws.segment_R_world[s];
  const Vector3d d = segment_R_world * dir;
  const DistanceTable& table = ws.tables[s];
  const Vector3d base = r.mesh_camera_local[c][s] + ws.obe[s].center_local;
  if (grad) {
    // The trilinear table is only C0 across cell faces, and the minimum often
    // sits on a face (a kink: the slope along the ray changes sign there).
    // Moving the segment keeps it on the face, so its derivative is the
    // tangential gradient, shared by both sides: the mix of the two one-sided
    // gradients with no slope along the ray. Away from a face both sides agree.
    constexpr double kSide = 1e-4;
    double v;
    Vector3d g_before = Vector3d::Zero(), g_after = Vector3d::Zero();
    const bool ok_before = table.sample(base + (t - kSide) * d, v, &g_before);
    const bool ok_after = table.sample(base + (t + kSide) * d, v, &g_after);
    if (ok_before && ok_after) {
      const double a_before = g_before.dot(d), a_after = g_after.dot(d);
      const double mix = a_before < 0 && a_after > 0 ? a_before / (a_before - a_after) : 0.5;
      *grad = segment_R_world.transpose() * (g_before + mix * (g_after - g_before));
    } else if (table.sample(base + t * d, v, &g_before)) {
      *grad = segment_R_world.transpose() * g_before;
    } else {
      grad->setZero();
    }
  }
  if (point) *point = r.centre[c] + t * dir;
}

double mesh_ray_score(const FitWorkspace& ws, int slot, int s, Vector3d* grad, Vector3d* point, double* t_out) {
  const SilhouetteRays& r = ws.sil;
  const int ray = r.active[slot];
  const int c = r.camera[ray];
  const Vector3d dir = ray_direction(r, ray, c);
  const Matrix3d& segment_R_world = ws.segment_R_world[s];
  const Vector3d d = segment_R_world * dir;  // unit, OBE frame
  const Vector3d& p0 = r.mesh_camera_local[c][s];
  {
    // Through the inner ellipsoid: a hit (no gradient: hits have no residual).
    const Vector3d u0 = p0.cwiseProduct(r.mesh_inner_inv_axes[s]), e = d.cwiseProduct(r.mesh_inner_inv_axes[s]);
    const double t = -u0.dot(e) / e.squaredNorm();
    if ((u0 + t * e).squaredNorm() < 1.0) {
      if (grad) grad->setZero();
      if (point) *point = r.centre[c] + t * dir;
      return -kMeshRayInnerHit;
    }
  }
  // The ray's span over the table's box (segment frame: base + t d).
  const DistanceTable& table = ws.tables[s];
  const Vector3d base = p0 + ws.obe[s].center_local;
  const double off_table = ws.config.mesh_table_margin_m;
  double t_lo = -1e300, t_hi = 1e300;
  {
    // (a thousandth of a cell inside, so that rounding never puts the ends off it)
    const Vector3d box_lo = table.origin + Vector3d::Constant(1e-3 * table.cell);
    const Vector3d box_hi = table.origin + table.cell * Vector3d(table.nx - 1.001, table.ny - 1.001, table.nz - 1.001);
    for (int k = 0; k < 3; ++k) {
      if (std::abs(d[k]) < 1e-12) {
        if (base[k] < box_lo[k] || base[k] > box_hi[k]) t_lo = 1e300;
        continue;
      }
      double t0 = (box_lo[k] - base[k]) / d[k], t1 = (box_hi[k] - base[k]) / d[k];
      if (t0 > t1) std::swap(t0, t1);
      t_lo = std::max(t_lo, t0);
      t_hi = std::min(t_hi, t1);
    }
  }
  // A ray farther than the table's margin from the mesh scores the margin,
  // flat (no gradient): the minimum would sit at the table's edge, where
  // it is not stationary. The OBE stage before pulls on such rays.
  const auto far = [&]() {
    if (grad) grad->setZero();
    if (point) *point = r.centre[c] + std::max(0.0, -p0.dot(d)) * dir;
    return off_table;
  };
  if (!(t_lo < t_hi) || t_hi <= 0) return far();
  t_lo = std::max(t_lo, 0.0);
  // f(t) = table(base + t d) is about 1-Lipschitz and, the segments being
  // near convex, unimodal: first the point nearest the OBE centre (most rays
  // that reach a segment hit it there), then sphere tracing from the entry
  // (steps 0.9 f(t), at least silhouette_mesh_step_m: no value <= 0 is
  // skipped), then a golden-section search between the best sample's
  // neighbours.
  const double h = ws.config.silhouette_mesh_step_m;
  const auto f = [&](double t) {
    double v;
    return table.sample(base + t * d, v, nullptr) ? v : off_table;
  };
  const double t_near = std::clamp(-p0.dot(d), t_lo, t_hi);
  double best = f(t_near), best_t = t_near;
  if (best > 0) {
    best = 1e300;  // the bracket comes from the march's samples alone
    double before = t_lo, after = t_hi, previous = t_lo;
    bool want_after = false;
    for (double t = t_lo;;) {
      const double v = f(t);
      if (want_after) {
        after = t;
        want_after = false;
      }
      if (v < best) {
        best = v;
        best_t = t;
        before = previous;
        after = t_hi;
        want_after = true;
        if (best <= 0) break;
      }
      if (t >= t_hi) break;
      previous = t;
      t = std::min(t_hi, t + std::max(h, 0.9 * v));
    }
    if (best > 0) {
      constexpr double kInvPhi = 0.6180339887498949;
      double lo = before, hi = after;
      double x1 = hi - kInvPhi * (hi - lo), x2 = lo + kInvPhi * (hi - lo);
      double f1 = f(x1), f2 = f(x2);
      for (int it = 0; it < 26 && std::min(f1, f2) > 0; ++it) {
        if (f1 < f2) {
          hi = x2;
          x2 = x1;
          f2 = f1;
          x1 = hi - kInvPhi * (hi - lo);
          f1 = f(x1);
        } else {
          lo = x1;
          x1 = x2;
          f1 = f2;
          x2 = lo + kInvPhi * (hi - lo);
          f2 = f(x2);
        }
      }
      const double t_star = f1 < f2 ? x1 : x2;
      const double v_star = std::min(f1, f2);
      if (v_star < best) {
        best = v_star;
        best_t = t_star;
      }
    }
  }
  if (best >= off_table) return far();
  if (t_out) *t_out = best_t;
  if (grad || point) mesh_ray_gradient(ws, slot, s, best_t, grad, point);
  return best;
}

int closest_segment_mesh_ray(const FitWorkspace& ws, int slot, const std::int8_t* list, int count, int start_segment,
                             double start_score, double& best, double* best_t) {
  const SilhouetteRays& r = ws.sil;
  best = start_score;
  int best_s = start_segment;
  if (best <= 0) return best_s;
  const int ray = r.active[slot];
  const int c = r.camera[ray];
  const Vector3d dir = ray_direction(r, ray, c);
  for (int i = 0; i < count; ++i) {
    const int s = list[i];
    if (s == start_segment) continue;
    // Pre-filters: the mesh lies in the sphere of radius mesh_bound_radius
    // about the OBE centre and in the vertices' bounding ellipsoid, so the
    // ray's distance from either bounds its score from below.
    const Vector3d to_centre = ws.obe_centre_world[s] - r.centre[c];
    if (to_centre.cross(dir).norm() - r.mesh_bound_radius[s] >= best) continue;
    const Vector3d& inv_b = r.mesh_bound_inv_axes[s];
    const Vector3d u0 = r.mesh_camera_local[c][s].cwiseProduct(inv_b);
    const Vector3d e = (ws.segment_R_world[s] * dir).cwiseProduct(inv_b);
    const double m = std::sqrt(u0.cross(e).squaredNorm() / e.squaredNorm());
    if (r.mesh_bound_min_axis[s] * (m - 1.0) >= best) continue;
    double t = 0;
    const double v = mesh_ray_score(ws, slot, s, nullptr, nullptr, &t);
    if (v < best) {
      best = v;
      best_s = s;
      if (best_t) *best_t = t;
      if (best <= 0) break;
    }
  }
  return best_s;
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
