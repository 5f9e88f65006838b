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
