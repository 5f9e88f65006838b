// Retargeting the shared CMU clips onto the 32-DOF model: conventions, the
// T-pose frame, 25 fps, placement, bounds, and the loss of the projection
// (the retargeted pose through FK vs. the source's scaled joint centres).

#include <catch2/catch.hpp>

#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>

#include "hullcap/core/bvh.hpp"
#include "hullcap/core/retarget.hpp"
#include "hullcap/core/sequence.hpp"

using namespace hullcap;
namespace body = hullcap::body;

namespace {

std::string read_text(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

bvh::Clip load_clip(const std::string& name) {
  auto clip = bvh::parse_bvh(read_text(std::string(HULLCAP_SHARED_DIR) + "/data/mocap/" + name), name);
  REQUIRE(clip.ok());
  return std::move(clip).value();
}

SequenceSet load_sequences() {
  const std::string path = std::string(HULLCAP_SHARED_DIR) + "/benchmark/paper_sequences.json";
  auto set = parse_sequence_set(read_text(path), path);
  REQUIRE(set.ok());
  return std::move(set).value();
}

}  // namespace

TEST_CASE("recognizes both CMU conventions and the artificial T-pose frame") {
  const auto walk = load_clip("cmu_02_01_walk.bvh");
  const auto veer = load_clip("cmu_16_11_walk_veer_left.bvh");
  const auto cart = load_clip("cmu_88_09_stretch_cartwheel.bvh");
  auto mw = retarget::map_source(walk, "walk");
  auto mv = retarget::map_source(veer, "veer");
  auto mc = retarget::map_source(cart, "cart");
  REQUIRE(mw.ok());
  REQUIRE(mv.ok());
  REQUIRE(mc.ok());
  CHECK(mw->convention == retarget::Convention::kMotionBuilder);
  CHECK(mw->metres_per_unit == Approx(0.056444));
  CHECK(mc->convention == retarget::Convention::kDaz);
  CHECK(mc->metres_per_unit == Approx(0.01));
  CHECK(retarget::has_tpose_frame(walk, *mw));
  CHECK(retarget::has_tpose_frame(cart, *mc));
  CHECK_FALSE(retarget::has_tpose_frame(veer, *mv));  // 16_11 has none
  // An unknown skeleton is an error, not a guess.
  auto other = bvh::parse_bvh(
      "HIERARCHY\nROOT pelvis\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\nMOTION\nFrames: 1\n"
      "Frame Time: 0.1\n0 0 0\n",
      "other.bvh");
  REQUIRE(other.ok());
  auto m = retarget::map_source(*other, "other.bvh");
  REQUIRE_FALSE(m.ok());
  CHECK(m.error().reason.find("unknown skeleton") != std::string::npos);
}

TEST_CASE("units and height: the CMU performers come out at a plausible height") {
  const body::BodyShape shape = body::default_body_shape(1.80);
  for (const char* file : {"cmu_02_01_walk.bvh", "cmu_88_09_stretch_cartwheel.bvh"}) {
    const auto clip = load_clip(file);
    auto rt = retarget::retarget(clip, shape, {.start_s = 0, .frames = 5}, file);
    REQUIRE(rt.ok());
    INFO(file << " source height " << rt->source_height_m << " m, scale " << rt->scale);
    CHECK(rt->source_height_m > 1.5);
    CHECK(rt->source_height_m < 1.9);
    CHECK(rt->skipped_tpose);
  }
}

TEST_CASE("benchmark windows: 25 fps, frame counts, placement, bounds") {
  const SequenceSet set = load_sequences();
  const body::BodyShape shape = body::default_body_shape(1.80);
  for (const SequenceDef& def : set.sequences) {
    INFO(def.name);
    const auto clip = load_clip(def.clip);
    retarget::Options opt;
    opt.start_s = def.start_s;
    opt.frames = def.frames;
    opt.fps = def.fps;
    auto rt = retarget::retarget(clip, shape, opt, def.clip);
    REQUIRE(rt.ok());
    REQUIRE(static_cast<int>(rt->poses.size()) == def.frames);
    CHECK(rt->fps == 25);
    double xmin = 1e9, xmax = -1e9, ymin = 1e9, ymax = -1e9, zmin = 1e9;
    for (const body::Pose& q : rt->poses) {
      for (int i = 0; i < body::kDofs; ++i) {
        CHECK(q[i] >= body::kDofTable[i].min - 1e-9);
        CHECK(q[i] <= body::kDofTable[i].max + 1e-9);
      }
      xmin = std::min(xmin, q[0]);
      xmax = std::max(xmax, q[0]);
      ymin = std::min(ymin, q[1]);
      ymax = std::max(ymax, q[1]);
      body::Skeleton sk;
      body::forward_kinematics(shape, q, sk);
      zmin = std::min({zmin, sk.distal_end[body::kFootL].z(), sk.distal_end[body::kFootR].z()});
    }
    // Ground path centred on the active area's centre (the origin).
    CHECK(0.5 * (xmin + xmax) == Approx(0).margin(1e-9));
    CHECK(0.5 * (ymin + ymax) == Approx(0).margin(1e-9));
    // Feet on the floor: the lowest sole point of the window is at z = 0.
    CHECK(zmin >= -1e-9);
    CHECK(zmin < 0.05);
    if (def.name == "linear_walk") {
      // Two steps of about 0.7 m at the CMU performer's scale, heading the clip's own.
      const double travel = std::hypot(xmax - xmin, ymax - ymin);
      CHECK(travel > 1.0);
      CHECK(travel < 2.5);
    }
  }
}

TEST_CASE("retargeted poses through FK keep the source's joint centres (measured loss)") {
  // On a body with the source's bone lengths, the loss is what the model's
  // constraints cost: a rigid trunk with fixed shoulders, 1-DOF elbows and
  // knees, no ankle roll, the DOF bounds. Tolerances (this machine,
  // 2026-12-12, docs/body-model.md has the per-joint table): mean <= 15 mm on
  // every benchmark window; max <= 60 mm except the cartwheel, whose crouch
  // has frames outside any anatomical range (left thigh across the midline).
  const SequenceSet set = load_sequences();
  std::printf("\nretarget loss (source bone lengths; default 1.80 m body) in mm, mean / max over frames and joints\n");
  for (const SequenceDef& def : set.sequences) {
    INFO(def.name);
    const auto clip = load_clip(def.clip);
    auto fitted = retarget::shape_from_source(clip, 1.80, def.clip);
    REQUIRE(fitted.ok());
    retarget::Options opt;
    opt.start_s = def.start_s;
    opt.frames = def.frames;
    auto rt = retarget::retarget(clip, *fitted, opt, def.clip);
    REQUIRE(rt.ok());
    auto rd = retarget::retarget(clip, body::default_body_shape(1.80), opt, def.clip);
    REQUIRE(rd.ok());
    std::printf("  %-14s %6.1f / %6.1f    %6.1f / %6.1f\n", def.name.c_str(), rt->overall_mean_mm, rt->overall_max_mm,
                rd->overall_mean_mm, rd->overall_max_mm);
    // Recompute independently from the poses: FK joint centres vs the source.
    double sum = 0, worst = 0;
    long n = 0;
    for (std::size_t f = 0; f < rt->poses.size(); ++f) {
      const auto mj = retarget::model_joints(*fitted, rt->poses[f]);
      for (int j = 0; j < retarget::kTrackedJoints; ++j) {
        const double e = 1000 * (mj[j] - rt->source_joints[f][j]).norm();
        sum += e;
        worst = std::max(worst, e);
        ++n;
      }
    }
    CHECK(sum / n == Approx(rt->overall_mean_mm).epsilon(1e-9));
    CHECK(sum / n <= 15.0);
    if (def.name != "cartwheel") CHECK(worst <= 60.0);
    // Hips and knees are matched almost exactly (aimed segments, same lengths).
    if (def.name != "cartwheel") {
      CHECK(rt->mean_mm[retarget::kJKneeL] < 10.0);
      CHECK(rt->mean_mm[retarget::kJKneeR] < 10.0);
    }
  }
}

TEST_CASE("a window beyond the clip is an error naming the clip") {
  const auto clip = load_clip("cmu_02_03_run_jog.bvh");
  auto rt = retarget::retarget(clip, body::default_body_shape(), {.start_s = 1.0, .frames = 42}, "run.bvh");
  REQUIRE_FALSE(rt.ok());
  CHECK(rt.error().source == "run.bvh");
  CHECK(rt.error().reason.find("beyond the clip") != std::string::npos);
  auto late = retarget::retarget(clip, body::default_body_shape(), {.start_s = 5.0, .frames = 1}, "run.bvh");
  REQUIRE_FALSE(late.ok());
  // The whole clip when frames = -1: 1.433 s of real frames at 25 fps.
  auto all = retarget::retarget(clip, body::default_body_shape(), {.start_s = 0, .frames = -1}, "run.bvh");
  REQUIRE(all.ok());
  CHECK(all->poses.size() == 36);
}

TEST_CASE("where the bounds cut a limb, the retargeted limb is the closest one the model can take") {
  // The cartwheel's crouch (3.3-3.5 s) swings the source's left thigh
  // across the midline and up, outside the hip's bounds. The clamped Euler
  // solution put the model's left knee 0.54-0.68 m from the source's, and a
  // different clamped pose on each frame (a leg that jumped); the refined
  // limb is 0.23-0.35 m off (2026-12-13, docs/body-model.md).
  const auto clip = load_clip("cmu_88_09_stretch_cartwheel.bvh");
  const body::BodyShape shape = body::default_body_shape(1.80);
  retarget::Options opt;
  opt.start_s = 3.2;
  opt.frames = 12;
  auto rt = retarget::retarget(clip, shape, opt, "cartwheel");
  REQUIRE(rt.ok());
  CHECK(rt->max_mm[retarget::kJKneeL] < 400.0);
  CHECK(rt->max_mm[retarget::kJKneeL] > 100.0);  // the window still holds the cut frames
  const std::array<int, 4> leg = {body::kHipLFlexion, body::kHipLAbduction, body::kHipLRotation, body::kKneeLFlexion};
  const auto leg_error = [&](const body::Pose& q, std::size_t f) {
    const auto mj = retarget::model_joints(shape, q);
    return (mj[retarget::kJKneeL] - rt->source_joints[f][retarget::kJKneeL]).squaredNorm() +
           (mj[retarget::kJAnkleL] - rt->source_joints[f][retarget::kJAnkleL]).squaredNorm();
  };
  int cut_frames = 0;
  unsigned seed = 12345;
  const auto uniform = [&seed]() {
    seed = seed * 1664525u + 1013904223u;
    return (seed >> 8) / double(1u << 24) * 2.0 - 1.0;
  };
  for (std::size_t f = 0; f < rt->poses.size(); ++f) {
    const body::Pose& q = rt->poses[f];
    const auto mj = retarget::model_joints(shape, q);
    if ((mj[retarget::kJKneeL] - rt->source_joints[f][retarget::kJKneeL]).norm() < 0.1) continue;
    ++cut_frames;
    INFO("frame " << f);
    const double here = leg_error(q, f);
    // No in-bounds step of the leg's four DOFs (up to 0.15 rad each) brings
    // the knee and ankle closer: a local minimum of the joints' error.
    double best_nearby = 1e300;
    for (int trial = 0; trial < 300; ++trial) {
      body::Pose p = q;
      for (int d : leg) p[d] = std::clamp(p[d] + 0.15 * uniform(), body::kDofTable[d].min, body::kDofTable[d].max);
      best_nearby = std::min(best_nearby, leg_error(p, f));
    }
    CHECK(best_nearby > here - 1e-4);
  }
  CHECK(cut_frames >= 3);
}
