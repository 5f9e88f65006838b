#pragma once
// BVH (Biovision hierarchy) motion files: a reader tolerant of the layouts
// found in the wild (CMU "MotionBuilder-friendly" and "Daz-friendly"
// conversions, CRLF or LF, tabs or spaces, any channel order, End Site) and
// strict about structure: a malformed file gets Error{source, "line N",
// reason}, never a crash. And a writer (used for the 32-DOF model's motion
// by motion_export.hpp). Text in, text out: core opens no files.
//
//   auto clip = parse_bvh(text, "walk.bvh");
//   if (!clip) return clip.error();
//   Eigen::Vector3d p[kMax]; bvh_joint_positions(*clip, frame, positions);

#include <Eigen/Geometry>
#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/result.hpp"

namespace hullcap::bvh {

enum class Channel : unsigned char { kXposition, kYposition, kZposition, kXrotation, kYrotation, kZrotation };

struct Joint {
  std::string name;                 // "End Site" joints get "<parent>_end"
  int parent = -1;                  // index into Clip::joints, -1 for the root
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();  // in the parent's frame, file units
  std::vector<Channel> channels;    // in file order (rotations apply in this order, intrinsic)
  int channel_offset = 0;           // index of the first channel in a frame's values
  bool end_site = false;
};

struct Clip {
  std::vector<Joint> joints;        // parents before children (file order)
  int channel_count = 0;            // values per frame
  int frame_count = 0;
  double frame_time = 0;            // seconds
  std::vector<double> values;       // frame_count * channel_count, degrees and file units
  const double* frame(int f) const { return values.data() + static_cast<std::size_t>(f) * channel_count; }
  int find(std::string_view name) const;  // joint index or -1
};

// Limits: at most 1024 joints, 100000 frames, nesting depth 256.
Result<Clip> parse_bvh(std::string_view text, std::string_view source);

// World transforms of every joint (file units, the file's axes) for one frame.
void bvh_forward_kinematics(const Clip& clip, int frame, std::vector<Eigen::Isometry3d>& world_T_joint);

// Writes a clip as BVH text (6 decimals; "End Site" joints as End Site).
// The joints must be in depth-first order (as parse_bvh returns them): the
// frame values are written in channel_offset order.
std::string format_bvh(const Clip& clip);

}  // namespace hullcap::bvh
