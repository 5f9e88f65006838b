#include "hullcap/core/camera.hpp"

#include <cmath>

namespace hullcap {

Eigen::Vector2d Camera::distort(const Eigen::Vector2d& xy) const {
  const Intrinsics& k = intrinsics;
  const double x = xy.x(), y = xy.y();
  const double r2 = x * x + y * y;
  const double radial = 1.0 + r2 * (k.k1 + r2 * (k.k2 + r2 * k.k3));
  return {x * radial + 2.0 * k.p1 * x * y + k.p2 * (r2 + 2.0 * x * x),
          y * radial + k.p1 * (r2 + 2.0 * y * y) + 2.0 * k.p2 * x * y};
}

Eigen::Vector2d Camera::undistort(const Eigen::Vector2d& xy_distorted) const {
  const Intrinsics& k = intrinsics;
  if (k.k1 == 0 && k.k2 == 0 && k.p1 == 0 && k.p2 == 0 && k.k3 == 0) return xy_distorted;
  // Newton on distort(xy) - xy_distorted = 0, starting from the distorted
  // point: quadratic convergence where the plain fixed-point iteration
  // OpenCV uses needs many steps near the image corners.
  Eigen::Vector2d xy = xy_distorted;
  for (int iter = 0; iter < 30; ++iter) {
    const double x = xy.x(), y = xy.y();
    const double r2 = x * x + y * y;
    const double radial = 1.0 + r2 * (k.k1 + r2 * (k.k2 + r2 * k.k3));
    const double dradial_dr2 = k.k1 + r2 * (2.0 * k.k2 + 3.0 * r2 * k.k3);
    const Eigen::Vector2d f = distort(xy) - xy_distorted;
    // Jacobian of distort.
    Eigen::Matrix2d j;
    j(0, 0) = radial + 2.0 * x * x * dradial_dr2 + 2.0 * k.p1 * y + 6.0 * k.p2 * x;
    j(0, 1) = 2.0 * x * y * dradial_dr2 + 2.0 * k.p1 * x + 2.0 * k.p2 * y;
    j(1, 0) = 2.0 * x * y * dradial_dr2 + 2.0 * k.p1 * x + 2.0 * k.p2 * y;
    j(1, 1) = radial + 2.0 * y * y * dradial_dr2 + 6.0 * k.p1 * y + 2.0 * k.p2 * x;
    const double det = j.determinant();
    if (!(std::abs(det) > 1e-12)) break;  // fold of the lens model: stop where we are
    const Eigen::Vector2d step = j.inverse() * f;
    xy -= step;
    if (step.squaredNorm() < 1e-28) break;
  }
  return xy;
}

Eigen::Vector2d Camera::pixel_from_normalized(const Eigen::Vector2d& xy) const {
  const Eigen::Vector2d d = distort(xy);
  return {intrinsics.fx * d.x() + intrinsics.cx, intrinsics.fy * d.y() + intrinsics.cy};
}

Eigen::Vector2d Camera::normalized_from_pixel(const Eigen::Vector2d& px) const {
  return undistort({(px.x() - intrinsics.cx) / intrinsics.fx, (px.y() - intrinsics.cy) / intrinsics.fy});
}

bool Camera::project_camera(const Eigen::Vector3d& p_camera, Eigen::Vector2d& px) const {
  if (!(p_camera.z() > 1e-9)) return false;
  px = pixel_from_normalized({p_camera.x() / p_camera.z(), p_camera.y() / p_camera.z()});
  return true;
}

bool Camera::project(const Eigen::Vector3d& p_world, Eigen::Vector2d& px) const {
  // camera_T_world without forming the inverse: R^T (p - t).
  const Eigen::Vector3d p_camera =
      world_T_camera.linear().transpose() * (p_world - world_T_camera.translation());
  return project_camera(p_camera, px);
}

Eigen::Vector3d Camera::unproject(const Eigen::Vector2d& px) const {
  const Eigen::Vector2d xy = normalized_from_pixel(px);
  return {xy.x(), xy.y(), 1.0};
}

Ray Camera::ray(const Eigen::Vector2d& px) const {
  Ray r;
  r.origin = world_T_camera.translation();
  r.direction = (world_T_camera.linear() * unproject(px)).normalized();
  return r;
}

Eigen::Isometry3d look_at(const Eigen::Vector3d& position, const Eigen::Vector3d& target,
                          const Eigen::Vector3d& up) {
  // OpenCV camera axes: z forward, y down (image-down = -up), x = y cross z.
  Eigen::Vector3d z = target - position;
  if (z.norm() < 1e-12) z = Eigen::Vector3d::UnitX();
  z.normalize();
  Eigen::Vector3d down = -(up - up.dot(z) * z);
  if (down.norm() < 1e-9) {
    // `up` is parallel to the viewing direction: any image-up will do; take
    // the world axis least aligned with z so the result is still defined.
    Eigen::Vector3d alt = Eigen::Vector3d::UnitY();
    if (std::abs(z.dot(alt)) > 0.9) alt = Eigen::Vector3d::UnitX();
    down = -(alt - alt.dot(z) * z);
  }
  const Eigen::Vector3d y = down.normalized();
  const Eigen::Vector3d x = y.cross(z);
  Eigen::Isometry3d world_T_camera = Eigen::Isometry3d::Identity();
  world_T_camera.linear().col(0) = x;
  world_T_camera.linear().col(1) = y;
  world_T_camera.linear().col(2) = z;
  world_T_camera.translation() = position;
  return world_T_camera;
}

}  // namespace hullcap
