#pragma once
// Test helper for the fitting tests: the exact volume of a posed body mesh
// as voxel centres (a voxel is kept when its centre is inside the closed
// tube of at least one segment; ray parity per segment, per grid column),
// and the paper's posture error (mean distance of corresponding vertices).

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <utility>
#include <vector>

#include "hullcap/core/body_model.hpp"

namespace fit_test {

// Voxels of the exact volume of the posed mesh on a grid with vertices at
// multiples of `voxel`: boundary voxels (some but not all of the 8 vertices
// inside: what the carver outputs by default, the paper's set) or, with
// `filled`, every voxel with an inside vertex.
inline std::vector<Eigen::Vector3f> exact_volume(const hullcap::body::BodyShape& shape, const hullcap::body::Pose& pose,
                                                 double voxel, bool filled = false) {
  using namespace hullcap::body;
  static BodyMesh mesh;
  build_mesh(shape, mesh);
  Skeleton sk;
  forward_kinematics(shape, pose, sk);
  std::vector<Eigen::Vector3d> v(mesh.vertex_count);
  pose_mesh(mesh, sk, v);
  Eigen::Vector3d lo = v[0], hi = v[0];
  for (const auto& p : v) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const long x0 = static_cast<long>(std::floor(lo.x() / voxel)) - 1, x1 = static_cast<long>(std::ceil(hi.x() / voxel)) + 1;
  const long y0 = static_cast<long>(std::floor(lo.y() / voxel)) - 1, y1 = static_cast<long>(std::ceil(hi.y() / voxel)) + 1;
  const long z0 = static_cast<long>(std::floor(lo.z() / voxel)) - 1, z1 = static_cast<long>(std::ceil(hi.z() / voxel)) + 1;
  const long nx = x1 - x0 + 1, ny = y1 - y0 + 1, nz = z1 - z0 + 1;
  std::vector<std::uint8_t> in(static_cast<std::size_t>(nx * ny * nz), 0);
  std::vector<std::pair<double, double>> inside;
  std::vector<double> z;
  for (long ix = 0; ix < nx; ++ix) {
    for (long iy = 0; iy < ny; ++iy) {
      const double x = (x0 + ix) * voxel + 1.1e-7, y = (y0 + iy) * voxel + 2.3e-7;
      inside.clear();
      for (int seg = 0; seg < kSegments; ++seg) {
        z.clear();
        for (int t = 0; t < mesh.triangle_count; ++t) {
          if (mesh.triangle_segment[t] != seg) continue;
          const Eigen::Vector3d& a = v[mesh.triangles[t][0]];
          const Eigen::Vector3d& b = v[mesh.triangles[t][1]];
          const Eigen::Vector3d& c = v[mesh.triangles[t][2]];
          const double det = (b.x() - a.x()) * (c.y() - a.y()) - (c.x() - a.x()) * (b.y() - a.y());
          if (std::abs(det) < 1e-18) continue;
          const double l1 = ((x - a.x()) * (c.y() - a.y()) - (c.x() - a.x()) * (y - a.y())) / det;
          const double l2 = ((b.x() - a.x()) * (y - a.y()) - (x - a.x()) * (b.y() - a.y())) / det;
          if (l1 < 0 || l2 < 0 || l1 + l2 > 1) continue;
          z.push_back(a.z() + l1 * (b.z() - a.z()) + l2 * (c.z() - a.z()));
        }
        std::sort(z.begin(), z.end());
        for (std::size_t k = 0; k + 1 < z.size(); k += 2) inside.emplace_back(z[k], z[k + 1]);
      }
      for (long iz = 0; iz < nz; ++iz) {
        const double zc = (z0 + iz) * voxel;
        for (const auto& r : inside)
          if (zc > r.first && zc < r.second) {
            in[static_cast<std::size_t>((iz * ny + iy) * nx + ix)] = 1;
            break;
          }
      }
    }
  }
  std::vector<Eigen::Vector3f> out;
  for (long iz = 0; iz + 1 < nz; ++iz)
    for (long iy = 0; iy + 1 < ny; ++iy)
      for (long ix = 0; ix + 1 < nx; ++ix) {
        int count = 0;
        for (int k = 0; k < 8; ++k)
          count += in[static_cast<std::size_t>(((iz + (k >> 2)) * ny + iy + ((k >> 1) & 1)) * nx + ix + (k & 1))];
        if (count == 0 || (!filled && count == 8)) continue;
        out.emplace_back(static_cast<float>((x0 + ix + 0.5) * voxel), static_cast<float>((y0 + iy + 0.5) * voxel),
                         static_cast<float>((z0 + iz + 0.5) * voxel));
      }
  return out;
}

// Mean distance between corresponding vertices of the two posed meshes (m).
inline double posture_error(const hullcap::body::BodyShape& shape, const hullcap::body::Pose& a,
                            const hullcap::body::Pose& b) {
  using namespace hullcap::body;
  static BodyMesh mesh;
  build_mesh(shape, mesh);
  Skeleton sa, sb;
  forward_kinematics(shape, a, sa);
  forward_kinematics(shape, b, sb);
  std::vector<Eigen::Vector3d> va(mesh.vertex_count), vb(mesh.vertex_count);
  pose_mesh(mesh, sa, va);
  pose_mesh(mesh, sb, vb);
  double sum = 0;
  for (int i = 0; i < mesh.vertex_count; ++i) sum += (va[i] - vb[i]).norm();
  return sum / mesh.vertex_count;
}

// A walking-like pose (arms swinging, one leg forward), standing on the floor.
inline hullcap::body::Pose walking_pose(double x = 0.2, double y = -0.1, double heading = 0.6) {
  using namespace hullcap::body;
  Pose q = rest_pose(default_body_shape(), x, y);
  q[kPelvisRotation] = heading;
  q[kLumbarFlexion] = 0.08;
  q[kNeckFlexion] = 0.1;
  q[kShoulderLFlexion] = 0.45;
  q[kShoulderLAbduction] = 0.12;
  q[kElbowLFlexion] = 0.6;
  q[kShoulderRFlexion] = -0.35;
  q[kShoulderRAbduction] = 0.15;
  q[kElbowRFlexion] = 0.3;
  q[kHipLFlexion] = -0.25;
  q[kKneeLFlexion] = 0.35;
  q[kHipRFlexion] = 0.35;
  q[kKneeRFlexion] = 0.15;
  q[kAnkleRDorsiflexion] = 0.1;
  q[kRootZ] -= 0.03;
  return q;
}

// Frame i of a short synthetic walk: the walking pose swinging its legs and
// arms while moving forward 4.5 cm a frame.
inline hullcap::body::Pose walk_frame(int i) {
  using namespace hullcap::body;
  Pose q = walking_pose(-0.3 + 0.045 * i, 0.1, 0.3);
  const double phase = 0.35 * i;
  q[kHipLFlexion] = 0.3 * std::sin(phase);
  q[kHipRFlexion] = -0.3 * std::sin(phase);
  q[kKneeLFlexion] = 0.25 + 0.2 * std::cos(phase);
  q[kKneeRFlexion] = 0.25 - 0.2 * std::cos(phase);
  q[kShoulderLFlexion] = -0.3 * std::sin(phase);
  q[kShoulderRFlexion] = 0.3 * std::sin(phase);
  return q;
}

}  // namespace fit_test
