#pragma once
// Pinhole camera with lens distortion in OpenCV's convention.
//
// Frames (Sophus-style names): world is right-handed, z up, metres, floor at
// z = 0. The camera frame is OpenCV's: x right, y down, z forward (optical
// axis). world_T_camera maps camera coordinates to world coordinates.
//
// Distortion on normalized coordinates (x, y) = (X/Z, Y/Z), r^2 = x^2 + y^2:
//   x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
//   y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y
//   u = fx x_d + cx,  v = fy y_d + cy      (pixel centres at integers)
//
// Use:
//   Camera cam;  cam.intrinsics = {640, 480, 500, 500, 320, 240, -0.08, 0.01};
//   cam.world_T_camera = look_at({4.5, 4.5, 1.5}, {0, 0, 1}, {0, 0, 1});
//   Eigen::Vector2d px;  if (cam.project(p_world, px) && cam.in_image(px)) ...
//   Ray r = cam.ray(px);  // r.origin + t * r.direction, t in metres
// Hot loops (voxel projection) should hoist camera_T_world() out of the loop
// and call project_camera() on camera-frame points.

#include <Eigen/Geometry>
#include <string>

namespace hullcap {

struct Intrinsics {
  int width = 0;
  int height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  double k1 = 0, k2 = 0, p1 = 0, p2 = 0, k3 = 0;
};

struct Ray {
  Eigen::Vector3d origin;     // world
  Eigen::Vector3d direction;  // world, unit length
};

struct Camera {
  std::string name;
  Intrinsics intrinsics;
  Eigen::Isometry3d world_T_camera = Eigen::Isometry3d::Identity();

  // Normalized (undistorted) -> distorted normalized coordinates.
  Eigen::Vector2d distort(const Eigen::Vector2d& xy) const;
  // Inverse of distort (iterative); accurate to well under 0.01 px in the image.
  Eigen::Vector2d undistort(const Eigen::Vector2d& xy_distorted) const;

  // Inverse of world_T_camera (rotation transposed).
  Eigen::Isometry3d camera_T_world() const { return world_T_camera.inverse(Eigen::Isometry); }
  // Normalized undistorted (x, y) -> pixel, and back (with undistortion).
  Eigen::Vector2d pixel_from_normalized(const Eigen::Vector2d& xy) const;
  Eigen::Vector2d normalized_from_pixel(const Eigen::Vector2d& px) const;
  // Camera-frame point -> pixel; false when p_camera.z() <= 1e-9.
  bool project_camera(const Eigen::Vector3d& p_camera, Eigen::Vector2d& px) const;

  // World point -> pixel. Returns false (px untouched) when the point is not
  // in front of the camera. Does not check the image bounds.
  bool project(const Eigen::Vector3d& p_world, Eigen::Vector2d& px) const;
  // Pixel -> point on the normalized image plane (z = 1) in the camera frame.
  Eigen::Vector3d unproject(const Eigen::Vector2d& px) const;
  // Pixel -> viewing ray in the world.
  Ray ray(const Eigen::Vector2d& px) const;

  bool in_image(const Eigen::Vector2d& px) const {
    return px.x() >= -0.5 && px.y() >= -0.5 && px.x() < intrinsics.width - 0.5 &&
           px.y() < intrinsics.height - 0.5;
  }
  Eigen::Vector3d center_world() const { return world_T_camera.translation(); }
};

// A camera at `position` looking at `target`, image-up as close to `up` as
// possible (the paper rig's description).
Eigen::Isometry3d look_at(const Eigen::Vector3d& position, const Eigen::Vector3d& target,
                          const Eigen::Vector3d& up);

}  // namespace hullcap
