#pragma once
// A rig: all cameras of a box in one world frame, plus the active volume.
// The project's own rig file format (text, versioned, units stated) is
// documented in docs/rig-format.md; parse/format work on text so that core
// stays free of files (hal/tools read and write them).

#include <Eigen/Core>
#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/camera.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap {

struct Box3 {
  Eigen::Vector3d min = Eigen::Vector3d::Zero();
  Eigen::Vector3d max = Eigen::Vector3d::Zero();
};

struct Rig {
  std::string name;
  std::vector<Camera> cameras;
  Box3 active_volume;          // metres, world frame
  double frame_rate_hz = 25.0;
};

// The project's rig format. `source` names the text in error messages.
Result<Rig> parse_rig(std::string_view text, std::string_view source);
std::string format_rig(const Rig& rig);

// Import ../shared/benchmark/paper_rig.json (look_at cameras, hfov, k1 k2).
Result<Rig> import_paper_rig_json(std::string_view json_text, std::string_view source);

}  // namespace hullcap
