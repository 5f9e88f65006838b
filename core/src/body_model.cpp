// The 32-DOF body model: shape, forward kinematics, surface mesh, OBE.
// See body_model.hpp for the frames and the rotation order of every joint.

#include "hullcap/core/body_model.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace hullcap::body {
namespace {

using Eigen::Matrix3d;
using Eigen::Vector3d;

inline Matrix3d rot_x(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Matrix3d r;
  r << 1, 0, 0, 0, c, -s, 0, s, c;
  return r;
}
inline Matrix3d rot_y(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Matrix3d r;
  r << c, 0, s, 0, 1, 0, -s, 0, c;
  return r;
}
inline Matrix3d rot_z(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Matrix3d r;
  r << c, -s, 0, s, c, 0, 0, 0, 1;
  return r;
}

bool is_right(int segment) {
  return segment == kUpperArmR || segment == kForearmR || segment == kHandR || segment == kThighR ||
         segment == kShinR || segment == kFootR;
}

}  // namespace

BodyShape default_body_shape(double height_m) {
  // Proportions of the standing height H (Drillis & Contini / Winter,
  // "Biomechanics and Motor Control of Human Movement", segment lengths;
  // girths rounded from adult male anthropometric tables). The vertical
  // chain ankle 0.039 + shin 0.246 + thigh 0.245 + pelvis 0.090 + trunk
  // 0.198 + head 0.182 sums to exactly 1.000 H.
  const double h = height_m;
  BodyShape s;
  auto set = [&](int seg, double length, double width, double depth) {
    s.segment[seg] = SegmentShape{length * h, width * h, depth * h};
  };
  set(kPelvis, 0.090, 0.185, 0.120);
  set(kTrunk, 0.198, 0.190, 0.125);
  set(kHead, 0.182, 0.087, 0.110);
  for (int side = 0; side < 2; ++side) {
    const int o = side * 3;
    set(kUpperArmL + o, 0.186, 0.058, 0.058);
    set(kForearmL + o, 0.146, 0.047, 0.045);
    set(kHandL + o, 0.108, 0.050, 0.020);
    set(kThighL + o, 0.245, 0.092, 0.095);
    set(kShinL + o, 0.246, 0.062, 0.068);
    set(kFootL + o, 0.152, 0.055, 0.045);
  }
  s.hip_half_width = 0.050 * h;
  s.shoulder_half_width = 0.104 * h;
  s.ankle_height = 0.039 * h;
  s.height = h;
  return s;
}

Eigen::Vector3d joint_offset_in_parent(const BodyShape& shape, int segment) {
  const auto len = [&](int seg) { return shape.segment[seg].length; };
  switch (segment) {
    case kPelvis: return Vector3d::Zero();
    case kTrunk: return Vector3d(0, 0, len(kPelvis));
    case kHead: return Vector3d(0, 0, len(kTrunk));
    case kUpperArmL: return Vector3d(0, shape.shoulder_half_width, len(kTrunk));
    case kUpperArmR: return Vector3d(0, -shape.shoulder_half_width, len(kTrunk));
    case kThighL: return Vector3d(0, shape.hip_half_width, 0);
    case kThighR: return Vector3d(0, -shape.hip_half_width, 0);
    default: return Vector3d(0, 0, -len(kParent[segment]));
  }
}

Eigen::Matrix3d joint_rotation(const Pose& q, int segment) {
  // Mirror: the right side negates rotations about x and z.
  const double m = is_right(segment) ? -1.0 : 1.0;
  switch (segment) {
    case kPelvis:
      return rot_z(q[kPelvisRotation]) * rot_y(q[kPelvisTilt]) * rot_x(q[kPelvisObliquity]);
    case kTrunk:
      return rot_y(q[kLumbarFlexion]) * rot_x(-q[kLumbarLateralBending]) * rot_z(q[kLumbarRotation]);
    case kHead:
      return rot_y(q[kNeckFlexion]) * rot_x(-q[kNeckLateralBending]) * rot_z(q[kNeckRotation]);
    case kUpperArmL:
      return rot_y(-q[kShoulderLFlexion]) * rot_x(q[kShoulderLAbduction]) * rot_z(-q[kShoulderLRotation]);
    case kUpperArmR:
      return rot_y(-q[kShoulderRFlexion]) * rot_x(m * q[kShoulderRAbduction]) *
             rot_z(-m * q[kShoulderRRotation]);
    case kForearmL: return rot_y(-q[kElbowLFlexion]);
    case kForearmR: return rot_y(-q[kElbowRFlexion]);
    case kThighL:
      return rot_y(-q[kHipLFlexion]) * rot_x(q[kHipLAbduction]) * rot_z(-q[kHipLRotation]);
    case kThighR:
      return rot_y(-q[kHipRFlexion]) * rot_x(m * q[kHipRAbduction]) * rot_z(-m * q[kHipRRotation]);
    case kShinL: return rot_y(q[kKneeLFlexion]);
    case kShinR: return rot_y(q[kKneeRFlexion]);
    case kFootL: return rot_z(q[kAnkleLAbduction]) * rot_y(-q[kAnkleLDorsiflexion]);
    case kFootR: return rot_z(m * q[kAnkleRAbduction]) * rot_y(-q[kAnkleRDorsiflexion]);
    default: return Matrix3d::Identity();  // hands: rigid wrists
  }
}

void forward_kinematics(const BodyShape& shape, const Pose& pose, Skeleton& out) {
  for (int seg = 0; seg < kSegments; ++seg) {
    Eigen::Isometry3d& w = out.world_T_segment[seg];
    const Matrix3d r = joint_rotation(pose, seg);
    if (seg == kPelvis) {
      w.linear() = r;
      w.translation() = pose.head<3>();
    } else {
      const Eigen::Isometry3d& p = out.world_T_segment[kParent[seg]];
      w.linear() = p.linear() * r;
      w.translation() = p * joint_offset_in_parent(shape, seg);
    }
    w.makeAffine();
    const double len = shape.segment[seg].length;
    Vector3d end_local;
    if (seg == kPelvis || seg == kTrunk || seg == kHead) {
      end_local = Vector3d(0, 0, len);
    } else if (seg == kFootL || seg == kFootR) {
      end_local = Vector3d((1.0 - kHeelFraction) * len, 0, -shape.ankle_height);
    } else {
      end_local = Vector3d(0, 0, -len);
    }
    out.distal_end[seg] = w * end_local;
  }
}

// ---------------------------------------------------------------- the mesh
namespace {

constexpr int kSides = 10;  // vertices per ring
constexpr int kRings = 6;   // rings per segment (plus two poles)

// A segment's surface as a tube: a centre line from pole0 to pole1 along
// `axis` (a unit vector of the segment frame), rings of superellipses whose
// semi-axes follow a profile, rounded towards both poles (capsule-like).
struct ProfilePoint {
  double u;        // 0 at pole0, 1 at pole1
  double scale_a;  // semi-axis a as a fraction of its maximum
  double scale_b;
  double offset_b;  // centre offset along e2 as a fraction of the max semi-axis b
};
struct TubeSpec {
  Vector3d pole0, axis, e1, e2;  // (e1, e2, axis) right-handed
  double length = 0;             // pole0 -> pole1 along axis
  double a = 0, b = 0;           // maximum semi-axes along e1, e2
  double exponent = 2;           // superellipse exponent (2 = ellipse)
  double round0 = 0, round1 = 0;  // length of the rounding at each pole
  const ProfilePoint* profile = nullptr;
  int profile_count = 0;
};

void profile_at(const TubeSpec& t, double u, double& sa, double& sb, double& ob) {
  const ProfilePoint* p = t.profile;
  int i = 0;
  while (i + 2 < t.profile_count && u > p[i + 1].u) ++i;
  const ProfilePoint& p0 = p[i];
  const ProfilePoint& p1 = p[i + 1];
  const double f = std::clamp((u - p0.u) / (p1.u - p0.u), 0.0, 1.0);
  sa = p0.scale_a + f * (p1.scale_a - p0.scale_a);
  sb = p0.scale_b + f * (p1.scale_b - p0.scale_b);
  ob = p0.offset_b + f * (p1.offset_b - p0.offset_b);
}

double rounding(double s, double r) {
  if (r <= 0 || s >= r) return 1.0;
  const double x = 1.0 - s / r;
  return std::sqrt(std::max(0.0, 1.0 - x * x));
}

void superellipse(double theta, double exponent, double& c, double& s) {
  const double ct = std::cos(theta), st = std::sin(theta);
  const double p = 2.0 / exponent;
  c = std::copysign(std::pow(std::abs(ct), p), ct);
  s = std::copysign(std::pow(std::abs(st), p), st);
}

void add_tube(const TubeSpec& t, int segment, BodyMesh& m) {
  const int base = m.vertex_count;
  // Pole 0, rings, pole 1.
  const auto centre = [&](double u, double ob) {
    return Vector3d(t.pole0 + u * t.length * t.axis + ob * t.b * t.e2);
  };
  double sa, sb, ob;
  profile_at(t, 0.0, sa, sb, ob);
  m.vertex_local[m.vertex_count] = centre(0.0, ob);
  m.vertex_segment[m.vertex_count++] = static_cast<std::uint8_t>(segment);
  for (int r = 0; r < kRings; ++r) {
    // Rings crowd towards the rounded ends (a cosine spacing).
    const double v = (r + 0.5) / kRings;
    const double u = 0.5 - 0.5 * std::cos(std::numbers::pi * v);
    profile_at(t, u, sa, sb, ob);
    const double s0 = u * t.length, s1 = (1.0 - u) * t.length;
    const double round = rounding(s0, t.round0) * rounding(s1, t.round1);
    const Vector3d c = centre(u, ob);
    for (int k = 0; k < kSides; ++k) {
      double ck, sk;
      superellipse(2.0 * std::numbers::pi * k / kSides, t.exponent, ck, sk);
      m.vertex_local[m.vertex_count] = c + round * (sa * t.a * ck * t.e1 + sb * t.b * sk * t.e2);
      m.vertex_segment[m.vertex_count++] = static_cast<std::uint8_t>(segment);
    }
  }
  profile_at(t, 1.0, sa, sb, ob);
  const int pole1 = m.vertex_count;
  m.vertex_local[m.vertex_count] = centre(1.0, ob);
  m.vertex_segment[m.vertex_count++] = static_cast<std::uint8_t>(segment);

  const auto ring = [&](int r, int k) { return static_cast<std::uint16_t>(base + 1 + r * kSides + (k % kSides)); };
  const auto tri = [&](int a, int b, int c) {
    m.triangles[m.triangle_count] = {static_cast<std::uint16_t>(a), static_cast<std::uint16_t>(b),
                                     static_cast<std::uint16_t>(c)};
    m.triangle_segment[m.triangle_count++] = static_cast<std::uint8_t>(segment);
  };
  // Sides: with (e1, e2, axis) right-handed, (theta, u) increasing gives
  // (d/dtheta x d/du) pointing outward.
  for (int r = 0; r + 1 < kRings; ++r) {
    for (int k = 0; k < kSides; ++k) {
      tri(ring(r, k), ring(r, k + 1), ring(r + 1, k));
      tri(ring(r, k + 1), ring(r + 1, k + 1), ring(r + 1, k));
    }
  }
  // Caps: pole 0 looks along -axis, pole 1 along +axis.
  for (int k = 0; k < kSides; ++k) {
    tri(base, ring(0, k + 1), ring(0, k));
    tri(pole1, ring(kRings - 1, k), ring(kRings - 1, k + 1));
  }
}

// Profiles (u, scale_a, scale_b, offset_b).
constexpr ProfilePoint kUniform[] = {{0, 1, 1, 0}, {1, 1, 1, 0}};
constexpr ProfilePoint kPelvisProfile[] = {{0, 1, 1, 0}, {0.6, 1, 1, 0}, {1, 0.85, 0.8, 0}};
// Trunk: waist at the bottom, chest, narrower at the shoulders' top.
constexpr ProfilePoint kTrunkProfile[] = {{0, 0.88, 0.9, 0}, {0.3, 0.84, 0.88, 0}, {0.7, 1, 1, 0}, {1, 0.9, 0.8, 0}};
// Head: the neck (narrow) then the skull; a is depth (x), b width (y).
constexpr ProfilePoint kHeadProfile[] = {{0, 0.55, 0.7, 0},  {0.3, 0.55, 0.7, 0}, {0.42, 0.9, 0.85, 0},
                                         {0.7, 1, 1, 0},     {1, 0.9, 0.9, 0}};
// Limbs: thick at the proximal end, tapering distally.
constexpr ProfilePoint kUpperArmProfile[] = {{0, 1, 1, 0}, {0.3, 1, 1, 0}, {1, 0.8, 0.8, 0}};
constexpr ProfilePoint kForearmProfile[] = {{0, 0.95, 0.95, 0}, {0.25, 1, 1, 0}, {1, 0.65, 0.75, 0}};
constexpr ProfilePoint kThighProfile[] = {{0, 1, 1, 0}, {0.25, 1, 1, 0}, {1, 0.68, 0.68, 0}};
constexpr ProfilePoint kShinProfile[] = {{0, 0.9, 0.9, 0}, {0.3, 1, 1, 0}, {1, 0.6, 0.6, 0}};
// Hand: palm then fingers, thinner and slightly narrower.
constexpr ProfilePoint kHandProfile[] = {{0, 0.9, 0.9, 0}, {0.5, 1, 1, 0}, {1, 0.8, 0.6, 0}};
// Foot along +x: e1 = y (width), e2 = z (height). Tall at the heel/ankle,
// flat towards the toes, centre line lowered so the sole stays on z = -ankle.
constexpr ProfilePoint kFootProfile[] = {{0, 0.75, 1, 0}, {0.3, 0.9, 1, 0}, {0.7, 1, 0.55, -0.45}, {1, 0.85, 0.4, -0.6}};

TubeSpec limb_tube(const SegmentShape& s, const ProfilePoint* prof, int n, double cap0, double cap1) {
  // Along -z: e1 = x (depth), e2 = -y (width) so that e1 x e2 = -z.
  TubeSpec t;
  const double rmax = 0.5 * std::max(s.width, s.depth);
  t.pole0 = Vector3d(0, 0, cap0 * rmax);
  t.axis = Vector3d(0, 0, -1);
  t.e1 = Vector3d(1, 0, 0);
  t.e2 = Vector3d(0, -1, 0);
  t.length = s.length + (cap0 + cap1) * rmax;
  t.a = 0.5 * s.depth;
  t.b = 0.5 * s.width;
  t.round0 = std::max(1e-6, cap0 * rmax * 1.6);
  t.round1 = std::max(1e-6, cap1 * rmax * 1.6);
  t.profile = prof;
  t.profile_count = n;
  return t;
}

template <int N>
TubeSpec limb(const SegmentShape& s, const ProfilePoint (&prof)[N], double cap0, double cap1) {
  return limb_tube(s, prof, N, cap0, cap1);
}

// An upright tube (axis +z, depth on x, width on y); lengths are fractions
// of the segment length.
struct UprightTubeFractions {
  double pole0_z, length, exponent, round0, round1;
};

template <int N>
TubeSpec upright_tube(const SegmentShape& s, const UprightTubeFractions& f,
                      const ProfilePoint (&prof)[N]) {
  TubeSpec t;
  t.pole0 = Vector3d(0, 0, f.pole0_z * s.length);
  t.axis = Vector3d(0, 0, 1);
  t.e1 = Vector3d(1, 0, 0);
  t.e2 = Vector3d(0, 1, 0);
  t.length = f.length * s.length;
  t.a = 0.5 * s.depth;
  t.b = 0.5 * s.width;
  t.exponent = f.exponent;
  t.round0 = f.round0 * s.length;
  t.round1 = f.round1 * s.length;
  t.profile = prof;
  t.profile_count = N;
  return t;
}

}  // namespace

void build_mesh(const BodyShape& shape, BodyMesh& m) {
  m.vertex_count = 0;
  m.triangle_count = 0;
  for (int seg = 0; seg < kSegments; ++seg) {
    const SegmentShape& s = shape.segment[seg];
    TubeSpec t;
    switch (seg) {
      // Pelvis, trunk and head: upright tubes along the segment's z axis.
      case kPelvis:  // from below the hip joints up to the lumbar joint; boxy
        t = upright_tube(s, {-0.45, 1.5, 2.6, 0.5, 0.2}, kPelvisProfile);
        break;
      case kTrunk: t = upright_tube(s, {-0.05, 1.1, 2.6, 0.1, 0.3}, kTrunkProfile); break;
      case kHead: t = upright_tube(s, {-0.05, 1.05, 2.0, 0.05, 0.35}, kHeadProfile); break;
      case kUpperArmL: case kUpperArmR: t = limb(s, kUpperArmProfile, 0.9, 0.3); break;
      case kForearmL: case kForearmR: t = limb(s, kForearmProfile, 0.2, 0.2); break;
      case kThighL: case kThighR: t = limb(s, kThighProfile, 0.5, 0.3); break;
      case kShinL: case kShinR: t = limb(s, kShinProfile, 0.2, 0.3); break;
      case kHandL: case kHandR: {
        // The palm's breadth lies along x at rest (palms facing the thighs).
        SegmentShape h{s.length, s.depth, s.width};  // limb_tube puts depth on x
        t = limb(h, kHandProfile, 0.1, 0.6);
        t.a = 0.5 * s.width;
        t.b = 0.5 * s.depth;
        t.round0 = 0.2 * s.width;
        t.round1 = 0.25 * s.length;
        t.exponent = 2.6;
        break;
      }
      case kFootL: case kFootR: {
        // Along +x: e1 = y, e2 = z. The tube's max half-height b and its
        // centre are chosen so the sole (centre - b) is at -ankle_height.
        const double half_h = 0.5 * s.depth;
        t.pole0 = Vector3d(-kHeelFraction * s.length, 0, -shape.ankle_height + half_h);
        t.axis = Vector3d(1, 0, 0);
        t.e1 = Vector3d(0, 1, 0);
        t.e2 = Vector3d(0, 0, 1);
        t.length = s.length;
        t.a = 0.5 * s.width;
        t.b = half_h;
        t.exponent = 2.6;
        t.round0 = 0.12 * s.length;
        t.round1 = 0.15 * s.length;
        t.profile = kFootProfile;
        t.profile_count = 4;
        break;
      }
      default: t = limb(s, kUniform, 0.5, 0.5); break;
    }
    add_tube(t, seg, m);
  }
}

void pose_mesh(const BodyMesh& mesh, const Skeleton& skeleton, std::span<Eigen::Vector3d> out) {
  const int n = std::min<int>(mesh.vertex_count, static_cast<int>(out.size()));
  for (int i = 0; i < n; ++i) {
    const Eigen::Isometry3d& t = skeleton.world_T_segment[mesh.vertex_segment[i]];
    out[i] = t.linear() * mesh.vertex_local[i] + t.translation();
  }
}

std::array<Ellipsoid, kSegments> bounding_ellipsoids(const BodyMesh& mesh) {
  std::array<Vector3d, kSegments> lo, hi;
  lo.fill(Vector3d::Constant(1e300));
  hi.fill(Vector3d::Constant(-1e300));
  for (int i = 0; i < mesh.vertex_count; ++i) {
    const int s = mesh.vertex_segment[i];
    lo[s] = lo[s].cwiseMin(mesh.vertex_local[i]);
    hi[s] = hi[s].cwiseMax(mesh.vertex_local[i]);
  }
  std::array<Ellipsoid, kSegments> e{};
  for (int s = 0; s < kSegments; ++s) {
    if (lo[s].x() > hi[s].x()) continue;  // no vertices
    e[s].center_local = 0.5 * (lo[s] + hi[s]);
    e[s].semi_axes = 0.5 * (hi[s] - lo[s]);
  }
  return e;
}

void clamp_to_bounds(Pose& pose) {
  for (int i = 0; i < kDofs; ++i) {
    const DofInfo& d = kDofTable[i];
    double v = pose[i];
    if (!std::isfinite(v)) v = 0;
    if (d.unit == DofUnit::kRadian && d.max - d.min >= 2 * std::numbers::pi - 1e-9) {
      v = std::remainder(v, 2 * std::numbers::pi);  // [-pi, pi]
      if (v <= -std::numbers::pi) v += 2 * std::numbers::pi;
    } else {
      v = std::clamp(v, d.min, d.max);
    }
    pose[i] = v;
  }
}

}  // namespace hullcap::body

namespace hullcap::body {

double standing_root_height(const BodyShape& shape) {
  return shape.segment[kThighL].length + shape.segment[kShinL].length + shape.ankle_height;
}

Pose rest_pose(const BodyShape& shape, double x, double y) {
  Pose p = Pose::Zero();
  p[kRootX] = x;
  p[kRootY] = y;
  p[kRootZ] = standing_root_height(shape);
  return p;
}

int dof_index(std::string_view name) {
  for (int i = 0; i < kDofs; ++i)
    if (kDofTable[i].name == name) return i;
  return -1;
}

int segment_index(std::string_view name) {
  for (int i = 0; i < kSegments; ++i)
    if (kSegmentNames[i] == name) return i;
  return -1;
}

}  // namespace hullcap::body
