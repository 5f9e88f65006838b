#pragma once
// A calibration set on disk and the whole calibration run over it.
//
//   SET/intrinsics/board.target           the board waved in front of each camera
//   SET/intrinsics/<camera>/*.png         its views, per camera (any names)
//   SET/extrinsics/<shot>/target          the target of one shot (placement world|free)
//   SET/extrinsics/<shot>/<camera>.png    what each camera saw, all at one moment
//
// Camera names are the rig's. The rig given in is the starting point: its
// names and image sizes must match the images (else an error), its intrinsics
// are kept for a camera without intrinsics views and are the guess for a
// non-planar intrinsics target.

#include <string>
#include <vector>

#include "calib_solve.hpp"
#include "cli.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/core/rig.hpp"

namespace hullcap::tools {

struct CalibrationOptions {
  IntrinsicsOptions intrinsics;
  ExtrinsicsOptions extrinsics;
  bool progress = true;
  std::string overlay_dir;  // when set: PNGs of the detected corners and reprojections
};

struct CameraReport {
  std::string name;
  bool intrinsics_calibrated = false;
  IntrinsicsResult intrinsics;
  double extrinsics_rms_px = 0;
  int extrinsics_points = 0;
  std::vector<std::string> shots_seen;
};

struct CalibrationReport {
  Rig rig;  // the result
  std::vector<CameraReport> cameras;
  double intrinsics_rms_px_overall = 0;
  double extrinsics_initial_rms_px = 0, extrinsics_rms_px_overall = 0;
  int refinement_iterations = 0;
  std::vector<std::string> warnings;
};

Result<CalibrationReport> run_calibration(const std::string& set_dir, const Rig& rig_in,
                                          const CalibrationOptions& options);

JsonValue report_to_json(const CalibrationReport& report);
void print_report(const CalibrationReport& report);

}  // namespace hullcap::tools
