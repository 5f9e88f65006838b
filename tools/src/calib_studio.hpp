#pragma once
// The studio round trip for calibration: render calibration targets through
// a rig with exact ground truth (calib_render), write them as a calibration
// set (calib_set.hpp layout), calibrate from the pictures alone, and compare
// the recovered cameras with the truth.
//
// Targets (all ChArUco, DICT_4X4_250, distinct marker ids):
//  - intrinsics board 9 x 7 squares of 70 mm, held 0.6-1.4 m in front of each
//    camera at tilts up to 40 degrees, views spread over the image;
//  - the floor mat: a board of 8 x 8 squares of 0.2 m centred at the world
//    origin and one of 5 x 5 squares of 0.3 m near each corner of the active
//    area, at known places: it defines floor and origin ("placement world");
//  - the paper-style non-coplanar calibration object: a 1.6 x 1.6 x 2.0 m box
//    with a board on each side (4 x 5 squares of 0.4 m) and on top (8 x 8 of 0.2 m),
//    standing at five places in turn (centre and near each corner of the
//    active area, turned), poses the solver is NOT told.

#include <string>
#include <vector>

#include "calib_target.hpp"
#include "hullcap/core/rig.hpp"

namespace hullcap::tools {

struct StudioTargets {
  Target intrinsics_board, floor_board, tower;
  std::vector<Eigen::Isometry3d> world_T_tower;  // the object's places (truth, not told to the solver)
};
StudioTargets studio_targets();

struct StudioRenderOptions {
  int views = 20;          // intrinsics views per camera
  int supersample = 3;
  double noise_sigma = 1.5;
  unsigned long seed = 1;
  bool progress = true;
};

// Writes SET/ (intrinsics/, extrinsics/floor, extrinsics/object_1..5) for `truth`.
Status write_studio_set(const Rig& truth, const std::string& set_dir, const StudioRenderOptions& options);

struct CameraError {
  std::string name;
  double focal_err_pct = 0, principal_err_px = 0, position_err_mm = 0, rotation_err_deg = 0;
};
std::vector<CameraError> compare_rigs(const Rig& truth, const Rig& estimate);

}  // namespace hullcap::tools
