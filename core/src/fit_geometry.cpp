// Distances used by the fit: point to ellipsoid (OBE stage), point to
// triangle and the per-segment mesh distance tables (mesh stage), and the
// kinematic twists of the 32 DOF.

#include <algorithm>
#include <cmath>

#include "fit_workspace.hpp"

namespace hullcap::fit {

using Eigen::Vector3d;

double ellipsoid_distance(const Vector3d& p, const Vector3d& a, Vector3d* grad) {
  // r = |p / a|; q = p / a^2 = grad(r^2)/2; |grad r| = |q| / r.
  const Vector3d inv_a = a.cwiseInverse();
  const Vector3d u = p.cwiseProduct(inv_a);
  const double r = u.norm();
  const Vector3d q = u.cwiseProduct(inv_a);
  const double qn = q.norm();
  if (r < 1e-9 || qn < 1e-12) {
    if (grad) grad->setZero();
    return -a.minCoeff();
  }
  // d = (r - 1) r / |q|
  const double d = (r - 1.0) * r / qn;
  if (grad) {
    // dd/dp = (2r - 1)/(r |q|) q - (r^2 - r)/|q|^3 (q / a^2)
    const Vector3d q_over_a2 = q.cwiseProduct(inv_a).cwiseProduct(inv_a);
    *grad = ((2.0 * r - 1.0) / (r * qn)) * q - ((r * r - r) / (qn * qn * qn)) * q_over_a2;
  }
  return d;
}

double point_triangle_distance_sq(const Vector3d& p, const Vector3d& a, const Vector3d& b, const Vector3d& c) {
  // Ericson, Real-Time Collision Detection, 5.1.5 (closest point on triangle).
  const Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return ap.squaredNorm();
  const Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return bp.squaredNorm();
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    const double v = d1 / (d1 - d3);
    return (ap - v * ab).squaredNorm();
  }
  const Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return cp.squaredNorm();
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    const double w = d2 / (d2 - d6);
    return (ap - w * ac).squaredNorm();
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    const double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return (bp - w * (c - b)).squaredNorm();
  }
  const double denom = 1.0 / (va + vb + vc);
  const double v = vb * denom, w = vc * denom;
  return (ap - ab * v - ac * w).squaredNorm();
}

void build_distance_table(const body::BodyMesh& mesh, int segment, double cell, double margin, DistanceTable& out) {
  // The segment's triangles in its own frame.
  std::vector<std::array<Vector3d, 3>> tris;
  Vector3d lo = Vector3d::Constant(1e300), hi = Vector3d::Constant(-1e300);
  for (int t = 0; t < mesh.triangle_count; ++t) {
    if (mesh.triangle_segment[t] != segment) continue;
    std::array<Vector3d, 3> tri;
    for (int k = 0; k < 3; ++k) {
      tri[k] = mesh.vertex_local[mesh.triangles[t][k]];
      lo = lo.cwiseMin(tri[k]);
      hi = hi.cwiseMax(tri[k]);
    }
    tris.push_back(tri);
  }
  out = DistanceTable{};
  out.cell = cell;
  if (tris.empty()) return;
  lo.array() -= margin;
  hi.array() += margin;
  out.origin = lo;
  out.nx = static_cast<int>(std::ceil((hi.x() - lo.x()) / cell)) + 1;
  out.ny = static_cast<int>(std::ceil((hi.y() - lo.y()) / cell)) + 1;
  out.nz = static_cast<int>(std::ceil((hi.z() - lo.z()) / cell)) + 1;
  out.value.assign(static_cast<std::size_t>(out.nx) * out.ny * out.nz, 0.0f);
  std::vector<double> crossings;
  for (int iy = 0; iy < out.ny; ++iy) {
    for (int ix = 0; ix < out.nx; ++ix) {
      // Inside/outside: parity of a vertical ray's crossings (nudged off the
      // grid lines so it never runs through a pole or an edge exactly).
      const double x = lo.x() + ix * cell + 1.234567e-7, y = lo.y() + iy * cell + 2.345678e-7;
      crossings.clear();
      for (const auto& tri : tris) {
        const Vector3d& a = tri[0];
        const Vector3d& b = tri[1];
        const Vector3d& c = tri[2];
        const double det = (b.x() - a.x()) * (c.y() - a.y()) - (c.x() - a.x()) * (b.y() - a.y());
        if (std::abs(det) < 1e-18) continue;
        const double l1 = ((x - a.x()) * (c.y() - a.y()) - (c.x() - a.x()) * (y - a.y())) / det;
        const double l2 = ((b.x() - a.x()) * (y - a.y()) - (x - a.x()) * (b.y() - a.y())) / det;
        if (l1 < 0 || l2 < 0 || l1 + l2 > 1) continue;
        crossings.push_back(a.z() + l1 * (b.z() - a.z()) + l2 * (c.z() - a.z()));
      }
      std::sort(crossings.begin(), crossings.end());
      for (int iz = 0; iz < out.nz; ++iz) {
        const Vector3d p(lo.x() + ix * cell, lo.y() + iy * cell, lo.z() + iz * cell);
        double best = 1e300;
        for (const auto& tri : tris) best = std::min(best, point_triangle_distance_sq(p, tri[0], tri[1], tri[2]));
        int below = 0;
        for (double zc : crossings) below += zc < p.z() ? 1 : 0;
        const bool inside = (below % 2) == 1 && (crossings.size() % 2) == 0;
        const double d = std::sqrt(best);
        out.value[ix + static_cast<std::size_t>(out.nx) * (iy + static_cast<std::size_t>(out.ny) * iz)] =
            static_cast<float>(inside ? -d : d);
      }
    }
  }
}

// ------------------------------------------------------------------ twists
namespace {

struct JointFactor {
  int dof;
  int axis;  // 0 x, 1 y, 2 z
  double sign;
};
struct JointFactors {
  int count = 0;
  JointFactor f[3];
};

// The rotation orders of body_model.hpp: R = R_a(s_a q_a) R_b(s_b q_b) ...
JointFactors joint_factors(int seg) {
  using namespace body;
  switch (seg) {
    case kPelvis: return {3, {{kPelvisRotation, 2, 1}, {kPelvisTilt, 1, 1}, {kPelvisObliquity, 0, 1}}};
    case kTrunk: return {3, {{kLumbarFlexion, 1, 1}, {kLumbarLateralBending, 0, -1}, {kLumbarRotation, 2, 1}}};
    case kHead: return {3, {{kNeckFlexion, 1, 1}, {kNeckLateralBending, 0, -1}, {kNeckRotation, 2, 1}}};
    case kUpperArmL:
      return {3, {{kShoulderLFlexion, 1, -1}, {kShoulderLAbduction, 0, 1}, {kShoulderLRotation, 2, -1}}};
    case kUpperArmR:
      return {3, {{kShoulderRFlexion, 1, -1}, {kShoulderRAbduction, 0, -1}, {kShoulderRRotation, 2, 1}}};
    case kForearmL: return {1, {{kElbowLFlexion, 1, -1}, {}, {}}};
    case kForearmR: return {1, {{kElbowRFlexion, 1, -1}, {}, {}}};
    case kThighL: return {3, {{kHipLFlexion, 1, -1}, {kHipLAbduction, 0, 1}, {kHipLRotation, 2, -1}}};
    case kThighR: return {3, {{kHipRFlexion, 1, -1}, {kHipRAbduction, 0, -1}, {kHipRRotation, 2, 1}}};
    case kShinL: return {1, {{kKneeLFlexion, 1, 1}, {}, {}}};
    case kShinR: return {1, {{kKneeRFlexion, 1, 1}, {}, {}}};
    case kFootL: return {2, {{kAnkleLAbduction, 2, 1}, {kAnkleLDorsiflexion, 1, -1}, {}}};
    case kFootR: return {2, {{kAnkleRAbduction, 2, -1}, {kAnkleRDorsiflexion, 1, -1}, {}}};
    default: return {};
  }
}

Eigen::Matrix3d axis_rotation(int axis, double angle) {
  return Eigen::AngleAxisd(angle, Vector3d::Unit(axis)).toRotationMatrix();
}

}  // namespace

void analytic_twists(const body::BodyShape& /*shape*/, const body::Pose& pose, const body::Skeleton& sk,
                     std::array<Vector3d, body::kDofs>& v, std::array<Vector3d, body::kDofs>& w) {
  for (int k = 0; k < 3; ++k) {
    v[k] = Vector3d::Unit(k);
    w[k].setZero();
  }
  for (int seg = 0; seg < body::kSegments; ++seg) {
    const JointFactors jf = joint_factors(seg);
    Eigen::Matrix3d r = Eigen::Matrix3d::Identity();
    if (seg != body::kPelvis) r = sk.world_T_segment[body::kParent[seg]].linear();
    const Vector3d o = sk.world_T_segment[seg].translation();
    for (int i = 0; i < jf.count; ++i) {
      const JointFactor& f = jf.f[i];
      const Vector3d omega = f.sign * (r.col(f.axis));
      w[f.dof] = omega;
      v[f.dof] = o.cross(omega);
      r = r * axis_rotation(f.axis, f.sign * pose[f.dof]);
    }
  }
}

void numeric_twists(const body::BodyShape& shape, const body::Pose& pose, std::array<Vector3d, body::kDofs>& v,
                    std::array<Vector3d, body::kDofs>& w) {
  const double h = 1e-5;
  body::Skeleton base, plus, minus;
  body::forward_kinematics(shape, pose, base);
  for (int k = 0; k < body::kDofs; ++k) {
    body::Pose qp = pose, qm = pose;
    qp[k] += h;
    qm[k] -= h;
    body::forward_kinematics(shape, qp, plus);
    body::forward_kinematics(shape, qm, minus);
    const int seg = body::kDofTable[k].segment;
    // dR/dq R^T = [w]x; the origin moves with v + w x o.
    const Eigen::Matrix3d dr = (plus.world_T_segment[seg].linear() - minus.world_T_segment[seg].linear()) / (2 * h);
    const Eigen::Matrix3d s = dr * base.world_T_segment[seg].linear().transpose();
    w[k] = 0.5 * Vector3d(s(2, 1) - s(1, 2), s(0, 2) - s(2, 0), s(1, 0) - s(0, 1));
    const Vector3d o = base.world_T_segment[seg].translation();
    const Vector3d o_dot = (plus.world_T_segment[seg].translation() - minus.world_T_segment[seg].translation()) / (2 * h);
    v[k] = o_dot - w[k].cross(o);
  }
}

}  // namespace hullcap::fit
