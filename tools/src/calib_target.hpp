#pragma once
// Calibration targets: ChArUco boards with known 3D corner positions.
//
// A target is one rigid object made of one or more planar ChArUco faces (a
// board on the floor, a board held in front of a camera, or the paper-style
// non-coplanar calibration object: a box with a board on every side). Its
// file lists, per face, the board layout and the 3D position of every inner
// chessboard corner in the target's frame (measured, or generated):
//
//   hullcap-target 1
//   units length=m
//   name tower
//   placement floor           # world: the points ARE world coordinates (the
//                             # floor board defines floor and origin); free:
//                             # the object's pose is solved for; floor: the
//                             # object stands upright on the floor (its z = 0
//                             # plane on the floor), x, y and heading solved for
//   face north charuco 4 5 0.4 0.3 DICT_4X4_250 0   # squares x y, square, marker (m), dictionary, first marker id
//   point 0 -0.4 0.8 1.6      # corner id (OpenCV's ChArUco numbering), x y z (m)
//   ...                       # exactly (squares_x - 1) * (squares_y - 1) points
//
// Parsing errors are one line: "FILE:line N: reason".

#include <Eigen/Geometry>
#include <opencv2/aruco/charuco.hpp>
#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/result.hpp"

namespace hullcap::tools {

struct BoardSpec {
  int squares_x = 0, squares_y = 0;
  double square_m = 0, marker_m = 0;
  std::string dictionary = "DICT_4X4_250";
  int first_marker_id = 0;
  int corner_count() const { return (squares_x - 1) * (squares_y - 1); }
  int marker_count() const { return squares_x * squares_y / 2; }
};

struct TargetFace {
  std::string name;
  BoardSpec board;
  std::vector<Eigen::Vector3d> p_target;  // by ChArUco corner id
};

struct Target {
  std::string name;
  bool world_placed = false;  // placement world: points are world coordinates
  bool on_floor = false;      // placement floor: stands upright on the floor (z = 0 at its base, z up),
                              // position on the floor and heading unknown
  std::vector<TargetFace> faces;
  int point_count() const;
  // Index of (face, corner id) in the flattened point list.
  int point_index(int face, int corner_id) const;
  Eigen::Vector3d point(int index) const;
  bool coplanar(double tolerance_m = 1e-6) const;
};

Result<Target> parse_target(std::string_view text, std::string_view source);
std::string format_target(const Target& target);

// A face's corners in the board's own frame (OpenCV's ChArUco frame, z = 0).
std::vector<Eigen::Vector3d> board_corners(const BoardSpec& spec);
// Places a board: p_target = target_T_board * corner.
TargetFace make_face(const std::string& name, const BoardSpec& spec, const Eigen::Isometry3d& target_T_board);
// OpenCV's board with marker ids first_marker_id .. first_marker_id + marker_count - 1.
cv::Ptr<cv::aruco::CharucoBoard> make_charuco(const BoardSpec& spec);
cv::Ptr<cv::aruco::Dictionary> dictionary_by_name(const std::string& name, bool* ok = nullptr);

}  // namespace hullcap::tools
