#pragma once
// The body model of the paper's section 3.1: 15 segments in a tree rooted at
// the pelvis, spherical joints, 1-DOF elbows and knees, ankles that do not
// roll, rigid wrists; 32 DOF including the root position. The DOF table
// (name, segment, axis, range) is kDofs below and docs/body-model.md.
//
// Units: positions in metres, angles in radians (the DOF table's ranges too).
// Model frame at rest (all DOF zero): x forward (anterior), y to the
// performer's left, z up; the performer stands upright, arms hanging.
// Left/right DOF are mirrored so that a positive value means the same
// anatomical motion on both sides (e.g. abduction = away from the midline).
//
// Use:
//   BodyShape shape = default_body_shape(1.80);
//   static BodyMesh mesh; build_mesh(shape, mesh);          // once (~100 KB)
//   auto obe = bounding_ellipsoids(mesh);                    // once
//   Skeleton sk; forward_kinematics(shape, pose, sk);        // per pose, no allocation
//   pose_mesh(mesh, sk, vertices_world);                     // per pose, no allocation
//
// Rotation orders (R = parent_R_segment, intrinsic: the leftmost rotation is
// about the parent's axis, the next about the once-rotated axis, ...).
// Rx, Ry, Rz are right-handed rotations about the model axes x (forward),
// y (left), z (up). For the right side the angles of rotations about x and z
// are negated (mirror through the sagittal plane), so one formula serves both:
//   root (pelvis in world): translation (root_x, root_y, root_z),
//        R = Rz(pelvis_rotation) * Ry(pelvis_tilt) * Rx(pelvis_obliquity)
//        (yaw, pitch, roll; rotation > 0 turns left, tilt > 0 leans
//        forward, obliquity > 0 raises the left hip: the top goes right)
//   lumbar (trunk in pelvis):  Ry(flexion) * Rx(-lateral_bending) * Rz(rotation)
//   neck (head in trunk):      Ry(flexion) * Rx(-lateral_bending) * Rz(rotation)
//        flexion > 0 bends forward, lateral bending > 0 to the left,
//        rotation > 0 turns to the left.
//   shoulder (upper arm in trunk), left side:
//        Ry(-flexion) * Rx(abduction) * Rz(-rotation)
//        flexion > 0 raises the arm forward, abduction > 0 sideways away from
//        the body, rotation > 0 is internal rotation.
//   elbow (forearm in upper arm): Ry(-flexion), flexion > 0 bends (0 = straight)
//   hip (thigh in pelvis), left side: Ry(-flexion) * Rx(abduction) * Rz(-rotation)
//        (flexion > 0 thigh forward, abduction > 0 outward, rotation > 0 internal)
//   knee (shin in thigh): Ry(flexion), flexion > 0 bends (foot goes back)
//   ankle (foot in shin), left side: Rz(abduction) * Ry(-dorsiflexion)
//        (abduction > 0 toes out, dorsiflexion > 0 toes up; no roll about x)
//   wrist: rigid (hand in forearm = identity).

#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <span>
#include <string_view>

namespace hullcap::body {

enum Segment : int {
  kPelvis, kTrunk, kHead,
  kUpperArmL, kForearmL, kHandL,
  kUpperArmR, kForearmR, kHandR,
  kThighL, kShinL, kFootL,
  kThighR, kShinR, kFootR,
  kSegmentCount
};
constexpr int kSegments = kSegmentCount;

constexpr std::array<int, kSegments> kParent = {
    -1, kPelvis, kTrunk,
    kTrunk, kUpperArmL, kForearmL,
    kTrunk, kUpperArmR, kForearmR,
    kPelvis, kThighL, kShinL,
    kPelvis, kThighR, kShinR};

constexpr std::array<std::string_view, kSegments> kSegmentNames = {
    "pelvis", "trunk", "head",
    "upper_arm_l", "forearm_l", "hand_l",
    "upper_arm_r", "forearm_r", "hand_r",
    "thigh_l", "shin_l", "foot_l",
    "thigh_r", "shin_r", "foot_r"};

enum Dof : int {
  kRootX, kRootY, kRootZ,
  kPelvisRotation, kPelvisTilt, kPelvisObliquity,
  kLumbarFlexion, kLumbarLateralBending, kLumbarRotation,
  kNeckFlexion, kNeckLateralBending, kNeckRotation,
  kShoulderLFlexion, kShoulderLAbduction, kShoulderLRotation, kElbowLFlexion,
  kShoulderRFlexion, kShoulderRAbduction, kShoulderRRotation, kElbowRFlexion,
  kHipLFlexion, kHipLAbduction, kHipLRotation, kKneeLFlexion, kAnkleLDorsiflexion, kAnkleLAbduction,
  kHipRFlexion, kHipRAbduction, kHipRRotation, kKneeRFlexion, kAnkleRDorsiflexion, kAnkleRAbduction,
  kDofCount
};
constexpr int kDofs = kDofCount;
static_assert(kDofs == 32, "the paper's model has 32 DOF");

enum class DofUnit : std::uint8_t { kMetre, kRadian };

struct DofInfo {
  std::string_view name;  // anatomical, snake_case (CAN signal names derive from it)
  int segment;            // the segment this DOF moves (root DOF: pelvis)
  DofUnit unit;
  double min;             // bound, in the DOF's unit
  double max;
};

constexpr double kDeg = 3.14159265358979323846 / 180.0;

// Bounds are anatomical ranges of motion (rounded, from clinical references),
// widened where real CMU motion needs it (measured by the retargeting's
// clamp log on the shared clips, docs/body-model.md): lumbar extension to
// -40, hip flexion to 150, hip adduction to -45 and abduction to 90, hip
// rotation to +-60, knee flexion to 160 (deep crouch of 88_09), ankle
// dorsiflexion to 45 (bend/scoop of 02_06) and abduction to +-40. The root
// is bounded by the volume.
constexpr std::array<DofInfo, kDofs> kDofTable = {{
    {"root_x", kPelvis, DofUnit::kMetre, -3.0, 3.0},
    {"root_y", kPelvis, DofUnit::kMetre, -3.0, 3.0},
    {"root_z", kPelvis, DofUnit::kMetre, 0.0, 2.5},
    {"pelvis_rotation", kPelvis, DofUnit::kRadian, -180 * kDeg, 180 * kDeg},
    {"pelvis_tilt", kPelvis, DofUnit::kRadian, -90 * kDeg, 90 * kDeg},
    {"pelvis_obliquity", kPelvis, DofUnit::kRadian, -180 * kDeg, 180 * kDeg},
    {"lumbar_flexion", kTrunk, DofUnit::kRadian, -40 * kDeg, 90 * kDeg},
    {"lumbar_lateral_bending", kTrunk, DofUnit::kRadian, -40 * kDeg, 40 * kDeg},
    {"lumbar_rotation", kTrunk, DofUnit::kRadian, -45 * kDeg, 45 * kDeg},
    {"neck_flexion", kHead, DofUnit::kRadian, -60 * kDeg, 70 * kDeg},
    {"neck_lateral_bending", kHead, DofUnit::kRadian, -45 * kDeg, 45 * kDeg},
    {"neck_rotation", kHead, DofUnit::kRadian, -80 * kDeg, 80 * kDeg},
    {"shoulder_l_flexion", kUpperArmL, DofUnit::kRadian, -60 * kDeg, 180 * kDeg},
    {"shoulder_l_abduction", kUpperArmL, DofUnit::kRadian, -30 * kDeg, 180 * kDeg},
    {"shoulder_l_rotation", kUpperArmL, DofUnit::kRadian, -90 * kDeg, 90 * kDeg},
    {"elbow_l_flexion", kForearmL, DofUnit::kRadian, 0 * kDeg, 150 * kDeg},
    {"shoulder_r_flexion", kUpperArmR, DofUnit::kRadian, -60 * kDeg, 180 * kDeg},
    {"shoulder_r_abduction", kUpperArmR, DofUnit::kRadian, -30 * kDeg, 180 * kDeg},
    {"shoulder_r_rotation", kUpperArmR, DofUnit::kRadian, -90 * kDeg, 90 * kDeg},
    {"elbow_r_flexion", kForearmR, DofUnit::kRadian, 0 * kDeg, 150 * kDeg},
    {"hip_l_flexion", kThighL, DofUnit::kRadian, -30 * kDeg, 150 * kDeg},
    {"hip_l_abduction", kThighL, DofUnit::kRadian, -45 * kDeg, 90 * kDeg},
    {"hip_l_rotation", kThighL, DofUnit::kRadian, -60 * kDeg, 60 * kDeg},
    {"knee_l_flexion", kShinL, DofUnit::kRadian, 0 * kDeg, 160 * kDeg},
    {"ankle_l_dorsiflexion", kFootL, DofUnit::kRadian, -50 * kDeg, 45 * kDeg},
    {"ankle_l_abduction", kFootL, DofUnit::kRadian, -40 * kDeg, 40 * kDeg},
    {"hip_r_flexion", kThighR, DofUnit::kRadian, -30 * kDeg, 150 * kDeg},
    {"hip_r_abduction", kThighR, DofUnit::kRadian, -45 * kDeg, 90 * kDeg},
    {"hip_r_rotation", kThighR, DofUnit::kRadian, -60 * kDeg, 60 * kDeg},
    {"knee_r_flexion", kShinR, DofUnit::kRadian, 0 * kDeg, 160 * kDeg},
    {"ankle_r_dorsiflexion", kFootR, DofUnit::kRadian, -50 * kDeg, 45 * kDeg},
    {"ankle_r_abduction", kFootR, DofUnit::kRadian, -40 * kDeg, 40 * kDeg},
}};
constexpr const std::array<DofInfo, kDofs>& dof_table() { return kDofTable; }

using Pose = Eigen::Matrix<double, kDofs, 1>;

// Shape parameters of a performer (paper section 3.1.2 / 5.2): per segment
// its length along the segment axis and its girth as width (medio-lateral)
// and depth (antero-posterior) at the widest, plus where the limbs attach.
struct SegmentShape {
  double length = 0;
  double width = 0;
  double depth = 0;
};
struct BodyShape {
  std::array<SegmentShape, kSegments> segment{};
  double hip_half_width = 0;       // pelvis origin -> hip joint, along y
  double shoulder_half_width = 0;  // top of trunk -> shoulder joint, along y
  double height = 0;               // standing height this shape was made for
  double ankle_height = 0;         // ankle joint centre above the sole (foot frame -z)
};
// Segment geometry in its own frame (see forward_kinematics):
//  - pelvis: origin midway between the hip joints; +z up to the lumbar joint
//    (length), hips at (0, +-hip_half_width, 0).
//  - trunk: origin at the lumbar joint; +z up to the base of the neck
//    (length), shoulders at (0, +-shoulder_half_width, length).
//  - head: origin at the base of the neck; +z to the vertex (length; the
//    neck is part of the head segment).
//  - arms, legs: origin at the proximal joint, the segment along -z.
//  - hand: origin at the wrist, along -z; width = palm breadth (along x at
//    rest: palms face the thighs), depth = thickness (along y).
//  - foot: origin at the ankle, frame parallel to the shin's; the foot lies
//    along +x (length from heel to toe tip, the heel 22 % of it behind the
//    ankle), the sole at z = -ankle_height; width along y, depth = height
//    of the foot along z.

// The default performer, proportions from anthropometric tables scaled to
// `height_m` (the paper's dummy is 1.80 m).
BodyShape default_body_shape(double height_m = 1.80);

// Forward kinematics: the world pose of every segment frame. A segment's
// frame has its origin at the proximal joint; its axis points along -z at
// rest for limbs (from proximal to distal) and +z for trunk and head.
struct Skeleton {
  std::array<Eigen::Isometry3d, kSegments> world_T_segment;
  std::array<Eigen::Vector3d, kSegments> distal_end;  // world, end of the segment (foot: toe tip on the sole)
};
// Fraction of the foot's length behind the ankle (heel).
constexpr double kHeelFraction = 0.22;
// The joint offset of `segment` in its parent's frame (pelvis: zero).
Eigen::Vector3d joint_offset_in_parent(const BodyShape& shape, int segment);
// The rotation parent_R_segment of one joint for the given pose (root: world_R_pelvis).
Eigen::Matrix3d joint_rotation(const Pose& pose, int segment);
void forward_kinematics(const BodyShape& shape, const Pose& pose, Skeleton& out);

// The surface: a triangle mesh (>= 600 triangles) built from the shape,
// vertices stored in their segment's frame. Fixed capacity, no allocation.
constexpr int kMaxMeshVertices = 2048;
constexpr int kMaxMeshTriangles = 4096;
struct BodyMesh {
  int vertex_count = 0;
  int triangle_count = 0;
  std::array<Eigen::Vector3d, kMaxMeshVertices> vertex_local;
  std::array<std::uint8_t, kMaxMeshVertices> vertex_segment;
  std::array<std::array<std::uint16_t, 3>, kMaxMeshTriangles> triangles;  // outward CCW
  std::array<std::uint8_t, kMaxMeshTriangles> triangle_segment;
};
void build_mesh(const BodyShape& shape, BodyMesh& out);
// World positions of the mesh vertices for a posed skeleton (out.size() >= vertex_count).
void pose_mesh(const BodyMesh& mesh, const Skeleton& skeleton, std::span<Eigen::Vector3d> out);

// Oriented bounding ellipsoid of a segment (paper Fig. 7): axes aligned with
// the segment frame, semi-axes half the bounding box of the segment's mesh.
struct Ellipsoid {
  Eigen::Vector3d center_local = Eigen::Vector3d::Zero();
  Eigen::Vector3d semi_axes = Eigen::Vector3d::Zero();
};
std::array<Ellipsoid, kSegments> bounding_ellipsoids(const BodyMesh& mesh);

// Height of the root (hip joint centres) above the floor when standing
// upright with every angle zero: thigh + shin + ankle height.
double standing_root_height(const BodyShape& shape);
// All angles zero, the root at (x, y, standing_root_height): upright on the floor.
Pose rest_pose(const BodyShape& shape, double x = 0, double y = 0);
// Index of a DOF or segment by its name (-1 when unknown).
int dof_index(std::string_view name);
int segment_index(std::string_view name);

// Clamp every DOF into its bounds (angles of unbounded DOF wrapped to (-pi, pi];
// a non-finite value becomes 0, then clamped).
void clamp_to_bounds(Pose& pose);

}  // namespace hullcap::body
