// Sub-voxel surface points (CarveConfig::surface_steps): on spheres, whose
// exact visual hull from the paper rig is known in closed form, the surface
// points lie far closer to the hull's surface than the voxel centres, without
// the centres' outward bias on a limb-sized sphere; no allocation per frame.
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <span>
#include <tuple>
#include <utility>
#include <vector>

#include "carve_test_shapes.hpp"
#include "hullcap/core/carve.hpp"

using namespace hullcap;

namespace {

// The exact (pixel-free) visual hull of a sphere: p is inside when, for every
// camera, the ray from the camera centre through p meets the sphere, i.e. the
// angle between (p - C) and (centre - C) is at most asin(r / |centre - C|).
struct SphereHull {
  std::vector<Eigen::Vector3d> camera_centres;
  Eigen::Vector3d centre;
  double radius;

  bool contains(const Eigen::Vector3d& p) const {
    for (const Eigen::Vector3d& c : camera_centres) {
      const Eigen::Vector3d to_p = (p - c).normalized(), to_centre = centre - c;
      const double cos_max = std::sqrt(1.0 - radius * radius / to_centre.squaredNorm());
      if (to_p.dot(to_centre.normalized()) < cos_max) return false;
    }
    return true;
  }
  // The hull is convex and contains the centre, so along every direction
  // from the centre it is crossed once: the signed distance of p from the
  // hull's surface along that direction (positive outside).
  double radial_error(const Eigen::Vector3d& p) const {
    const Eigen::Vector3d dir = (p - centre).normalized();
    double lo = 0, hi = 4 * radius + 1.0;
    for (int i = 0; i < 60; ++i) {
      const double mid = 0.5 * (lo + hi);
      if (contains(centre + mid * dir)) lo = mid; else hi = mid;
    }
    return (p - centre).norm() - 0.5 * (lo + hi);
  }
};

struct Errors {
  double mean_abs = 0, mean_signed = 0, max_abs = 0;
  int count = 0;
};

Errors errors_of(const SphereHull& hull, std::span<const Eigen::Vector3f> points) {
  Errors e;
  for (const Eigen::Vector3f& p : points) {
    const double d = hull.radial_error(p.cast<double>());
    e.mean_abs += std::abs(d);
    e.mean_signed += d;
    e.max_abs = std::max(e.max_abs, std::abs(d));
    ++e.count;
  }
  if (e.count > 0) {
    e.mean_abs /= e.count;
    e.mean_signed /= e.count;
  }
  return e;
}

struct Scene {
  std::vector<Camera> cams = carve_test::paper_cameras(640, 480);
  std::vector<Image<std::uint8_t>> masks;
  std::vector<ConstMaskView> views;
  SphereHull hull;

  explicit Scene(const Eigen::Vector3d& centre, double radius) {
    hull.centre = centre;
    hull.radius = radius;
    const carve_test::Solid sphere = carve_test::ellipsoid(centre, Eigen::Vector3d::Constant(radius));
    masks.resize(cams.size());
    for (std::size_t c = 0; c < cams.size(); ++c) {
      carve_test::render_mask(cams[c], sphere, masks[c]);
      views.push_back(const_view(masks[c].view()));
      hull.camera_centres.push_back(cams[c].center_world());
    }
  }
};

CarveConfig config(int steps, double voxel = 0.035) {
  CarveConfig cfg;
  cfg.volume = Box3{Eigen::Vector3d(-2, -2, 0), Eigen::Vector3d(2, 2, 2.2)};
  cfg.voxel_size_m = voxel;
  cfg.surface_steps = steps;
  return cfg;
}

}  // namespace

TEST_CASE("surface points of a carved sphere lie on its visual hull's surface, the centres do not") {
  // A trunk-sized and a hand-sized sphere, 35 mm voxels (the eval's size).
  for (const double radius : {0.30, 0.06}) {
    INFO("sphere radius " << radius);
    Scene scene(Eigen::Vector3d(0.13, -0.07, 1.1), radius);
    Carver carver;
    REQUIRE(carver.init(scene.cams, config(4)).ok());
    VoxelSet out;
    REQUIRE(out.init(carver.recommended_capacity()).ok());
    CarveStats stats;
    REQUIRE(carver.carve(scene.views, 0x1F, out, &stats).ok());
    REQUIRE(out.has_surface_points());
    REQUIRE(out.size() > 20);
    CHECK(stats.surface_edges >= static_cast<long>(out.size()));  // every boundary voxel has a mixed edge
    const Errors centres = errors_of(scene.hull, out.centers());
    const Errors points = errors_of(scene.hull, out.points());
    INFO("centres: mean |e| " << centres.mean_abs * 1000 << " mm, mean e " << centres.mean_signed * 1000
                              << " mm, max " << centres.max_abs * 1000 << " mm; surface points: mean |e| "
                              << points.mean_abs * 1000 << " mm, mean e " << points.mean_signed * 1000 << " mm, max "
                              << points.max_abs * 1000 << " mm (" << out.size() << " voxels)");
    // The centres are spread over +-half a voxel diagonal around the surface.
    CHECK(centres.mean_abs > 0.006);
    // The surface points: within the pixels' reach (about 6 mm at 6.4 m).
    CHECK(points.mean_abs < 0.004);
    CHECK(points.mean_abs < 0.4 * centres.mean_abs);
    CHECK(points.max_abs < 0.015);
    CHECK(std::abs(points.mean_signed) < 0.003);
  }
}

TEST_CASE("on a hand-sized sphere the voxel centres lean outwards, the surface points do not") {
  // A convex part about a voxel across: more of its boundary shell lies
  // outside the surface than inside (the bias the fit paid for with
  // inside_weight); the surface points remove it.
  Scene scene(Eigen::Vector3d(-0.21, 0.34, 0.9), 0.05);
  Carver carver;
  REQUIRE(carver.init(scene.cams, config(5)).ok());
  VoxelSet out;
  REQUIRE(out.init(carver.recommended_capacity()).ok());
  REQUIRE(carver.carve(scene.views, 0x1F, out).ok());
  const Errors centres = errors_of(scene.hull, out.centers());
  const Errors points = errors_of(scene.hull, out.points());
  INFO("centres mean e " << centres.mean_signed * 1000 << " mm, surface points " << points.mean_signed * 1000 << " mm");
  CHECK(centres.mean_signed > 0.004);
  CHECK(std::abs(points.mean_signed) < 0.0025);
  CHECK(std::abs(points.mean_signed) < 0.4 * centres.mean_signed);
}

TEST_CASE("surface points: off by default, centres for internal voxels, every algorithm, no allocation per frame") {
  REQUIRE(alloc::hooks_installed());
  Scene scene(Eigen::Vector3d(0.0, 0.1, 1.0), 0.25);
  {
    Carver plain;
    REQUIRE(plain.init(scene.cams, config(0)).ok());
    VoxelSet out;
    REQUIRE(out.init(plain.recommended_capacity()).ok());
    REQUIRE(plain.carve(scene.views, 0x1F, out).ok());
    CHECK_FALSE(out.has_surface_points());
    CHECK(out.points().data() == out.centers().data());
  }
  CarveConfig cfg = config(3, 0.05);
  cfg.output = VoxelOutput::kBoundaryAndInternal;
  Carver carver;
  REQUIRE(carver.init(scene.cams, cfg).ok());
  VoxelSet out;
  REQUIRE(out.init(carver.recommended_capacity()).ok());
  std::vector<std::vector<Eigen::Vector3f>> per_algorithm;
  for (auto alg : {CarveAlgorithm::kBruteForce, CarveAlgorithm::kBoundaryTracking, CarveAlgorithm::kBlocks}) {
    REQUIRE(carver.carve_with(alg, scene.views, 0x1F, out).ok());
    REQUIRE(out.has_surface_points());
    REQUIRE(out.internal_count() > 0);
    std::vector<std::pair<std::tuple<int, int, int>, Eigen::Vector3f>> keyed;
    for (std::size_t i = 0; i < out.size(); ++i) {
      const GridIndex g = out.indices()[i];
      if (out.kinds()[i] == VoxelSet::kInternalVoxel) {
        CHECK(out.points()[i] == out.centers()[i]);
      } else {
        // Inside the voxel (bisection never leaves its edges).
        const Eigen::Vector3f d = (out.points()[i] - out.centers()[i]).cwiseAbs();
        CHECK(d.maxCoeff() <= 0.5f * static_cast<float>(cfg.voxel_size_m) + 1e-5f);
      }
      keyed.push_back({{g.x, g.y, g.z}, out.points()[i]});
    }
    std::sort(keyed.begin(), keyed.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    std::vector<Eigen::Vector3f> pts;
    for (const auto& k : keyed) pts.push_back(k.second);
    per_algorithm.push_back(pts);
  }
  CHECK(per_algorithm[0] == per_algorithm[1]);
  CHECK(per_algorithm[0] == per_algorithm[2]);
  // Fixed memory: 20 frames, nothing allocated.
  alloc::Scope scope;
  for (int f = 0; f < 20; ++f) REQUIRE(carver.carve(scene.views, f % 2 ? 0x1F : 0x0F, out).ok());
  CHECK(scope.count() == 0);
}

TEST_CASE("surface_steps out of range is a clear error") {
  Scene scene(Eigen::Vector3d(0.0, 0.0, 1.0), 0.2);
  Carver carver;
  auto st = carver.init(scene.cams, config(13));
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().text().find("surface_steps") != std::string::npos);
  CHECK_FALSE(carver.init(scene.cams, config(-1)).ok());
  CHECK(carver.init(scene.cams, config(12)).ok());
}
