// Retargeting CMU skeletons onto the 32-DOF model (see retarget.hpp).

#include "hullcap/core/retarget.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace hullcap::retarget {
namespace body = hullcap::body;
using Eigen::Matrix3d;
using Eigen::Quaterniond;
using Eigen::Vector3d;

const std::array<const char*, kTrackedJoints> kTrackedJointNames = {
    "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r",
    "shoulder_l", "elbow_l", "wrist_l", "shoulder_r", "elbow_r", "wrist_r"};

namespace {

constexpr double kPi = std::numbers::pi;

// File axes (Y up, +Z forward, +X left) -> model axes (Z up, +X forward, +Y left).
const Matrix3d& file_to_model() {
  static const Matrix3d p = [] {
    Matrix3d m;
    m << 0, 0, 1, 1, 0, 0, 0, 1, 0;
    return m;
  }();
  return p;
}

double wrap(double a) {
  a = std::remainder(a, 2 * kPi);
  if (a <= -kPi) a += 2 * kPi;
  return a;
}

double smoothstep(double x, double lo, double hi) {
  const double t = std::clamp((x - lo) / (hi - lo), 0.0, 1.0);
  return t * t * (3 - 2 * t);
}

Vector3d orthogonal_unit(const Vector3d& v, const Vector3d& axis_unit, const Vector3d& fallback) {
  Vector3d w = v - v.dot(axis_unit) * axis_unit;
  if (w.norm() < 1e-9) {
    w = fallback - fallback.dot(axis_unit) * axis_unit;
    if (w.norm() < 1e-9) w = axis_unit.unitOrthogonal();
  }
  return w.normalized();
}

int child_end_site(const bvh::Clip& clip, int joint) {
  for (std::size_t i = 0; i < clip.joints.size(); ++i)
    if (clip.joints[i].parent == joint && clip.joints[i].end_site) return static_cast<int>(i);
  return -1;
}

// Rest position (all channels zero) of every joint, file units and axes.
std::vector<Vector3d> rest_positions(const bvh::Clip& clip) {
  std::vector<Vector3d> p(clip.joints.size());
  for (std::size_t i = 0; i < clip.joints.size(); ++i) {
    const auto& j = clip.joints[i];
    p[i] = j.parent < 0 ? j.offset : Vector3d(p[static_cast<std::size_t>(j.parent)] + j.offset);
  }
  return p;
}

// One spherical joint R_rel = Ry(F) Rx(G) Rz(H), the DOF values being
// (sF*F, sG*G, sH*H). The segment's long axis (axis_sign * z) is matched
// exactly when the bounds allow (F, G from the direction); H (the roll) from
// the full desired frame. Of the two Euler branches, the one that needs less
// clamping wins.
// Records the unclamped value of a DOF, then clamps it.
struct ClampLog {
  std::array<double, body::kDofs>* lo;
  std::array<double, body::kDofs>* hi;
  std::array<int, body::kDofs>* count;
  double apply(int dof, double v) const {
    (*lo)[dof] = std::min((*lo)[dof], v);
    (*hi)[dof] = std::max((*hi)[dof], v);
    const auto& info = body::kDofTable[dof];
    const double c = std::clamp(v, info.min, info.max);
    if (c != v) ++(*count)[dof];
    return c;
  }
};

void solve_spherical(const Matrix3d& r_rel, double axis_sign, const int dof[3], const double sign[3],
                     body::Pose& q, const ClampLog& log) {
  const Vector3d d = r_rel.col(2) * axis_sign;  // the segment axis in the parent frame
  const double s = axis_sign;
  const double g1 = std::asin(std::clamp(-s * d.y(), -1.0, 1.0));
  const double f1 = std::atan2(s * d.x(), s * d.z());
  const double cand[2][2] = {{f1, g1}, {wrap(f1 + kPi), wrap(kPi - g1)}};
  // Of the two Euler branches, the one whose clamped rotation is closest to
  // the wanted one (the segment's direction first, then its roll) wins.
  double best_cost = 1e300;
  double best[3] = {0, 0, 0};
  for (const auto& c : cand) {
    const Matrix3d r_fg = Eigen::AngleAxisd(c[0], Vector3d::UnitY()).toRotationMatrix() *
                          Eigen::AngleAxisd(c[1], Vector3d::UnitX()).toRotationMatrix();
    const Matrix3d m = r_fg.transpose() * r_rel;
    const double h = std::atan2(m(1, 0), m(0, 0));
    const double v[3] = {sign[0] * c[0], sign[1] * c[1], sign[2] * h};
    double w[3];
    for (int k = 0; k < 3; ++k) {
      const auto& info = body::kDofTable[dof[k]];
      w[k] = std::clamp(v[k], info.min, info.max) * sign[k];  // back to F, G, H
    }
    const Matrix3d r = Eigen::AngleAxisd(w[0], Vector3d::UnitY()).toRotationMatrix() *
                       Eigen::AngleAxisd(w[1], Vector3d::UnitX()).toRotationMatrix() *
                       Eigen::AngleAxisd(w[2], Vector3d::UnitZ()).toRotationMatrix();
    const double direction_error = std::acos(std::clamp(r.col(2).dot(r_rel.col(2)), -1.0, 1.0));
    const double frame_error = (r - r_rel).norm();
    const double cost = direction_error + 0.1 * frame_error;
    if (cost < best_cost - 1e-12) {
      best_cost = cost;
      for (int k = 0; k < 3; ++k) best[k] = v[k];
    }
  }
  for (int k = 0; k < 3; ++k) q[dof[k]] = log.apply(dof[k], best[k]);
}

Matrix3d frame_from_zx(const Vector3d& z, const Vector3d& x_hint) {
  const Vector3d zz = z.normalized();
  const Vector3d xx = orthogonal_unit(x_hint, zz, Vector3d::UnitX());
  Matrix3d r;
  r.col(0) = xx;
  r.col(1) = zz.cross(xx);
  r.col(2) = zz;
  return r;
}

Matrix3d frame_from_yz(const Vector3d& y, const Vector3d& z_hint) {
  const Vector3d yy = y.normalized();
  const Vector3d zz = orthogonal_unit(z_hint, yy, Vector3d::UnitZ());
  Matrix3d r;
  r.col(0) = yy.cross(zz);
  r.col(1) = yy;
  r.col(2) = zz;
  return r;
}

// Source sample at a fractional frame: joint positions (model axes, scaled)
// and joint world rotations (model axes).
struct SourceSample {
  std::vector<Vector3d> p;
  std::vector<Matrix3d> r;
};

struct Sampler {
  const bvh::Clip& clip;
  double scale;
  std::vector<Eigen::Isometry3d> a, b;
  int cached_a = -1, cached_b = -1;
  void sample(double frame, SourceSample& out) {
    const int last = clip.frame_count - 1;
    const int i0 = std::clamp(static_cast<int>(std::floor(frame)), 0, last);
    const int i1 = std::min(i0 + 1, last);
    const double t = std::clamp(frame - i0, 0.0, 1.0);
    if (cached_a != i0) {
      if (cached_b == i0) {
        std::swap(a, b);
        cached_a = i0;
        cached_b = -1;
      } else {
        bvh::bvh_forward_kinematics(clip, i0, a);
        cached_a = i0;
      }
    }
    if (cached_b != i1) {
      bvh::bvh_forward_kinematics(clip, i1, b);
      cached_b = i1;
    }
    const Matrix3d& pm = file_to_model();
    const std::size_t n = clip.joints.size();
    out.p.resize(n);
    out.r.resize(n);
    for (std::size_t j = 0; j < n; ++j) {
      const Vector3d pf = (1 - t) * a[j].translation() + t * b[j].translation();
      out.p[j] = scale * (pm * pf);
      const Quaterniond qa(a[j].linear()), qb(b[j].linear());
      const Matrix3d rf = qa.slerp(t, qb).toRotationMatrix();
      out.r[j] = pm * rf * pm.transpose();
    }
  }
};

// The limb's four DOFs (three at the proximal joint, the elbow or knee
// flexion) that bring the model's middle and distal joints closest to the
// source's, within the bounds: where the bounds cut a limb, the clamped
// Euler solution can be far from the closest pose the model can take (the
// cartwheel's left thigh across the midline: 0.5-0.7 m at the knee, and a
// different clamped pose on every frame, a limb that jumps). A small
// projected Levenberg-Marquardt on numeric derivatives; `anchor` (the
// previous frame's values, else the analytic ones) is weighted lightly, so
// it only decides what the joints leave free (the roll of a straight limb).
struct LimbTarget {
  std::array<int, 4> dof;
  int mid_segment, distal_segment;
  Vector3d mid, distal;
};

// Each limb's four DOFs and the segments whose origins are its middle and
// distal joints: [left, right][arm, leg].
struct LimbChain {
  std::array<int, 4> dof;
  int mid_segment, distal_segment;
};
constexpr LimbChain kLimbChains[2][2] = {
    {{{body::kShoulderLFlexion, body::kShoulderLAbduction, body::kShoulderLRotation, body::kElbowLFlexion},
      body::kForearmL, body::kHandL},
     {{body::kHipLFlexion, body::kHipLAbduction, body::kHipLRotation, body::kKneeLFlexion}, body::kShinL,
      body::kFootL}},
    {{{body::kShoulderRFlexion, body::kShoulderRAbduction, body::kShoulderRRotation, body::kElbowRFlexion},
      body::kForearmR, body::kHandR},
     {{body::kHipRFlexion, body::kHipRAbduction, body::kHipRRotation, body::kKneeRFlexion}, body::kShinR,
      body::kFootR}}};

constexpr double kLimbAnchorWeight = 0.01;  // metres of joint error per radian from the anchor

double limb_residuals(const body::BodyShape& shape, body::Pose& q, const LimbTarget& t, const double anchor[4],
                      body::Skeleton& sk, Eigen::Matrix<double, 10, 1>& r) {
  body::forward_kinematics(shape, q, sk);
  r.segment<3>(0) = sk.world_T_segment[t.mid_segment].translation() - t.mid;
  r.segment<3>(3) = sk.world_T_segment[t.distal_segment].translation() - t.distal;
  for (int k = 0; k < 4; ++k) r[6 + k] = kLimbAnchorWeight * (q[t.dof[k]] - anchor[k]);
  return r.squaredNorm();
}

double refine_limb(const body::BodyShape& shape, body::Pose& q, const LimbTarget& t, const double anchor[4]) {
  body::Skeleton sk;
  Eigen::Matrix<double, 10, 1> r, r_try;
  Eigen::Matrix<double, 10, 4> jac;
  double cost = limb_residuals(shape, q, t, anchor, sk, r);
  double damping = 1e-3;
  for (int iteration = 0; iteration < 60; ++iteration) {
    constexpr double h = 1e-6;
    for (int k = 0; k < 4; ++k) {
      body::Pose qh = q;
      qh[t.dof[k]] += h;
      Eigen::Matrix<double, 10, 1> rh;
      limb_residuals(shape, qh, t, anchor, sk, rh);
      jac.col(k) = (rh - r) / h;
    }
    const Eigen::Matrix4d jtj = jac.transpose() * jac;
    const Eigen::Vector4d g = jac.transpose() * r;
    bool improved = false;
    for (int attempt = 0; attempt < 8 && !improved; ++attempt) {
      Eigen::Matrix4d a = jtj;
      a.diagonal() += damping * (jtj.diagonal().array() + 1e-9).matrix();
      const Eigen::Vector4d step = a.ldlt().solve(-g);
      body::Pose q_try = q;
      for (int k = 0; k < 4; ++k) {
        const auto& info = body::kDofTable[t.dof[k]];
        q_try[t.dof[k]] = std::clamp(q[t.dof[k]] + step[k], info.min, info.max);
      }
      const double c = limb_residuals(shape, q_try, t, anchor, sk, r_try);
      if (c < cost) {
        improved = cost - c > 1e-14;
        q = q_try;
        r = r_try;
        cost = c;
        damping = std::max(1e-6, damping * 0.3);
        if (!improved) return cost;
      } else {
        damping *= 10;
      }
    }
    if (!improved) break;
  }
  return cost;
}

struct SideMaps {
  int shoulder, elbow, wrist, hip, knee, ankle, toe;
};

}  // namespace

Result<SourceMap> map_source(const bvh::Clip& clip, std::string_view source) {
  SourceMap m;
  const std::string src(source);
  auto need = [&](int& out, std::string_view name) -> bool {
    out = clip.find(name);
    return out >= 0;
  };
  if (clip.find("Hips") >= 0) {
    m.convention = Convention::kMotionBuilder;
    m.metres_per_unit = 0.0254 / 0.45;
    const std::pair<int*, const char*> names[] = {
        {&m.root, "Hips"}, {&m.spine, "LowerBack"}, {&m.neck, "Neck"}, {&m.head, "Head"},
        {&m.hip_l, "LeftUpLeg"}, {&m.knee_l, "LeftLeg"}, {&m.ankle_l, "LeftFoot"}, {&m.toe_l, "LeftToeBase"},
        {&m.hip_r, "RightUpLeg"}, {&m.knee_r, "RightLeg"}, {&m.ankle_r, "RightFoot"}, {&m.toe_r, "RightToeBase"},
        {&m.shoulder_l, "LeftArm"}, {&m.elbow_l, "LeftForeArm"}, {&m.wrist_l, "LeftHand"},
        {&m.shoulder_r, "RightArm"}, {&m.elbow_r, "RightForeArm"}, {&m.wrist_r, "RightHand"}};
    for (auto [ptr, name] : names)
      if (!need(*ptr, name))
        return make_error(src, "", std::string("MotionBuilder-style skeleton (root Hips) without joint '") + name + "'");
  } else if (clip.find("hip") >= 0) {
    m.convention = Convention::kDaz;
    m.metres_per_unit = 0.01;
    const std::pair<int*, const char*> names[] = {
        {&m.root, "hip"}, {&m.spine, "abdomen"}, {&m.neck, "neck"}, {&m.head, "head"},
        {&m.hip_l, "lThigh"}, {&m.knee_l, "lShin"}, {&m.ankle_l, "lFoot"},
        {&m.hip_r, "rThigh"}, {&m.knee_r, "rShin"}, {&m.ankle_r, "rFoot"},
        {&m.shoulder_l, "lShldr"}, {&m.elbow_l, "lForeArm"}, {&m.wrist_l, "lHand"},
        {&m.shoulder_r, "rShldr"}, {&m.elbow_r, "rForeArm"}, {&m.wrist_r, "rHand"}};
    for (auto [ptr, name] : names)
      if (!need(*ptr, name))
        return make_error(src, "", std::string("Daz-style skeleton (root hip) without joint '") + name + "'");
    m.toe_l = child_end_site(clip, m.ankle_l);
    m.toe_r = child_end_site(clip, m.ankle_r);
    if (m.toe_l < 0 || m.toe_r < 0) return make_error(src, "", "Daz-style skeleton: lFoot/rFoot without an End Site");
  } else {
    return make_error(src, "", "unknown skeleton: expected a CMU conversion with root 'Hips' (MotionBuilder-friendly) "
                               "or 'hip' (Daz-friendly)");
  }
  return m;
}

bool has_tpose_frame(const bvh::Clip& clip, const SourceMap& m) {
  if (clip.frame_count < 2) return false;
  std::vector<Eigen::Isometry3d> w;
  bvh::bvh_forward_kinematics(clip, 0, w);
  // Both upper arms horizontal (file Y up) and the forearms straight out.
  auto horizontal = [&](int a, int b) {
    const Vector3d d = (w[b].translation() - w[a].translation()).normalized();
    return std::abs(d.y()) < 0.2;
  };
  return horizontal(m.shoulder_l, m.elbow_l) && horizontal(m.shoulder_r, m.elbow_r) &&
         horizontal(m.elbow_l, m.wrist_l) && horizontal(m.elbow_r, m.wrist_r);
}

std::array<Vector3d, kTrackedJoints> model_joints(const body::BodyShape& shape, const body::Pose& pose) {
  body::Skeleton sk;
  body::forward_kinematics(shape, pose, sk);
  auto o = [&](int s) { return Vector3d(sk.world_T_segment[s].translation()); };
  return {o(body::kThighL), o(body::kShinL), o(body::kFootL), o(body::kThighR), o(body::kShinR), o(body::kFootR),
          o(body::kUpperArmL), o(body::kForearmL), o(body::kHandL), o(body::kUpperArmR), o(body::kForearmR),
          o(body::kHandR)};
}

namespace {
double source_leg_units(const bvh::Clip& clip, const SourceMap& m) {
  return 0.5 * (clip.joints[m.knee_l].offset.norm() + clip.joints[m.ankle_l].offset.norm() +
                clip.joints[m.knee_r].offset.norm() + clip.joints[m.ankle_r].offset.norm());
}
}  // namespace

Result<body::BodyShape> shape_from_source(const bvh::Clip& clip, double height_m, std::string_view source) {
  auto map = map_source(clip, source);
  if (!map) return map.error();
  const SourceMap& m = *map;
  body::BodyShape s = body::default_body_shape(height_m);
  const double leg = source_leg_units(clip, m);
  if (!(leg > 0)) return make_error(std::string(source), "", "the source's legs have zero length");
  const double k = (s.segment[body::kThighL].length + s.segment[body::kShinL].length) / leg;
  const std::vector<Vector3d> rest = rest_positions(clip);
  const Matrix3d& pm = file_to_model();
  auto pos = [&](int j) { return Vector3d(k * (pm * rest[static_cast<std::size_t>(j)])); };
  auto len = [&](int j) { return k * clip.joints[static_cast<std::size_t>(j)].offset.norm(); };
  for (int side = 0; side < 2; ++side) {
    const int o = 3 * side;
    const int knee = side ? m.knee_r : m.knee_l, ankle = side ? m.ankle_r : m.ankle_l;
    const int elbow = side ? m.elbow_r : m.elbow_l, wrist = side ? m.wrist_r : m.wrist_l;
    s.segment[body::kThighL + o].length = len(knee);
    s.segment[body::kShinL + o].length = len(ankle);
    s.segment[body::kUpperArmL + o].length = len(elbow);
    s.segment[body::kForearmL + o].length = len(wrist);
  }
  const Vector3d hip_mid = 0.5 * (pos(m.hip_l) + pos(m.hip_r));
  const Vector3d sh_mid = 0.5 * (pos(m.shoulder_l) + pos(m.shoulder_r));
  s.hip_half_width = 0.5 * (pos(m.hip_l) - pos(m.hip_r)).norm();
  s.shoulder_half_width = 0.5 * (pos(m.shoulder_l) - pos(m.shoulder_r)).norm();
  const double torso = sh_mid.z() - hip_mid.z();
  const double pelvis = std::clamp(pos(m.spine).z() - hip_mid.z(), 0.25 * torso, 0.5 * torso);
  s.segment[body::kPelvis].length = pelvis;
  s.segment[body::kTrunk].length = torso - pelvis;
  return s;
}

Result<Retargeted> retarget(const bvh::Clip& clip, const body::BodyShape& shape, const Options& opt,
                            std::string_view source) {
  const std::string src(source);
  auto map = map_source(clip, source);
  if (!map) return map.error();
  const SourceMap& m = *map;
  if (clip.frame_count < 1) return make_error(src, "", "the clip has no frames");
  if (!(opt.fps > 0 && opt.fps <= 1000)) return make_error(src, "", "output rate must be in (0, 1000] fps");
  if (!(opt.start_s >= 0)) return make_error(src, "", "start time must be >= 0 s");

  Retargeted out;
  out.fps = opt.fps;
  out.metres_per_unit = m.metres_per_unit;
  out.skipped_tpose = opt.skip_first_frame < 0 ? has_tpose_frame(clip, m) : opt.skip_first_frame == 1;
  const int first = out.skipped_tpose ? 1 : 0;
  const double duration = (clip.frame_count - 1 - first) * clip.frame_time;  // of the real frames
  if (opt.start_s > duration + 1e-9) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "start %.3f s is beyond the clip's end (%.3f s of motion)", opt.start_s, duration);
    return make_error(src, "", buf);
  }
  const int available = static_cast<int>(std::floor((duration - opt.start_s) * opt.fps + 1e-6)) + 1;
  const int frames = opt.frames < 0 ? available : opt.frames;
  if (frames < 1) return make_error(src, "", "no frames requested");
  if (frames > available) {
    char buf[200];
    std::snprintf(buf, sizeof buf,
                  "window of %d frames at %.3g fps from %.3f s ends at %.3f s, beyond the clip's %.3f s of motion "
                  "(at most %d frames)",
                  frames, opt.fps, opt.start_s, opt.start_s + (frames - 1) / opt.fps, duration, available);
    return make_error(src, "", buf);
  }
  out.first_frame_s = first * clip.frame_time + opt.start_s;

  const double model_leg = shape.segment[body::kThighL].length + shape.segment[body::kShinL].length;
  const double leg = source_leg_units(clip, m);
  if (!(leg > 0)) return make_error(src, "", "the source's legs have zero length");
  out.scale = model_leg / leg;
  out.source_height_m = shape.height * m.metres_per_unit / out.scale;

  // Rest geometry of the source (file units, model axes): roll references
  // and the neutral pitch of the feet.
  const std::vector<Vector3d> rest = rest_positions(clip);
  const Matrix3d& pm = file_to_model();
  auto rest_dir = [&](int from, int to) {
    return Vector3d((pm * (rest[static_cast<std::size_t>(to)] - rest[static_cast<std::size_t>(from)])).normalized());
  };
  const SideMaps sides[2] = {{m.shoulder_l, m.elbow_l, m.wrist_l, m.hip_l, m.knee_l, m.ankle_l, m.toe_l},
                             {m.shoulder_r, m.elbow_r, m.wrist_r, m.hip_r, m.knee_r, m.ankle_r, m.toe_r}};
  double rest_pitch[2];
  Vector3d arm_x_rest[2], leg_x_rest[2];
  for (int side = 0; side < 2; ++side) {
    const SideMaps& s = sides[side];
    rest_pitch[side] = std::asin(std::clamp(rest_dir(s.ankle, s.toe).dot(rest_dir(s.knee, s.ankle)), -1.0, 1.0));
    // The model's forward axis, orthogonal to the rest bone: the roll reference.
    arm_x_rest[side] = orthogonal_unit(Vector3d::UnitX(), rest_dir(s.shoulder, s.elbow), Vector3d::UnitZ());
    leg_x_rest[side] = orthogonal_unit(Vector3d::UnitX(), rest_dir(s.hip, s.knee), Vector3d::UnitZ());
  }

  out.unclamped_min.fill(1e300);
  out.unclamped_max.fill(-1e300);
  const ClampLog log{&out.unclamped_min, &out.unclamped_max, &out.clamped_frames};
  Sampler sampler{clip, out.scale, {}, {}};
  SourceSample ss;
  out.poses.reserve(static_cast<std::size_t>(frames));
  out.source_joints.reserve(static_cast<std::size_t>(frames));
  body::Skeleton sk;
  for (int k = 0; k < frames; ++k) {
    const double t = opt.start_s + k / opt.fps;
    sampler.sample(first + t / clip.frame_time, ss);
    auto P = [&](int j) -> const Vector3d& { return ss.p[static_cast<std::size_t>(j)]; };
    auto R = [&](int j) -> const Matrix3d& { return ss.r[static_cast<std::size_t>(j)]; };

    body::Pose q = body::Pose::Zero();
    const std::array<int, body::kDofs> clamps_before = out.clamped_frames;
    // Root: the midpoint of the source's hip joints; pelvis frame: y along the
    // hips, z the source root's up axis.
    const Vector3d root = 0.5 * (P(m.hip_l) + P(m.hip_r));
    q.head<3>() = root;
    {
      const Matrix3d r = frame_from_yz(P(m.hip_l) - P(m.hip_r), R(m.root) * Vector3d::UnitZ());
      q[body::kPelvisTilt] = std::asin(std::clamp(-r(2, 0), -1.0, 1.0));
      q[body::kPelvisRotation] = std::atan2(r(1, 0), r(0, 0));
      q[body::kPelvisObliquity] = std::atan2(r(2, 1), r(2, 2));
    }
    body::forward_kinematics(shape, q, sk);
    // Trunk: aimed from the model's lumbar joint at the source's shoulder
    // midpoint, y along the source's shoulders.
    {
      const Vector3d mid = 0.5 * (P(m.shoulder_l) + P(m.shoulder_r));
      const Vector3d origin = sk.world_T_segment[body::kTrunk].translation();
      Matrix3d r;
      const Vector3d z = (mid - origin).normalized();
      const Vector3d y = orthogonal_unit(P(m.shoulder_l) - P(m.shoulder_r), z, Vector3d::UnitY());
      r.col(0) = y.cross(z);
      r.col(1) = y;
      r.col(2) = z;
      const Matrix3d rel = sk.world_T_segment[body::kPelvis].linear().transpose() * r;
      const int dof[3] = {body::kLumbarFlexion, body::kLumbarLateralBending, body::kLumbarRotation};
      const double sign[3] = {1, -1, 1};
      solve_spherical(rel, 1.0, dof, sign, q, log);
    }
    body::forward_kinematics(shape, q, sk);
    // Head: the source head joint's orientation (its rest frame is upright).
    {
      const Matrix3d rel = sk.world_T_segment[body::kTrunk].linear().transpose() * R(m.head);
      const int dof[3] = {body::kNeckFlexion, body::kNeckLateralBending, body::kNeckRotation};
      const double sign[3] = {1, -1, 1};
      solve_spherical(rel, 1.0, dof, sign, q, log);
    }
    // Limbs: proximal segment aimed at the source's middle joint; roll from
    // the bend plane (distal segment) or, nearly straight, the source's roll.
    for (int side = 0; side < 2; ++side) {
      const SideMaps& s = sides[side];
      const bool right = side == 1;
      for (int limb = 0; limb < 2; ++limb) {
        const bool arm = limb == 0;
        const int seg = arm ? (right ? body::kUpperArmR : body::kUpperArmL) : (right ? body::kThighR : body::kThighL);
        const int parent = body::kParent[seg];
        const int j_prox = arm ? s.shoulder : s.hip, j_mid = arm ? s.elbow : s.knee, j_dist = arm ? s.wrist : s.ankle;
        const Vector3d origin = sk.world_T_segment[seg].translation();
        const Vector3d d1 = (P(j_mid) - origin).normalized();
        const Vector3d mid = origin + shape.segment[seg].length * d1;
        const Vector3d d2 = P(j_dist) - mid;
        const Vector3d w = d2 - d2.dot(d1) * d1;
        const double bend = d2.norm() > 1e-9 ? w.norm() / d2.norm() : 0.0;
        // Elbows bend towards the segment's +x, knees towards -x.
        const Vector3d x_bend = bend > 1e-9 ? Vector3d((arm ? 1.0 : -1.0) * w / w.norm()) : Vector3d::UnitX();
        const Vector3d x_roll = R(j_prox) * (arm ? arm_x_rest[side] : leg_x_rest[side]);
        const double wgt = smoothstep(bend, std::sin(8 * body::kDeg), std::sin(25 * body::kDeg));
        const Vector3d x_hint = wgt * x_bend + (1 - wgt) * orthogonal_unit(x_roll, d1, x_bend);
        const Matrix3d r = frame_from_zx(-d1, x_hint);
        const Matrix3d rel = sk.world_T_segment[parent].linear().transpose() * r;
        int dof[3];
        if (arm) {
          dof[0] = right ? body::kShoulderRFlexion : body::kShoulderLFlexion;
          dof[1] = right ? body::kShoulderRAbduction : body::kShoulderLAbduction;
          dof[2] = right ? body::kShoulderRRotation : body::kShoulderLRotation;
        } else {
          dof[0] = right ? body::kHipRFlexion : body::kHipLFlexion;
          dof[1] = right ? body::kHipRAbduction : body::kHipLAbduction;
          dof[2] = right ? body::kHipRRotation : body::kHipLRotation;
        }
        const double sign[3] = {-1, right ? -1.0 : 1.0, right ? 1.0 : -1.0};
        solve_spherical(rel, -1.0, dof, sign, q, log);
      }
    }
    body::forward_kinematics(shape, q, sk);
    // Elbows and knees: the one flexion angle that points the distal segment
    // closest to the source's distal joint.
    for (int side = 0; side < 2; ++side) {
      const SideMaps& s = sides[side];
      const bool right = side == 1;
      {
        const int seg = right ? body::kUpperArmR : body::kUpperArmL;
        const Vector3d d = sk.world_T_segment[seg].linear().transpose() *
                           (P(s.wrist) - sk.world_T_segment[right ? body::kForearmR : body::kForearmL].translation());
        const int dof = right ? body::kElbowRFlexion : body::kElbowLFlexion;
        q[dof] = log.apply(dof, std::atan2(d.x(), -d.z()));
      }
      {
        const int seg = right ? body::kThighR : body::kThighL;
        const Vector3d d = sk.world_T_segment[seg].linear().transpose() *
                           (P(s.ankle) - sk.world_T_segment[right ? body::kShinR : body::kShinL].translation());
        const int dof = right ? body::kKneeRFlexion : body::kKneeLFlexion;
        q[dof] = log.apply(dof, std::atan2(-d.x(), -d.z()));
      }
    }
    // Limbs the bounds cut: the closest in-bounds limb (refine_limb), from
    // the clamped solution and from the previous frame's limb, the better.
    for (int side = 0; side < 2; ++side) {
      const SideMaps& s = sides[side];
      for (int limb = 0; limb < 2; ++limb) {
        const bool arm = limb == 0;
        const LimbChain& chain = kLimbChains[side][limb];
        LimbTarget t;
        t.dof = chain.dof;
        t.mid_segment = chain.mid_segment;
        t.distal_segment = chain.distal_segment;
        t.mid = P(arm ? s.elbow : s.knee);
        t.distal = P(arm ? s.wrist : s.ankle);
        bool cut = false;
        for (int d : t.dof) cut = cut || out.clamped_frames[std::size_t(d)] != clamps_before[std::size_t(d)];
        if (!cut) continue;
        double anchor[4];
        for (int i = 0; i < 4; ++i) anchor[i] = k > 0 ? out.poses.back()[t.dof[i]] : q[t.dof[i]];
        body::Pose best = q;
        double best_cost = refine_limb(shape, best, t, anchor);
        if (k > 0) {
          body::Pose from_previous = q;
          for (int i = 0; i < 4; ++i) from_previous[t.dof[i]] = anchor[i];
          if (const double c = refine_limb(shape, from_previous, t, anchor); c < best_cost) {
            best_cost = c;
            best = from_previous;
          }
        }
        for (int i = 0; i < 4; ++i) q[t.dof[i]] = best[t.dof[i]];
      }
    }
    body::forward_kinematics(shape, q, sk);
    // Ankles: dorsiflexion and abduction of the source's foot direction in
    // the model's shin frame, relative to the source's neutral foot pitch.
    for (int side = 0; side < 2; ++side) {
      const SideMaps& s = sides[side];
      const bool right = side == 1;
      const int shin = right ? body::kShinR : body::kShinL;
      const Vector3d f = (sk.world_T_segment[shin].linear().transpose() * (P(s.toe) - P(s.ankle))).normalized();
      const int dd = right ? body::kAnkleRDorsiflexion : body::kAnkleLDorsiflexion;
      const int da = right ? body::kAnkleRAbduction : body::kAnkleLAbduction;
      const double abd = std::atan2(f.y(), f.x());
      q[dd] = log.apply(dd, std::asin(std::clamp(f.z(), -1.0, 1.0)) + rest_pitch[side]);
      q[da] = log.apply(da, right ? -abd : abd);
    }
    const Vector3d root_unplaced = q.head<3>();  // the root is bounded only after placement
    body::clamp_to_bounds(q);
    q.head<3>() = root_unplaced;
    out.poses.push_back(q);
    std::array<Vector3d, kTrackedJoints> sj = {P(m.hip_l), P(m.knee_l), P(m.ankle_l), P(m.hip_r), P(m.knee_r),
                                               P(m.ankle_r), P(m.shoulder_l), P(m.elbow_l), P(m.wrist_l),
                                               P(m.shoulder_r), P(m.elbow_r), P(m.wrist_r)};
    out.source_joints.push_back(sj);
  }

  // Placement: ground path centred, lowest sole point on the floor.
  double xmin = 1e300, xmax = -1e300, ymin = 1e300, ymax = -1e300, zmin = 1e300;
  for (const body::Pose& q : out.poses) {
    xmin = std::min(xmin, q[body::kRootX]);
    xmax = std::max(xmax, q[body::kRootX]);
    ymin = std::min(ymin, q[body::kRootY]);
    ymax = std::max(ymax, q[body::kRootY]);
    body::forward_kinematics(shape, q, sk);
    for (int foot : {body::kFootL, body::kFootR}) {
      const auto& w = sk.world_T_segment[foot];
      const double len = shape.segment[foot].length;
      zmin = std::min(zmin, sk.distal_end[foot].z());
      zmin = std::min(zmin, (w * Vector3d(-body::kHeelFraction * len, 0, -shape.ankle_height)).z());
    }
  }
  const Vector3d shift(opt.centre ? opt.centre_x - 0.5 * (xmin + xmax) : 0.0,
                       opt.centre ? opt.centre_y - 0.5 * (ymin + ymax) : 0.0, -zmin);
  double sum_all = 0;
  long n_all = 0;
  for (std::size_t f = 0; f < out.poses.size(); ++f) {
    out.poses[f].head<3>() += shift;
    body::clamp_to_bounds(out.poses[f]);
    for (auto& p : out.source_joints[f]) p += shift;
    const auto mj = model_joints(shape, out.poses[f]);
    for (int j = 0; j < kTrackedJoints; ++j) {
      const double e = 1000.0 * (mj[j] - out.source_joints[f][j]).norm();
      out.mean_mm[j] += e;
      out.max_mm[j] = std::max(out.max_mm[j], e);
      out.overall_max_mm = std::max(out.overall_max_mm, e);
      sum_all += e;
      ++n_all;
    }
  }
  for (double& v : out.mean_mm) v /= static_cast<double>(out.poses.size());
  out.overall_mean_mm = n_all ? sum_all / n_all : 0.0;
  return out;
}

}  // namespace hullcap::retarget
