// The 32-DOF body model: proportions, FK, mirror symmetry, mesh, OBE, and
// no allocation in forward kinematics / pose_mesh.

#include <catch2/catch.hpp>

#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <map>
#include <new>
#include <random>
#include <utility>
#include <vector>

#include "hullcap/core/body_model.hpp"

namespace {
std::atomic<long> g_allocations{0};
}
void* operator new(std::size_t n) {
  ++g_allocations;
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) {
  ++g_allocations;
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }

using namespace hullcap::body;
using Eigen::Vector3d;

namespace {

Pose random_pose(std::mt19937& rng) {
  Pose p;
  for (int i = 0; i < kDofs; ++i) {
    std::uniform_real_distribution<double> d(kDofTable[i].min, kDofTable[i].max);
    p[i] = d(rng);
  }
  return p;
}

BodyMesh& shared_mesh() {
  static BodyMesh mesh;
  static bool built = false;
  if (!built) {
    build_mesh(default_body_shape(), mesh);
    built = true;
  }
  return mesh;
}

}  // namespace

TEST_CASE("default shape: proportions of a 1.80 m performer") {
  const BodyShape s = default_body_shape();
  CHECK(s.height == Approx(1.80));
  const double chain = s.ankle_height + s.segment[kShinL].length + s.segment[kThighL].length +
                       s.segment[kPelvis].length + s.segment[kTrunk].length + s.segment[kHead].length;
  CHECK(chain == Approx(1.80).margin(1e-9));
  CHECK(standing_root_height(s) == Approx(0.954).margin(0.01));
  // Arm span (fingertip to fingertip, arms out) close to the height: Winter's
  // segment lengths give 1.09 H between joint centres and fingertips.
  const double span = 2 * (s.shoulder_half_width + s.segment[kUpperArmL].length + s.segment[kForearmL].length +
                           s.segment[kHandL].length);
  CHECK(span > 1.0 * 1.80);
  CHECK(span < 1.12 * 1.80);
  // Scales with the height.
  const BodyShape t = default_body_shape(1.60);
  CHECK(t.segment[kThighR].length == Approx(s.segment[kThighR].length * 1.6 / 1.8));
}

TEST_CASE("forward kinematics at rest: a 1.80 m figure standing on the floor") {
  const BodyShape s = default_body_shape();
  Skeleton sk;
  forward_kinematics(s, rest_pose(s, 0.5, -0.25), sk);
  CHECK(sk.distal_end[kHead].z() == Approx(1.80).margin(1e-9));
  CHECK(sk.distal_end[kFootL].z() == Approx(0.0).margin(1e-9));
  CHECK(sk.distal_end[kFootR].z() == Approx(0.0).margin(1e-9));
  // Toes forward (+x), left foot at +y.
  CHECK(sk.distal_end[kFootL].x() > 0.5 + 0.15);
  CHECK(sk.world_T_segment[kFootL].translation().y() == Approx(-0.25 + s.hip_half_width));
  CHECK(sk.world_T_segment[kUpperArmL].translation().z() == Approx(0.818 * 1.8).margin(1e-9));
  // Hands hang beside the thighs, fingertips above the knees.
  CHECK(sk.distal_end[kHandL].z() > sk.world_T_segment[kShinL].translation().z());
  CHECK(sk.distal_end[kHandR].y() < -0.25);

  // The mesh spans the height: from the floor (soles) to the vertex.
  const BodyMesh& mesh = shared_mesh();
  std::vector<Vector3d> v(mesh.vertex_count);
  pose_mesh(mesh, sk, v);
  double zmin = 1e9, zmax = -1e9;
  for (const auto& p : v) {
    zmin = std::min(zmin, p.z());
    zmax = std::max(zmax, p.z());
  }
  CHECK(zmax == Approx(1.80).margin(0.01));
  CHECK(zmin == Approx(0.0).margin(0.01));
}

TEST_CASE("forward kinematics keeps segment lengths and joint connectivity") {
  const BodyShape s = default_body_shape(1.72);
  std::mt19937 rng(7);
  Skeleton sk;
  for (int trial = 0; trial < 50; ++trial) {
    forward_kinematics(s, random_pose(rng), sk);
    for (int seg = 0; seg < kSegments; ++seg) {
      const auto& w = sk.world_T_segment[seg];
      CHECK((w.linear().transpose() * w.linear() - Eigen::Matrix3d::Identity()).norm() < 1e-12);
      CHECK(w.linear().determinant() == Approx(1.0));
      if (seg == kFootL || seg == kFootR) continue;
      CHECK((sk.distal_end[seg] - w.translation()).norm() == Approx(s.segment[seg].length));
    }
    // A limb starts where its parent limb ends.
    for (int seg : {kForearmL, kHandL, kForearmR, kHandR, kShinL, kFootL, kShinR, kFootR, kTrunk, kHead}) {
      CHECK((sk.world_T_segment[seg].translation() - sk.distal_end[kParent[seg]]).norm() < 1e-12);
    }
  }
}

TEST_CASE("forward kinematics: positive angles mean the documented motion") {
  const BodyShape s = default_body_shape();
  auto limb_dir = [&](int dof, double value, int seg) {
    Pose p = rest_pose(s);
    p[dof] = value;
    Skeleton sk;
    forward_kinematics(s, p, sk);
    return Vector3d((sk.distal_end[seg] - sk.world_T_segment[seg].translation()).normalized());
  };
  CHECK(limb_dir(kShoulderLFlexion, 1.0, kUpperArmL).x() > 0.8);   // forward
  CHECK(limb_dir(kShoulderRFlexion, 1.0, kUpperArmR).x() > 0.8);
  CHECK(limb_dir(kShoulderLAbduction, 1.0, kUpperArmL).y() > 0.8);  // away from midline
  CHECK(limb_dir(kShoulderRAbduction, 1.0, kUpperArmR).y() < -0.8);
  CHECK(limb_dir(kHipLFlexion, 1.0, kThighL).x() > 0.8);
  CHECK(limb_dir(kHipRAbduction, 0.8, kThighR).y() < -0.7);
  CHECK(limb_dir(kKneeLFlexion, 1.0, kShinL).x() < -0.8);            // foot goes back
  CHECK(limb_dir(kElbowRFlexion, 1.0, kForearmR).x() > 0.8);         // hand comes forward
  CHECK(limb_dir(kLumbarFlexion, 0.5, kTrunk).x() > 0.4);            // bends forward
  CHECK(limb_dir(kLumbarLateralBending, 0.5, kTrunk).y() > 0.4);     // to the left
  CHECK(limb_dir(kAnkleLDorsiflexion, 0.4, kFootL).z() > 0.0);       // toes up
  CHECK(limb_dir(kAnkleLAbduction, 0.4, kFootL).y() > 0.2);          // toes out (left)
  CHECK(limb_dir(kAnkleRAbduction, 0.4, kFootR).y() < -0.2);         // toes out (right)
  CHECK(limb_dir(kPelvisTilt, 0.5, kTrunk).x() > 0.4);               // leans forward
}

TEST_CASE("left and right are mirror images for equal DOF values") {
  const BodyShape s = default_body_shape();
  std::mt19937 rng(11);
  const std::pair<int, int> pairs[] = {
      {kShoulderLFlexion, kShoulderRFlexion}, {kShoulderLAbduction, kShoulderRAbduction},
      {kShoulderLRotation, kShoulderRRotation}, {kElbowLFlexion, kElbowRFlexion},
      {kHipLFlexion, kHipRFlexion}, {kHipLAbduction, kHipRAbduction}, {kHipLRotation, kHipRRotation},
      {kKneeLFlexion, kKneeRFlexion}, {kAnkleLDorsiflexion, kAnkleRDorsiflexion},
      {kAnkleLAbduction, kAnkleRAbduction}};
  const std::pair<int, int> segs[] = {{kUpperArmL, kUpperArmR}, {kForearmL, kForearmR}, {kHandL, kHandR},
                                      {kThighL, kThighR}, {kShinL, kShinR}, {kFootL, kFootR}};
  for (int trial = 0; trial < 30; ++trial) {
    Pose p = random_pose(rng);
    // Only sagittal motion of the midline (no lateral bending / rotations).
    p[kRootY] = 0;
    p[kPelvisRotation] = p[kPelvisObliquity] = 0;
    p[kLumbarLateralBending] = p[kLumbarRotation] = 0;
    p[kNeckLateralBending] = p[kNeckRotation] = 0;
    for (auto [l, r] : pairs) p[r] = p[l];
    Skeleton sk;
    forward_kinematics(s, p, sk);
    const Eigen::Vector3d mirror(1, -1, 1);
    for (auto [l, r] : segs) {
      CHECK((sk.distal_end[l].cwiseProduct(mirror) - sk.distal_end[r]).norm() < 1e-12);
      CHECK((sk.world_T_segment[l].translation().cwiseProduct(mirror) - sk.world_T_segment[r].translation()).norm() <
            1e-12);
    }
  }
}

TEST_CASE("mesh: enough triangles, closed, outward normals") {
  const BodyMesh& m = shared_mesh();
  CHECK(m.triangle_count >= 600);
  CHECK(m.vertex_count <= kMaxMeshVertices);
  // Closed: every directed edge has exactly one opposite edge in the same segment.
  std::map<std::pair<int, int>, int> edges;
  for (int t = 0; t < m.triangle_count; ++t) {
    const auto& tri = m.triangles[t];
    for (int k = 0; k < 3; ++k) {
      CHECK(m.vertex_segment[tri[k]] == m.triangle_segment[t]);
      edges[{tri[k], tri[(k + 1) % 3]}]++;
    }
  }
  long unmatched = 0, duplicated = 0;
  for (const auto& [e, n] : edges) {
    if (n != 1) ++duplicated;
    if (!edges.count({e.second, e.first})) ++unmatched;
  }
  CHECK(unmatched == 0);
  CHECK(duplicated == 0);
  // Outward: the signed volume of each segment's closed surface is positive,
  // and of the right size for the whole body (about 0.07-0.09 m^3 at 1.80 m).
  std::array<double, kSegments> volume{};
  for (int t = 0; t < m.triangle_count; ++t) {
    const auto& tri = m.triangles[t];
    const Vector3d& a = m.vertex_local[tri[0]];
    const Vector3d& b = m.vertex_local[tri[1]];
    const Vector3d& c = m.vertex_local[tri[2]];
    volume[m.triangle_segment[t]] += a.dot(b.cross(c)) / 6.0;
  }
  double total = 0;
  for (int s = 0; s < kSegments; ++s) {
    INFO("segment " << kSegmentNames[s] << " volume " << volume[s]);
    CHECK(volume[s] > 0);
    total += volume[s];
  }
  CHECK(total > 0.05);
  CHECK(total < 0.11);
}

TEST_CASE("OBE: the bounding box's ellipsoid hugs its segment's surface") {
  // Semi-axes = half the segment mesh's bounding box (paper Fig. 7). The
  // ellipsoid inscribed in that box cuts off the ends of a tube, so not every
  // vertex is inside; measured (2026-12-12): the normalized radius |q| of the
  // vertices has a median of 1.03-1.12 per segment, a maximum of 1.37 (foot).
  const BodyMesh& m = shared_mesh();
  const auto obe = bounding_ellipsoids(m);
  std::array<std::vector<double>, kSegments> radius;
  for (int i = 0; i < m.vertex_count; ++i) {
    const int s = m.vertex_segment[i];
    const Vector3d q = (m.vertex_local[i] - obe[s].center_local).cwiseQuotient(obe[s].semi_axes);
    radius[s].push_back(q.norm());
    // Every vertex is inside the bounding box, touching it on every side.
    CHECK(q.cwiseAbs().maxCoeff() <= 1.0 + 1e-9);
  }
  for (int s = 0; s < kSegments; ++s) {
    auto& r = radius[s];
    std::sort(r.begin(), r.end());
    const long within = std::count_if(r.begin(), r.end(), [](double x) { return x <= 1.15; });
    INFO("segment " << kSegmentNames[s] << " median |q| " << r[r.size() / 2] << " max " << r.back());
    CHECK(obe[s].semi_axes.minCoeff() > 0.005);
    CHECK(r[r.size() / 2] <= 1.15);                        // half the vertices within 15 % of the OBE
    CHECK(within >= static_cast<long>(r.size()) * 6 / 10);  // most of them within the 15 % shell
    CHECK(r.back() <= 1.4);
    CHECK(r.front() <= 1.0 + 1e-9);  // the poles touch the OBE
  }
  // A limb's OBE is long along its axis (z), a foot's along x.
  CHECK(obe[kThighL].semi_axes.z() > 2 * obe[kThighL].semi_axes.x());
  CHECK(obe[kFootR].semi_axes.x() > 2 * obe[kFootR].semi_axes.y());
}

TEST_CASE("clamp_to_bounds clamps and wraps") {
  Pose p = Pose::Constant(10.0);
  p[kPelvisRotation] = 3 * 3.14159265358979;  // wraps to ~pi
  p[kKneeLFlexion] = -1.0;
  clamp_to_bounds(p);
  for (int i = 0; i < kDofs; ++i) {
    CHECK(p[i] >= kDofTable[i].min - 1e-12);
    CHECK(p[i] <= kDofTable[i].max + 1e-12);
  }
  CHECK(std::abs(p[kPelvisRotation]) == Approx(3.14159265358979).margin(1e-6));
  CHECK(p[kKneeLFlexion] == 0.0);
  CHECK(p[kElbowRFlexion] == Approx(150 * kDeg));
  CHECK(dof_index("knee_l_flexion") == kKneeLFlexion);
  CHECK(segment_index("foot_r") == kFootR);
  CHECK(dof_index("nope") == -1);
}

TEST_CASE("forward kinematics and pose_mesh allocate nothing") {
  const BodyShape s = default_body_shape();
  const BodyMesh& m = shared_mesh();
  std::vector<Vector3d> v(m.vertex_count);
  std::mt19937 rng(3);
  std::vector<Pose> poses;
  for (int i = 0; i < 100; ++i) poses.push_back(random_pose(rng));
  Skeleton sk;
  const long before = g_allocations.load();
  double sum = 0;
  for (const Pose& p : poses) {
    forward_kinematics(s, p, sk);
    pose_mesh(m, sk, v);
    sum += v[0].x();
  }
  const long after = g_allocations.load();
  CHECK(after - before == 0);
  CHECK(std::isfinite(sum));
}
