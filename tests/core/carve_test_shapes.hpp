#pragma once
// Test helpers for the carving tests: the paper rig's cameras at a reduced
// image size, solids with exact ray tests, and masks rendered from them.
#include <Eigen/Geometry>
#include <cmath>
#include <functional>
#include <vector>

#include "hullcap/core/camera.hpp"
#include "hullcap/core/image.hpp"

namespace carve_test {

// The paper rig (../shared/benchmark/paper_rig.json) at width x height.
inline std::vector<hullcap::Camera> paper_cameras(int width = 160, int height = 120) {
  struct Spec {
    const char* name;
    Eigen::Vector3d pos, target, up;
    double hfov, k1, k2;
  };
  const Spec specs[] = {
      {"cam0", {4.5, 4.5, 1.5}, {0, 0, 1}, {0, 0, 1}, 65, -0.08, 0.01},
      {"cam1", {-4.5, 4.5, 1.5}, {0, 0, 1}, {0, 0, 1}, 65, -0.08, 0.01},
      {"cam2", {-4.5, -4.5, 1.5}, {0, 0, 1}, {0, 0, 1}, 65, -0.08, 0.01},
      {"cam3", {4.5, -4.5, 1.5}, {0, 0, 1}, {0, 0, 1}, 65, -0.08, 0.01},
      {"top", {0, 0, 5.5}, {0, 0, 0}, {0, 1, 0}, 80, -0.10, 0.02},
  };
  std::vector<hullcap::Camera> cams;
  for (const Spec& s : specs) {
    hullcap::Camera c;
    c.name = s.name;
    c.intrinsics.width = width;
    c.intrinsics.height = height;
    c.intrinsics.fx = c.intrinsics.fy = (width / 2.0) / std::tan(s.hfov * M_PI / 360.0);
    c.intrinsics.cx = width / 2.0;
    c.intrinsics.cy = height / 2.0;
    c.intrinsics.k1 = s.k1;
    c.intrinsics.k2 = s.k2;
    c.world_T_camera = hullcap::look_at(s.pos, s.target, s.up);
    cams.push_back(c);
  }
  return cams;
}

// A solid: does the ray (origin, unit direction) hit it (t > 0)?
using Solid = std::function<bool(const Eigen::Vector3d&, const Eigen::Vector3d&)>;

inline Solid ellipsoid(const Eigen::Vector3d& center, const Eigen::Vector3d& radii) {
  return [=](const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
    const Eigen::Vector3d oc = (o - center).cwiseQuotient(radii), dd = d.cwiseQuotient(radii);
    const double a = dd.squaredNorm(), b = 2 * oc.dot(dd), c = oc.squaredNorm() - 1;
    const double disc = b * b - 4 * a * c;
    if (disc < 0) return false;
    const double t1 = (-b + std::sqrt(disc)) / (2 * a);
    return t1 > 0;
  };
}

inline Solid box(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  return [=](const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
    double t0 = 0, t1 = 1e9;
    for (int a = 0; a < 3; ++a) {
      if (std::abs(d[a]) < 1e-12) {
        if (o[a] < lo[a] || o[a] > hi[a]) return false;
        continue;
      }
      double ta = (lo[a] - o[a]) / d[a], tb = (hi[a] - o[a]) / d[a];
      if (ta > tb) std::swap(ta, tb);
      t0 = std::max(t0, ta);
      t1 = std::min(t1, tb);
      if (t0 > t1) return false;
    }
    return true;
  };
}

// Vertical cylinder (axis z) from z0 to z1.
inline Solid cylinder(const Eigen::Vector2d& c, double r, double z0, double z1) {
  return [=](const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
    // Side: |(o + t d).xy - c| = r; caps: z in [z0, z1].
    const Eigen::Vector2d oc = o.head<2>() - c, dd = d.head<2>();
    const double a = dd.squaredNorm(), b = 2 * oc.dot(dd), cc = oc.squaredNorm() - r * r;
    double tin = 0, tout = 1e9;
    if (a < 1e-12) {
      if (cc > 0) return false;
    } else {
      const double disc = b * b - 4 * a * cc;
      if (disc < 0) return false;
      tin = std::max(tin, (-b - std::sqrt(disc)) / (2 * a));
      tout = std::min(tout, (-b + std::sqrt(disc)) / (2 * a));
    }
    if (std::abs(d.z()) < 1e-12) {
      if (o.z() < z0 || o.z() > z1) return false;
    } else {
      double ta = (z0 - o.z()) / d.z(), tb = (z1 - o.z()) / d.z();
      if (ta > tb) std::swap(ta, tb);
      tin = std::max(tin, ta);
      tout = std::min(tout, tb);
    }
    return tin <= tout;
  };
}

inline Solid union_of(std::vector<Solid> parts) {
  return [=](const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
    for (const Solid& s : parts)
      if (s(o, d)) return true;
    return false;
  };
}

// Mask of a solid: a pixel is foreground when its ray hits the solid.
inline void render_mask(const hullcap::Camera& cam, const Solid& solid, hullcap::Image<std::uint8_t>& mask) {
  mask.reset(cam.intrinsics.width, cam.intrinsics.height, 0);
  for (int v = 0; v < cam.intrinsics.height; ++v)
    for (int u = 0; u < cam.intrinsics.width; ++u) {
      const hullcap::Ray r = cam.ray(Eigen::Vector2d(u, v));
      mask.at(u, v) = solid(r.origin, r.direction) ? 255 : 0;
    }
}

// Exact visual-hull membership of p (no pixels): the ray from every camera
// through p hits the solid; decided = false when a 2-pixel neighbourhood of
// p's projection disagrees (p is within pixel reach of the hull's surface).
inline bool hull_contains(const std::vector<hullcap::Camera>& cams, const Solid& solid, const Eigen::Vector3d& p,
                          bool& decided, double margin_px = 2.0) {
  bool any_sure_out = false, all_sure_in = true;
  for (const auto& cam : cams) {
    Eigen::Vector2d px;
    if (!cam.project(p, px) || !cam.in_image(px)) {
      decided = true;
      return false;  // outside policy
    }
    bool sure = !(px.x() < margin_px || px.y() < margin_px || px.x() > cam.intrinsics.width - 1 - margin_px ||
                  px.y() > cam.intrinsics.height - 1 - margin_px);
    const Eigen::Vector3d c = cam.center_world();
    const bool hit = solid(c, (p - c).normalized());
    const Eigen::Vector2d off[4] = {{margin_px, 0}, {-margin_px, 0}, {0, margin_px}, {0, -margin_px}};
    for (const auto& o : off) {
      const hullcap::Ray r = cam.ray(px + o);
      if (solid(r.origin, r.direction) != hit) sure = false;
    }
    if (sure && !hit) any_sure_out = true;
    if (!(sure && hit)) all_sure_in = false;
  }
  decided = any_sure_out || all_sure_in;
  return !any_sure_out && all_sure_in;
}

}  // namespace carve_test
