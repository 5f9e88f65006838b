#pragma once
// Camera calibration from ChArUco targets (OpenCV calib3d + aruco):
//  - intrinsics per camera from several views of a board (cv::calibrateCamera;
//    a non-planar target needs and gets the rig's intrinsics as the guess);
//  - extrinsics of all cameras in one world frame from "shots": a target seen
//    by several cameras at once. A target placed in the world (the floor
//    board) fixes floor and origin; free targets (the non-coplanar
//    calibration object) have their pose solved for. solvePnP initialises,
//    poses are chained through shared targets, then a joint Levenberg-
//    Marquardt refinement of every camera and free target pose over all
//    observations (bundle adjustment of the extrinsics, Huber-weighted).

#include <Eigen/Geometry>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "calib_target.hpp"
#include "hullcap/core/camera.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::tools {

struct Detection {
  std::vector<int> point_index;      // into Target's flattened point list
  std::vector<Eigen::Vector2d> px;   // detected corner, pixels
  std::vector<int> face, corner_id;  // which face, which ChArUco corner
  int markers = 0;                   // aruco markers found
  int faces_too_small = 0;           // faces skipped: markers under 6 px across (too far or too oblique)
};

// Detects every face of the target (ids distinguish the faces).
Detection detect_target(const cv::Mat& grey, const Target& target);

struct IntrinsicsOptions {
  bool fix_k3 = true;           // k3 rarely matters below ~90 degrees and is poorly determined
  bool fix_tangential = false;
  int min_corners = 12;         // per view
  int recommended_views = 10;
  double min_coverage = 0.6;    // share of an 8 x 6 grid of image cells with a corner
};

struct IntrinsicsResult {
  Intrinsics intrinsics;
  double rms_px = 0;
  int views_used = 0, views_total = 0;
  double coverage = 0;
  int outliers = 0;  // corners dropped (residual > max(0.3 px, 4 x median))
  Eigen::Vector4d sigma = Eigen::Vector4d::Zero();  // standard deviations of fx fy cx cy (px), OpenCV's estimate
  std::vector<std::string> warnings;
};

Result<IntrinsicsResult> calibrate_intrinsics(const std::string& camera_name, const Intrinsics& guess,
                                              const Target& board, const std::vector<Detection>& views,
                                              const IntrinsicsOptions& options);

struct Shot {
  std::string name;
  Target target;
  std::vector<Detection> per_camera;  // index = camera index; empty = not seen
};

struct ExtrinsicsResult {
  std::vector<Eigen::Isometry3d> world_T_camera;
  std::vector<Intrinsics> intrinsics;              // refined (equal to the input when not refined)
  std::vector<Eigen::Isometry3d> world_T_target;  // per shot
  std::vector<double> rms_px;                      // per camera, after refinement
  std::vector<int> points;                         // observations per camera
  double initial_rms_px = 0, rms_px_overall = 0;
  int iterations = 0;
  std::vector<std::string> warnings;
};

struct ExtrinsicsOptions {
  int min_points = 8;          // per camera and shot, to use a view
  double huber_px = 1.0;
  double face_fit_px = 0.3;    // a face's corners must fit a homography this well
  bool refine_intrinsics = true;  // fx fy cx cy too, with intrinsics_sigma as the prior
  std::vector<Eigen::Vector4d> intrinsics_sigma;  // per camera; missing: 2 % of f, 10 px
  int max_iterations = 100;
};

// `cameras` carries the (already calibrated) intrinsics and names.
Result<ExtrinsicsResult> calibrate_extrinsics(const std::vector<Camera>& cameras, const std::vector<Shot>& shots,
                                              const ExtrinsicsOptions& options);

// Rotation angle between two orientations, degrees.
double rotation_angle_deg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b);

}  // namespace hullcap::tools
