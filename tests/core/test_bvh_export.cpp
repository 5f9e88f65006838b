// Export of the model's motion: BVH whose channels are the DOF (read back
// exactly; an independent FK of the file gives the model's joint centres),
// and CSV of named joint angles with units.

#include <catch2/catch.hpp>

#include <random>
#include <sstream>

#include "hullcap/core/bvh.hpp"
#include "hullcap/core/motion_export.hpp"

using namespace hullcap;
namespace body = hullcap::body;

namespace {
std::vector<body::Pose> random_poses(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::vector<body::Pose> poses;
  for (int f = 0; f < n; ++f) {
    body::Pose p;
    for (int i = 0; i < body::kDofs; ++i) {
      std::uniform_real_distribution<double> d(body::kDofTable[i].min, body::kDofTable[i].max);
      p[i] = d(rng);
    }
    p[body::kRootX] *= 0.5;
    p[body::kRootY] *= 0.5;
    poses.push_back(p);
  }
  return poses;
}
}  // namespace

TEST_CASE("model BVH: parses, and reads back to the same poses") {
  const body::BodyShape shape = body::default_body_shape(1.75);
  const auto poses = random_poses(20, 1);
  const std::string text = motion_export::format_model_bvh(shape, poses, 25.0);
  auto clip = bvh::parse_bvh(text, "model.bvh");
  REQUIRE(clip.ok());
  CHECK(clip->frame_count == 20);
  CHECK(clip->frame_time == Approx(0.04));
  CHECK(clip->joints[0].name == "pelvis");
  int joints = 0, ends = 0;
  for (const auto& j : clip->joints) (j.end_site ? ends : joints)++;
  CHECK(joints == body::kSegments);
  CHECK(ends == 5);
  // 6 root + 3 x (trunk, head, 2 upper arms, 2 hands, 2 thighs) + 4 x 1 + 2 x 2 = 6 + 24 + 4 + 4.
  CHECK(clip->channel_count == 38);
  auto back = motion_export::poses_from_model_clip(*clip, "model.bvh");
  REQUIRE(back.ok());
  REQUIRE(back->size() == poses.size());
  for (std::size_t f = 0; f < poses.size(); ++f) CHECK(((*back)[f] - poses[f]).cwiseAbs().maxCoeff() < 1e-6);
}

TEST_CASE("model BVH: an independent FK of the file gives the model's joint centres") {
  const body::BodyShape shape = body::default_body_shape();
  const auto poses = random_poses(30, 2);
  auto clip = bvh::parse_bvh(motion_export::format_model_bvh(shape, poses, 25.0), "model.bvh");
  REQUIRE(clip.ok());
  std::vector<Eigen::Isometry3d> w;
  for (int f = 0; f < clip->frame_count; ++f) {
    bvh::bvh_forward_kinematics(*clip, f, w);
    const auto expect = motion_export::model_clip_joint_positions(shape, poses[f]);
    REQUIRE(expect.size() == w.size());
    for (std::size_t j = 0; j < w.size(); ++j) {
      const Eigen::Vector3d file = w[j].translation() / 100.0;           // cm -> m
      const Eigen::Vector3d model(file.z(), file.x(), file.y());        // Y-up -> Z-up
      INFO("frame " << f << " joint " << clip->joints[j].name);
      CHECK((model - expect[j]).norm() < 2e-5);
    }
  }
}

TEST_CASE("joint CSV: named columns with units, one row per pose") {
  const auto poses = random_poses(3, 3);
  const std::string csv = motion_export::format_joint_csv(poses, 25.0);
  std::istringstream in(csv);
  std::string header, row;
  std::getline(in, header);
  CHECK(header.rfind("frame,time_s,root_x_mm,root_y_mm,root_z_mm,pelvis_rotation_deg,", 0) == 0);
  CHECK(header.find("knee_l_flexion_deg") != std::string::npos);
  CHECK(std::count(header.begin(), header.end(), ',') == 33);
  int rows = 0;
  while (std::getline(in, row)) {
    CHECK(std::count(row.begin(), row.end(), ',') == 33);
    // Column 2 + kKneeLFlexion holds the knee in degrees.
    std::vector<double> v;
    std::istringstream r(row);
    std::string cell;
    while (std::getline(r, cell, ',')) v.push_back(std::stod(cell));
    CHECK(v[0] == rows);
    CHECK(v[1] == Approx(rows * 0.04));
    CHECK(v[2 + body::kRootZ] == Approx(poses[rows][body::kRootZ] * 1000).margin(1e-3));
    CHECK(v[2 + body::kKneeLFlexion] == Approx(poses[rows][body::kKneeLFlexion] / body::kDeg).margin(1e-3));
    ++rows;
  }
  CHECK(rows == 3);
}
