#pragma once
// Retargeting a CMU skeleton (bvh.hpp) onto the 32-DOF body model.
//
//   auto clip = bvh::parse_bvh(text, "walk.bvh");
//   auto rt = retarget::retarget(*clip, body::default_body_shape(), {.start_s = 0.3, .frames = 42}, "walk.bvh");
//   for (const body::Pose& p : rt->poses) ...
//
// What it does, frame by frame (docs/body-model.md has the details):
//  - recognizes the convention from the joint names: "MotionBuilder-friendly"
//    (root Hips; 1 unit = 1/0.45 inch = 0.056444 m) or "Daz-friendly" (root
//    hip; centimetres); both Y up, +Z forward, +X to the performer's left;
//  - skips the conversion's artificial T-pose frame 1 (detected: first frame
//    with the arms out horizontally; 16_11 has none);
//  - resamples to `fps` (positions interpolated linearly, joint rotations by
//    slerp between the two nearest source frames);
//  - scales the source to the performer: scale = model (thigh + shin) /
//    source (thigh + shin), so the legs reach the floor;
//  - maps Y-up to Z-up: model (x, y, z) = (file z, file x, file y);
//  - solves the model's angles segment by segment down the tree, each
//    segment aimed from the model's (already solved) proximal joint at the
//    source's distal joint; the elbow/knee bend plane fixes the upper arm /
//    thigh roll (the source's own roll when the limb is nearly straight);
//    ankles take dorsiflexion and abduction (no roll); clamps to the bounds;
//  - places the motion: root ground path (bounding box over the window)
//    centred on (centre_x, centre_y); feet on the floor (the lowest sole
//    point over the window at z = 0); heading the clip's own.

#include <array>
#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/body_model.hpp"
#include "hullcap/core/bvh.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::retarget {

enum class Convention { kMotionBuilder, kDaz };

// The source joints the retargeting reads (indices into Clip::joints).
struct SourceMap {
  Convention convention = Convention::kMotionBuilder;
  double metres_per_unit = 0.056444;
  int root = -1, spine = -1, neck = -1, head = -1;
  int hip_l = -1, knee_l = -1, ankle_l = -1, toe_l = -1;
  int hip_r = -1, knee_r = -1, ankle_r = -1, toe_r = -1;
  int shoulder_l = -1, elbow_l = -1, wrist_l = -1;
  int shoulder_r = -1, elbow_r = -1, wrist_r = -1;
};
// Error (naming the missing joint) when the clip is neither convention.
Result<SourceMap> map_source(const bvh::Clip& clip, std::string_view source);

// True when frame 0 of the clip is the conversion's artificial T-pose.
bool has_tpose_frame(const bvh::Clip& clip, const SourceMap& map);

struct Options {
  double start_s = 0;   // seconds after the first real frame
  int frames = -1;      // at `fps`; -1: as many as the clip holds
  double fps = 25;
  bool centre = true;   // centre the root's ground path on (centre_x, centre_y)
  double centre_x = 0, centre_y = 0;
  int skip_first_frame = -1;  // -1: detect the T-pose frame; 0: keep; 1: skip
};

// Joint centres compared between the source and the retargeted model.
enum TrackedJoint : int {
  kJHipL, kJKneeL, kJAnkleL, kJHipR, kJKneeR, kJAnkleR,
  kJShoulderL, kJElbowL, kJWristL, kJShoulderR, kJElbowR, kJWristR,
  kTrackedJoints
};
extern const std::array<const char*, kTrackedJoints> kTrackedJointNames;

struct Retargeted {
  std::vector<body::Pose> poses;
  double fps = 25;
  double metres_per_unit = 0;    // the convention's unit
  double scale = 1;              // metres per source unit actually used (unit x height scaling)
  double source_height_m = 0;    // the source performer's estimated standing height, in metres
  bool skipped_tpose = false;
  double first_frame_s = 0;      // time of output frame 0 in the clip's own clock (file time)
  // The source's joint centres per output frame, scaled and placed like the
  // poses (model world frame, metres).
  std::vector<std::array<Eigen::Vector3d, kTrackedJoints>> source_joints;
  // Loss: model FK vs source_joints per tracked joint over all frames (mm).
  std::array<double, kTrackedJoints> mean_mm{};
  std::array<double, kTrackedJoints> max_mm{};
  double overall_mean_mm = 0, overall_max_mm = 0;
  // The range each angle DOF took before clamping (radians), and how many
  // frames needed a clamp: shows where the bounds cut real motion.
  std::array<double, body::kDofs> unclamped_min{}, unclamped_max{};
  std::array<int, body::kDofs> clamped_frames{};
};

// `shape` is the performer; its leg length sets the scale.
Result<Retargeted> retarget(const bvh::Clip& clip, const body::BodyShape& shape, const Options& options,
                            std::string_view source);

// The model's joint centres for a pose, in TrackedJoint order.
std::array<Eigen::Vector3d, kTrackedJoints> model_joints(const body::BodyShape& shape, const body::Pose& pose);

// A BodyShape with the source skeleton's bone lengths (legs scaled to
// `height_m`'s default leg) and the default girths: retargeting onto it
// measures the loss of the DOF projection alone, not the difference in
// proportions between the CMU performer and the default body.
Result<body::BodyShape> shape_from_source(const bvh::Clip& clip, double height_m, std::string_view source);

}  // namespace hullcap::retarget
