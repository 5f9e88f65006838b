#pragma once
// Taking the motion elsewhere: a pose sequence of the 32-DOF model as BVH
// (that other programs open: Blender, MotionBuilder, assimp) and as CSV of
// named joint angles with units. Text out (core opens no files: the caller
// writes it, e.g. with hal::write_file_atomic). Used by `hullcap export`
// for ground truth; decode/eval can pass recovered poses the same way.
//
//   std::string bvh = motion_export::format_model_bvh(shape, poses, 25.0);
//   std::string csv = motion_export::format_joint_csv(poses, 25.0);
//
// The BVH: Y up, +Z forward, +X to the performer's left (the CMU files'
// axes), centimetres. Joints are the model's segments (pelvis is the ROOT),
// named as kSegmentNames, with the rest pose of the model (arms hanging).
// Each joint's CHANNELS are exactly its DOF, in the model's rotation order
// (body_model.hpp), so a joint angle reads straight off the file:
//   pelvis     Xposition Yposition Zposition Yrotation(rotation) Xrotation(tilt) Zrotation(obliquity)
//   trunk/head Xrotation(flexion) Zrotation(-lateral_bending) Yrotation(rotation)
//   upper arm, thigh (left)  Xrotation(-flexion) Zrotation(abduction) Yrotation(-rotation)
//   upper arm, thigh (right) Xrotation(-flexion) Zrotation(-abduction) Yrotation(rotation)
//   forearm    Xrotation(-flexion)       shin  Xrotation(flexion)
//   foot (left) Yrotation(abduction) Xrotation(-dorsiflexion); right: Yrotation(-abduction) ...
//   hand       Zrotation Xrotation Yrotation, always 0 (rigid wrist; 3 channels for importers)
// End Sites at the top of the head, the fingertips and the toe tips.
//
// The CSV: a header row "frame,time_s,root_x_mm,root_y_mm,root_z_mm,
// pelvis_rotation_deg,...", then one row per pose; positions in millimetres
// (world frame, z up), angles in degrees, the names of body::kDofTable.

#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/body_model.hpp"
#include "hullcap/core/bvh.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::motion_export {

// The model as a BVH clip (hierarchy + motion), and as text.
bvh::Clip model_clip(const body::BodyShape& shape, std::span<const body::Pose> poses, double fps);
std::string format_model_bvh(const body::BodyShape& shape, std::span<const body::Pose> poses, double fps);

// Reads poses back from a BVH written by format_model_bvh (round trip; the
// decoder of exported files). Error when a joint or channel is missing.
Result<std::vector<body::Pose>> poses_from_model_clip(const bvh::Clip& clip, std::string_view source);

// CSV of named joint angles: header + one row per pose.
std::string joint_csv_header();
std::string format_joint_csv(std::span<const body::Pose> poses, double fps);

// The world positions of the joint centres (and end sites) in the BVH's
// joint order, metres, model axes: what an independent BVH reader should
// compute from the file (used by the tests).
std::vector<Eigen::Vector3d> model_clip_joint_positions(const body::BodyShape& shape, const body::Pose& pose);

}  // namespace hullcap::motion_export
