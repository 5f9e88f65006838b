// Camera model: projection round trips, distortion inverse, look_at, and
// agreement with OpenCV's cv::projectPoints (OpenCV only here, never in core).
#include <catch2/catch.hpp>

#include <cmath>
#include <opencv2/calib3d.hpp>
#include <random>
#include <vector>

#include "hullcap/core/camera.hpp"

using hullcap::Camera;
using hullcap::Intrinsics;

namespace {

constexpr double kPi = 3.14159265358979323846;

// The five cameras of ../shared/benchmark/paper_rig.json, built by hand here
// so that this test does not depend on the rig import.
std::vector<Camera> paper_cameras() {
  struct Spec {
    const char* name;
    Eigen::Vector3d pos, target, up;
    double hfov_deg, dx, dy, k1, k2;
  };
  const Spec specs[] = {
      {"cam0", {4.5, 4.5, 1.5}, {0, 0, 1}, {0, 0, 1}, 65, 3, -2, -0.08, 0.01},
      {"cam1", {-4.5, 4.5, 1.5}, {0, 0, 1}, {0, 0, 1}, 65, -2, 1, -0.08, 0.01},
      {"cam2", {-4.5, -4.5, 1.5}, {0, 0, 1}, {0, 0, 1}, 65, 1, 2, -0.08, 0.01},
      {"cam3", {4.5, -4.5, 1.5}, {0, 0, 1}, {0, 0, 1}, 65, -3, -1, -0.08, 0.01},
      {"top", {0, 0, 5.5}, {0, 0, 0}, {0, 1, 0}, 80, 0, 0, -0.10, 0.02},
  };
  std::vector<Camera> cams;
  for (const Spec& s : specs) {
    Camera c;
    c.name = s.name;
    Intrinsics& k = c.intrinsics;
    k.width = 640;
    k.height = 480;
    k.fx = k.fy = 320.0 / std::tan(s.hfov_deg * kPi / 360.0);
    k.cx = 320 + s.dx;
    k.cy = 240 + s.dy;
    k.k1 = s.k1;
    k.k2 = s.k2;
    c.world_T_camera = hullcap::look_at(s.pos, s.target, s.up);
    cams.push_back(c);
  }
  return cams;
}

Camera full_distortion_camera() {
  Camera c;
  c.name = "full";
  c.intrinsics = Intrinsics{800, 600, 610.5, 605.25, 401.3, 297.8, -0.21, 0.05, 0.0012, -0.0008, -0.004};
  c.world_T_camera = hullcap::look_at({1.0, -3.0, 2.0}, {0.2, 0.1, 0.9}, {0, 0, 1});
  return c;
}

}  // namespace

TEST_CASE("look_at points the optical axis at the target with image-up along up") {
  const Eigen::Isometry3d world_T_camera = hullcap::look_at({4.5, 4.5, 1.5}, {0, 0, 1}, {0, 0, 1});
  const Eigen::Matrix3d r = world_T_camera.linear();
  CHECK((r.transpose() * r - Eigen::Matrix3d::Identity()).norm() < 1e-12);
  CHECK(r.determinant() == Approx(1.0).epsilon(1e-12));
  const Eigen::Vector3d forward = (Eigen::Vector3d(0, 0, 1) - Eigen::Vector3d(4.5, 4.5, 1.5)).normalized();
  CHECK((r.col(2) - forward).norm() < 1e-12);
  // Image-down (camera y) points downwards in the world; image-right is horizontal.
  CHECK(r.col(1).z() < -0.9);
  CHECK(std::abs(r.col(0).z()) < 1e-12);
  // The target projects to the principal point.
  Camera c;
  c.intrinsics = Intrinsics{640, 480, 500, 500, 323, 238, -0.08, 0.01};
  c.world_T_camera = world_T_camera;
  Eigen::Vector2d px;
  REQUIRE(c.project({0, 0, 1}, px));
  CHECK((px - Eigen::Vector2d(323, 238)).norm() < 1e-9);
  // A world point above the target appears above the image centre (smaller v).
  REQUIRE(c.project({0, 0, 1.5}, px));
  CHECK(px.y() < 238 - 10);
  // Degenerate up (parallel to the view direction) still gives a rotation.
  const Eigen::Matrix3d r2 = hullcap::look_at({0, 0, 5}, {0, 0, 0}, {0, 0, 1}).linear();
  CHECK((r2.transpose() * r2 - Eigen::Matrix3d::Identity()).norm() < 1e-12);
  CHECK(r2.col(2).z() == Approx(-1.0));
}

TEST_CASE("undistort inverts distort to 0.01 px over the whole image of every paper camera") {
  std::vector<Camera> cams = paper_cameras();
  cams.push_back(full_distortion_camera());
  for (const Camera& c : cams) {
    const Intrinsics& k = c.intrinsics;
    double worst_px = 0;
    // Every 2nd pixel including the outermost pixel centres and corners.
    for (double v = -0.5; v <= k.height - 0.5; v += (v < 1 || v > k.height - 2) ? 0.5 : 2.0) {
      for (double u = -0.5; u <= k.width - 0.5; u += (u < 1 || u > k.width - 2) ? 0.5 : 2.0) {
        const Eigen::Vector2d px(u, v);
        const Eigen::Vector3d xy1 = c.unproject(px);
        CHECK(xy1.z() == 1.0);
        Eigen::Vector2d back;
        REQUIRE(c.project_camera(xy1, back));
        worst_px = std::max(worst_px, (back - px).norm());
      }
    }
    INFO("camera " << c.name << " worst round-trip error " << worst_px << " px");
    CHECK(worst_px < 0.01);
    // In fact Newton converges to machine precision.
    CHECK(worst_px < 1e-6);
  }
}

TEST_CASE("project then ray: the ray passes through the world point") {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> uni(-2.0, 2.0), height(0.0, 2.2);
  for (const Camera& c : paper_cameras()) {
    int in_view = 0;
    for (int i = 0; i < 500; ++i) {
      const Eigen::Vector3d p(uni(rng), uni(rng), height(rng));
      Eigen::Vector2d px;
      REQUIRE(c.project(p, px));
      if (c.in_image(px)) ++in_view;
      const hullcap::Ray r = c.ray(px);
      CHECK(r.direction.norm() == Approx(1.0).epsilon(1e-12));
      CHECK((r.origin - c.center_world()).norm() < 1e-12);
      const Eigen::Vector3d to_p = p - r.origin;
      const double along = to_p.dot(r.direction);
      CHECK(along > 0);
      CHECK((to_p - along * r.direction).norm() < 1e-9);
    }
    // The paper rig sees the whole active volume from every camera.
    CHECK(in_view == 500);
  }
}

TEST_CASE("points behind the camera do not project") {
  const Camera c = paper_cameras()[0];
  Eigen::Vector2d px(-1, -1);
  CHECK_FALSE(c.project({9.0, 9.0, 1.5}, px));
  CHECK(px == Eigen::Vector2d(-1, -1));
  CHECK_FALSE(c.project(c.center_world(), px));
}

TEST_CASE("projection agrees with cv::projectPoints, distortion included") {
  std::vector<Camera> cams = paper_cameras();
  cams.push_back(full_distortion_camera());
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> uni(-2.0, 2.0), height(0.0, 2.2);
  for (const Camera& c : cams) {
    const Intrinsics& k = c.intrinsics;
    std::vector<cv::Point3d> object;
    std::vector<Eigen::Vector2d> ours;
    for (int i = 0; i < 300; ++i) {
      const Eigen::Vector3d p(uni(rng), uni(rng), height(rng));
      Eigen::Vector2d px;
      REQUIRE(c.project(p, px));
      object.emplace_back(p.x(), p.y(), p.z());
      ours.push_back(px);
    }
    const Eigen::Isometry3d camera_T_world = c.camera_T_world();
    cv::Mat r_mat(3, 3, CV_64F), rvec, tvec(3, 1, CV_64F);
    for (int i = 0; i < 3; ++i) {
      tvec.at<double>(i) = camera_T_world.translation()(i);
      for (int j = 0; j < 3; ++j) r_mat.at<double>(i, j) = camera_T_world.linear()(i, j);
    }
    cv::Rodrigues(r_mat, rvec);
    const cv::Matx33d camera_matrix(k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1);
    const std::vector<double> dist = {k.k1, k.k2, k.p1, k.p2, k.k3};
    std::vector<cv::Point2d> theirs;
    cv::projectPoints(object, rvec, tvec, camera_matrix, dist, theirs);
    double worst = 0;
    for (size_t i = 0; i < theirs.size(); ++i)
      worst = std::max(worst, (ours[i] - Eigen::Vector2d(theirs[i].x, theirs[i].y)).norm());
    INFO("camera " << c.name << " worst difference to OpenCV " << worst << " px");
    CHECK(worst < 1e-6);

    // And our undistortion agrees with cv::undistortPoints (which iterates;
    // give it enough iterations to converge).
    std::vector<cv::Point2d> normalized;
    cv::undistortPoints(theirs, normalized, camera_matrix, dist, cv::noArray(), cv::noArray(),
                        cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 200, 1e-14));
    double worst_norm = 0;
    for (size_t i = 0; i < theirs.size(); ++i) {
      const Eigen::Vector3d xy1 = c.unproject(ours[i]);
      worst_norm = std::max(worst_norm, (xy1.head<2>() - Eigen::Vector2d(normalized[i].x, normalized[i].y)).norm());
    }
    CHECK(worst_norm * k.fx < 1e-3);
  }
}
