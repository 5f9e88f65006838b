#pragma once
// A small ray caster for calibration targets, independent of the studio
// renderer so that calibration is checked against its own ground truth:
// per pixel, S x S sub-pixel rays through the *distorted* camera (Camera::
// unproject), nearest intersection with textured planar ChArUco boards, else
// a low-contrast floor / wall background; the samples are averaged (anti-
// aliasing), then Gaussian sensor noise is added. Grey 8-bit images.

#include <Eigen/Geometry>
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "calib_target.hpp"
#include "hullcap/core/camera.hpp"

namespace hullcap::tools {

struct RenderFace {
  Eigen::Isometry3d world_T_board = Eigen::Isometry3d::Identity();  // board frame: OpenCV's ChArUco frame
  cv::Mat texture;                                                    // CV_8U, board->draw()
  Eigen::Matrix<double, 2, 3> texel_from_board;                       // affine, measured on the texture
  Eigen::Vector2d lo, hi;                                             // board extent incl. white margin (m)
  double gain = 1.0;                                                  // simple shading per face
};

// The texture's mapping is measured by detecting the board in its own
// picture, so OpenCV's drawing convention (axis flips) cannot go wrong.
Result<RenderFace> make_render_face(const BoardSpec& spec, const Eigen::Isometry3d& world_T_board,
                                    int texels_per_square = 40);

// Faces of a target placed in the world (target_T_board recovered from the
// listed points by a rigid fit of the board's own corners).
Result<std::vector<RenderFace>> render_faces(const Target& target, const Eigen::Isometry3d& world_T_target,
                                             int texels_per_square = 40);

struct RayTable {
  int width = 0, height = 0, supersample = 1;
  std::vector<Eigen::Vector3f> dirs;  // camera frame, (x, y, 1), per pixel per sub-sample
};
RayTable make_ray_table(const Camera& camera, int supersample);

struct RenderOptions {
  double noise_sigma = 1.5;   // grey levels
  bool floor = true;          // textured floor at world z = 0 behind the targets
  std::uint64_t seed = 1;
};

cv::Mat render_view(const Camera& camera, const RayTable& rays, const std::vector<RenderFace>& faces,
                    const RenderOptions& options);

}  // namespace hullcap::tools
