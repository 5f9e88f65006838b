// Model motion out as BVH and CSV (see motion_export.hpp).

#include "hullcap/core/motion_export.hpp"

#include <cmath>
#include <cstdio>
#include <numbers>

namespace hullcap::motion_export {
namespace {

using bvh::Channel;
using Eigen::Vector3d;

constexpr double kCm = 100.0;
constexpr double kToDeg = 180.0 / std::numbers::pi;

// Model axes (x fwd, y left, z up) -> file axes (X left, Y up, Z fwd).
Vector3d to_file(const Vector3d& m) { return Vector3d(m.y(), m.z(), m.x()); }

// One channel of a joint: which DOF and with which sign (dof -1: constant 0).
struct ChannelDof {
  Channel channel;
  int dof;
  double sign;
};
struct JointLayout {
  int count;
  ChannelDof ch[6];
};

JointLayout layout(int seg) {
  using namespace body;
  const Channel X = Channel::kXrotation, Y = Channel::kYrotation, Z = Channel::kZrotation;
  switch (seg) {
    case kPelvis:
      return {6, {{Channel::kXposition, kRootY, kCm}, {Channel::kYposition, kRootZ, kCm},
                  {Channel::kZposition, kRootX, kCm}, {Y, kPelvisRotation, 1}, {X, kPelvisTilt, 1},
                  {Z, kPelvisObliquity, 1}}};
    case kTrunk: return {3, {{X, kLumbarFlexion, 1}, {Z, kLumbarLateralBending, -1}, {Y, kLumbarRotation, 1}}};
    case kHead: return {3, {{X, kNeckFlexion, 1}, {Z, kNeckLateralBending, -1}, {Y, kNeckRotation, 1}}};
    case kUpperArmL:
      return {3, {{X, kShoulderLFlexion, -1}, {Z, kShoulderLAbduction, 1}, {Y, kShoulderLRotation, -1}}};
    case kUpperArmR:
      return {3, {{X, kShoulderRFlexion, -1}, {Z, kShoulderRAbduction, -1}, {Y, kShoulderRRotation, 1}}};
    case kForearmL: return {1, {{X, kElbowLFlexion, -1}}};
    case kForearmR: return {1, {{X, kElbowRFlexion, -1}}};
    case kHandL: case kHandR: return {3, {{Z, -1, 0}, {X, -1, 0}, {Y, -1, 0}}};
    case kThighL: return {3, {{X, kHipLFlexion, -1}, {Z, kHipLAbduction, 1}, {Y, kHipLRotation, -1}}};
    case kThighR: return {3, {{X, kHipRFlexion, -1}, {Z, kHipRAbduction, -1}, {Y, kHipRRotation, 1}}};
    case kShinL: return {1, {{X, kKneeLFlexion, 1}}};
    case kShinR: return {1, {{X, kKneeRFlexion, 1}}};
    case kFootL: return {2, {{Y, kAnkleLAbduction, 1}, {X, kAnkleLDorsiflexion, -1}}};
    case kFootR: return {2, {{Y, kAnkleRAbduction, -1}, {X, kAnkleRDorsiflexion, -1}}};
    default: return {0, {}};
  }
}

Vector3d end_site_local(const body::BodyShape& shape, int seg) {
  const double len = shape.segment[seg].length;
  switch (seg) {
    case body::kHead: return Vector3d(0, 0, len);
    case body::kHandL: case body::kHandR: return Vector3d(0, 0, -len);
    case body::kFootL: case body::kFootR: return Vector3d((1 - body::kHeelFraction) * len, 0, -shape.ankle_height);
    default: return Vector3d::Zero();
  }
}

bool has_end_site(int seg) {
  return seg == body::kHead || seg == body::kHandL || seg == body::kHandR || seg == body::kFootL ||
         seg == body::kFootR;
}

}  // namespace

bvh::Clip model_clip(const body::BodyShape& shape, std::span<const body::Pose> poses, double fps) {
  bvh::Clip clip;
  std::vector<int> joint_of_segment(body::kSegments, -1);
  // Depth-first order so that the written file nests correctly: children in
  // segment order after their parent (the enum is already a valid order;
  // end sites go right after their segment).
  for (int seg = 0; seg < body::kSegments; ++seg) {
    bvh::Joint j;
    j.name = std::string(body::kSegmentNames[seg]);
    j.parent = body::kParent[seg] < 0 ? -1 : joint_of_segment[body::kParent[seg]];
    j.offset = kCm * to_file(body::joint_offset_in_parent(shape, seg));
    const JointLayout l = layout(seg);
    for (int k = 0; k < l.count; ++k) j.channels.push_back(l.ch[k].channel);
    j.channel_offset = clip.channel_count;
    clip.channel_count += l.count;
    joint_of_segment[seg] = static_cast<int>(clip.joints.size());
    clip.joints.push_back(std::move(j));
    if (has_end_site(seg)) {
      bvh::Joint e;
      e.name = std::string(body::kSegmentNames[seg]) + "_end";
      e.parent = joint_of_segment[seg];
      e.end_site = true;
      e.offset = kCm * to_file(end_site_local(shape, seg));
      e.channel_offset = clip.channel_count;
      clip.joints.push_back(std::move(e));
    }
  }
  clip.frame_count = static_cast<int>(poses.size());
  clip.frame_time = 1.0 / fps;
  clip.values.reserve(poses.size() * static_cast<std::size_t>(clip.channel_count));
  for (const body::Pose& q : poses) {
    for (int seg = 0; seg < body::kSegments; ++seg) {
      const JointLayout l = layout(seg);
      for (int k = 0; k < l.count; ++k) {
        const ChannelDof& c = l.ch[k];
        double v = 0;
        if (c.dof >= 0) {
          const bool position = c.channel == Channel::kXposition || c.channel == Channel::kYposition ||
                                c.channel == Channel::kZposition;
          v = position ? c.sign * q[c.dof] : c.sign * q[c.dof] * kToDeg;
        }
        clip.values.push_back(v);
      }
    }
  }
  return clip;
}

std::string format_model_bvh(const body::BodyShape& shape, std::span<const body::Pose> poses, double fps) {
  return bvh::format_bvh(model_clip(shape, poses, fps));
}

Result<std::vector<body::Pose>> poses_from_model_clip(const bvh::Clip& clip, std::string_view source) {
  struct Where {
    int joint;
  };
  std::array<int, body::kSegments> joint{};
  for (int seg = 0; seg < body::kSegments; ++seg) {
    joint[seg] = clip.find(body::kSegmentNames[seg]);
    if (joint[seg] < 0)
      return make_error(std::string(source), "", "not a hullcap model BVH: no joint '" +
                                                     std::string(body::kSegmentNames[seg]) + "'");
    const JointLayout l = layout(seg);
    const auto& ch = clip.joints[joint[seg]].channels;
    bool same = static_cast<int>(ch.size()) == l.count;
    for (int k = 0; same && k < l.count; ++k) same = ch[k] == l.ch[k].channel;
    if (!same)
      return make_error(std::string(source), "", "joint '" + std::string(body::kSegmentNames[seg]) +
                                                     "' does not have the model's channels");
  }
  std::vector<body::Pose> poses;
  poses.reserve(static_cast<std::size_t>(clip.frame_count));
  for (int f = 0; f < clip.frame_count; ++f) {
    const double* v = clip.frame(f);
    body::Pose q = body::Pose::Zero();
    for (int seg = 0; seg < body::kSegments; ++seg) {
      const JointLayout l = layout(seg);
      const int off = clip.joints[joint[seg]].channel_offset;
      for (int k = 0; k < l.count; ++k) {
        const ChannelDof& c = l.ch[k];
        if (c.dof < 0) continue;
        const bool position = c.channel == Channel::kXposition || c.channel == Channel::kYposition ||
                              c.channel == Channel::kZposition;
        q[c.dof] = position ? v[off + k] / c.sign : v[off + k] / kToDeg / c.sign;
      }
    }
    poses.push_back(q);
  }
  return poses;
}

std::string joint_csv_header() {
  std::string h = "frame,time_s";
  for (const auto& d : body::kDofTable) {
    h += ",";
    h += d.name;
    h += d.unit == body::DofUnit::kMetre ? "_mm" : "_deg";
  }
  return h;
}

std::string format_joint_csv(std::span<const body::Pose> poses, double fps) {
  std::string out = joint_csv_header() + "\n";
  char buf[64];
  for (std::size_t f = 0; f < poses.size(); ++f) {
    std::snprintf(buf, sizeof buf, "%zu,%.4f", f, static_cast<double>(f) / fps);
    out += buf;
    for (int i = 0; i < body::kDofs; ++i) {
      const double v = body::kDofTable[i].unit == body::DofUnit::kMetre ? poses[f][i] * 1000.0 : poses[f][i] * kToDeg;
      std::snprintf(buf, sizeof buf, ",%.3f", v == 0 ? 0.0 : v);
      out += buf;
    }
    out += "\n";
  }
  return out;
}

std::vector<Eigen::Vector3d> model_clip_joint_positions(const body::BodyShape& shape, const body::Pose& pose) {
  body::Skeleton sk;
  body::forward_kinematics(shape, pose, sk);
  std::vector<Eigen::Vector3d> p;
  for (int seg = 0; seg < body::kSegments; ++seg) {
    p.push_back(sk.world_T_segment[seg].translation());
    if (has_end_site(seg)) p.push_back(sk.world_T_segment[seg] * end_site_local(shape, seg));
  }
  return p;
}

}  // namespace hullcap::motion_export
