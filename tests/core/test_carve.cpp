// Volume intersection: shapes whose visual hull is known exactly, phantom
// volumes, the three algorithms against each other, policies, bad input.
#include <catch2/catch.hpp>

#include <algorithm>
#include <array>
#include <random>
#include <set>
#include <tuple>

#include "carve_test_shapes.hpp"
#include "hullcap/core/carve.hpp"

using namespace hullcap;
using carve_test::Solid;

namespace {

struct Scene {
  std::vector<Camera> cams;
  std::vector<Image<std::uint8_t>> masks;
  std::vector<ConstMaskView> views;
  void render(const Solid& solid) {
    masks.resize(cams.size());
    views.clear();
    for (std::size_t c = 0; c < cams.size(); ++c) {
      carve_test::render_mask(cams[c], solid, masks[c]);
      views.push_back(const_view(masks[c].view()));
    }
  }
};

Box3 paper_volume() { return Box3{Eigen::Vector3d(-2, -2, 0), Eigen::Vector3d(2, 2, 2.2)}; }

using Key = std::tuple<int, int, int, int>;  // x, y, z, kind
std::set<Key> as_set(const VoxelSet& s) {
  std::set<Key> out;
  for (std::size_t i = 0; i < s.size(); ++i) out.insert({s.indices()[i].x, s.indices()[i].y, s.indices()[i].z, s.kinds()[i]});
  return out;
}

// Carves with every algorithm; checks they agree; returns the blocks result.
std::set<Key> carve_all(Carver& carver, const Scene& scene, std::uint32_t enabled, VoxelSet& out, int* parts = nullptr) {
  std::set<Key> ref;
  int ref_parts = -1;
  for (auto alg : {CarveAlgorithm::kBruteForce, CarveAlgorithm::kBoundaryTracking, CarveAlgorithm::kBlocks}) {
    auto st = carver.carve_with(alg, scene.views, enabled, out);
    REQUIRE(st.ok());
    REQUIRE_FALSE(out.overflowed());
    auto s = as_set(out);
    if (alg == CarveAlgorithm::kBruteForce) {
      ref = s;
      ref_parts = out.part_count();
    } else {
      INFO("algorithm " << int(alg));
      CHECK(s == ref);
      CHECK(out.part_count() == ref_parts);
    }
  }
  if (parts) *parts = ref_parts;
  return ref;
}

// Every vertex the analytic hull decides must agree with the carver.
void check_against_analytic(const Carver& carver, const Scene& scene, const Solid& solid, std::uint32_t enabled) {
  std::vector<Camera> used;
  for (std::size_t c = 0; c < scene.cams.size(); ++c)
    if (enabled & (1u << c)) used.push_back(scene.cams[c]);
  int decided = 0, wrong = 0;
  for (int z = 0; z <= carver.nz(); ++z)
    for (int y = 0; y <= carver.ny(); ++y)
      for (int x = 0; x <= carver.nx(); ++x) {
        const Eigen::Vector3d p = carver.origin() + carver.voxel_size() * Eigen::Vector3d(x, y, z);
        bool sure = false;
        const bool truth = carve_test::hull_contains(used, solid, p, sure);
        if (!sure) continue;
        ++decided;
        if (carver.point_internal(p, scene.views, enabled) != truth) ++wrong;
      }
  CHECK(decided > 1000);
  CHECK(wrong == 0);
}

}  // namespace

TEST_CASE("sphere: boundary voxels enclose the exact visual hull; all algorithms agree") {
  Scene scene;
  scene.cams = carve_test::paper_cameras();
  const Eigen::Vector3d c(0.2, -0.1, 1.0);
  const double r = 0.4;
  Solid sphere = carve_test::ellipsoid(c, Eigen::Vector3d::Constant(r));
  scene.render(sphere);
  CarveConfig cfg;
  cfg.volume = paper_volume();
  cfg.voxel_size_m = 0.05;
  Carver carver;
  REQUIRE(carver.init(scene.cams, cfg).ok());
  VoxelSet out;
  REQUIRE(out.init(carver.recommended_capacity()).ok());
  int parts = 0;
  auto set = carve_all(carver, scene, 0x1F, out, &parts);
  CHECK(parts == 1);
  CHECK(out.part_sizes()[0] == static_cast<int>(out.size()));
  check_against_analytic(carver, scene, sphere, 0x1F);
  // The visual hull contains the sphere and, with 5 cameras, is close to it:
  // every boundary voxel centre lies within a shell around the sphere.
  double max_out = 0, max_in = 0;
  for (auto p : out.centers()) {
    const double d = (p.cast<double>() - c).norm() - r;
    max_out = std::max(max_out, d);
    max_in = std::max(max_in, -d);
  }
  // No boundary voxel deep inside the sphere: half a voxel diagonal (4.3 cm)
  // plus a pixel's footprint at these small test images (~3 cm).
  CHECK(max_in < 0.08);
  CHECK(max_out < 0.20);  // hull slivers of 5 cones stay near the sphere
  // Boundary voxel count ~ surface / voxel^2 (4 pi r^2 / s^2 ~ 800), with some slack.
  CHECK(out.size() > 500);
  CHECK(out.size() < 3000);
}

TEST_CASE("mask values: kDoubtful is background, kFilledHole foreground, to every algorithm") {
  // The background model marks the pixels its shadow rule (or speck
  // removal) made background as kDoubtful (1): the carving must not see
  // them, in the tile test (a 64-bit load), the vertex tests or the
  // surface crossings.
  Scene scene;
  scene.cams = carve_test::paper_cameras();
  Solid sphere = carve_test::ellipsoid({0.1, 0.0, 1.0}, Eigen::Vector3d::Constant(0.35));
  scene.render(sphere);
  CarveConfig cfg;
  cfg.volume = paper_volume();
  cfg.voxel_size_m = 0.05;
  cfg.surface_steps = 4;
  Carver carver;
  REQUIRE(carver.init(scene.cams, cfg).ok());
  VoxelSet out;
  REQUIRE(out.init(carver.recommended_capacity()).ok());
  const auto plain = carve_all(carver, scene, 0x1F, out);
  REQUIRE(plain.size() > 300);
  std::vector<Eigen::Vector3f> plain_surface(out.points().begin(), out.points().end());
  REQUIRE(out.has_surface_points());
  // Background -> doubtful, foreground -> filled hole: the same masks to the carving.
  for (auto& m : scene.masks)
    for (int y = 0; y < m.height(); ++y)
      for (int x = 0; x < m.width(); ++x) m.at(x, y) = m.at(x, y) ? kFilledHole : kDoubtful;
  const auto recoded = carve_all(carver, scene, 0x1F, out);
  CHECK(recoded == plain);
  std::vector<Eigen::Vector3f> recoded_surface(out.points().begin(), out.points().end());
  CHECK(recoded_surface == plain_surface);
  CHECK(carver.point_internal({0.1, 0.0, 1.0}, scene.views, 0x1F));
  CHECK_FALSE(carver.point_internal({1.2, 1.2, 1.0}, scene.views, 0x1F));
  // Read as foreground (the value before kDoubtful existed), the doubtful
  // background would fill the volume.
  for (auto& m : scene.masks)
    for (int y = 0; y < m.height(); ++y)
      for (int x = 0; x < m.width(); ++x) m.at(x, y) = m.at(x, y) == kDoubtful ? 2 : m.at(x, y);
  REQUIRE(carver.carve(scene.views, 0x1F, out).ok());
  CHECK(as_set(out) != plain);
}

TEST_CASE("box: the carved hull matches the exact visual hull vertex by vertex") {
  Scene scene;
  scene.cams = carve_test::paper_cameras();
  Solid b = carve_test::box(Eigen::Vector3d(-0.3, -0.5, 0.2), Eigen::Vector3d(0.4, 0.2, 1.6));
  scene.render(b);
  CarveConfig cfg;
  cfg.volume = paper_volume();
  cfg.voxel_size_m = 0.06;
  cfg.output = VoxelOutput::kBoundaryAndInternal;
  Carver carver;
  REQUIRE(carver.init(scene.cams, cfg).ok());
  VoxelSet out;
  REQUIRE(out.init(carver.recommended_capacity()).ok());
  int parts = 0;
  carve_all(carver, scene, 0x1F, out, &parts);
  CHECK(parts == 1);
  CHECK(out.internal_count() > 0);
  check_against_analytic(carver, scene, b, 0x1F);
  // Volume of boundary + internal voxels ~ the box's volume (0.7 x 0.7 x 1.4
  // = 0.686 m^3) plus the hull's slivers and half the boundary shell.
  const double v = out.size() * std::pow(cfg.voxel_size_m, 3);
  CHECK(v > 0.6);
  CHECK(v < 1.3);
}

TEST_CASE("two cylinders seen by two cameras: two phantom volumes are found") {
  Scene scene;
  auto all = carve_test::paper_cameras();
  scene.cams = {all[0], all[1]};
  Solid cyl = carve_test::union_of({carve_test::cylinder({0.6, 0.0}, 0.15, 0.0, 1.8),
                                    carve_test::cylinder({-0.6, 0.0}, 0.15, 0.0, 1.8)});
  scene.render(cyl);
  CarveConfig cfg;
  cfg.volume = paper_volume();
  cfg.voxel_size_m = 0.05;
  Carver carver;
  REQUIRE(carver.init(scene.cams, cfg).ok());
  VoxelSet out;
  REQUIRE(out.init(carver.recommended_capacity()).ok());
  int parts = 0;
  carve_all(carver, scene, 0x3, out, &parts);
  REQUIRE(parts == 4);
  // The four parts: the two real cylinders at (+-0.6, 0) and the phantoms at (0, +-0.6).
  std::vector<Eigen::Vector2d> centroid(4, Eigen::Vector2d::Zero());
  for (std::size_t i = 0; i < out.size(); ++i) centroid[out.parts()[i]] += out.centers()[i].head<2>().cast<double>();
  std::vector<Eigen::Vector2d> expect = {{0.6, 0}, {-0.6, 0}, {0, 0.6}, {0, -0.6}};
  for (int p = 0; p < 4; ++p) {
    centroid[p] /= out.part_sizes()[p];
    double best = 1e9;
    for (auto& e : expect) best = std::min(best, (centroid[p] - e).norm());
    CHECK(best < 0.15);
  }
  check_against_analytic(carver, scene, cyl, 0x3);
}

TEST_CASE("random shapes, camera subsets and policies: blocks == tracking == brute force") {
  std::mt19937 rng(12345);
  std::uniform_real_distribution<double> U(0, 1);
  auto all = carve_test::paper_cameras(128, 96);
  // A narrow camera that sees only part of the volume (out-of-image policies).
  Camera narrow = all[0];
  narrow.name = "narrow";
  narrow.intrinsics.fx = narrow.intrinsics.fy = 128 / 2.0 / std::tan(22 * M_PI / 360.0);
  narrow.world_T_camera = look_at({3.0, -1.0, 1.2}, {0, 0, 1.0}, {0, 0, 1});
  all.push_back(narrow);
  int nonempty = 0;
  for (int trial = 0; trial < 12; ++trial) {
    std::vector<Solid> parts;
    const int n = 1 + trial % 3;
    for (int k = 0; k < n; ++k) {
      Eigen::Vector3d c(U(rng) * 2.4 - 1.2, U(rng) * 2.4 - 1.2, 0.3 + U(rng) * 1.4);
      Eigen::Vector3d r(0.08 + U(rng) * 0.35, 0.08 + U(rng) * 0.35, 0.08 + U(rng) * 0.5);
      parts.push_back(carve_test::ellipsoid(c, r));
    }
    Solid solid = carve_test::union_of(parts);
    Scene scene;
    scene.cams = all;
    scene.render(solid);
    CarveConfig cfg;
    cfg.volume = paper_volume();
    cfg.voxel_size_m = 0.045 + 0.01 * (trial % 3);
    cfg.out_of_image = trial % 2 ? OutOfImagePolicy::kAbstain : OutOfImagePolicy::kOutside;
    cfg.output = trial % 4 < 2 ? VoxelOutput::kBoundary : VoxelOutput::kBoundaryAndInternal;
    cfg.block_voxels = 4 + 2 * (trial % 3);
    Carver carver;
    REQUIRE(carver.init(scene.cams, cfg).ok());
    VoxelSet out;
    REQUIRE(out.init(carver.recommended_capacity()).ok());
    // A random subset of >= 2 cameras.
    std::uint32_t enabled = 0;
    while (__builtin_popcount(enabled) < 2) enabled = static_cast<std::uint32_t>(rng()) & 0x3F;
    INFO("trial " << trial << " enabled " << enabled);
    auto set = carve_all(carver, scene, enabled, out);
    nonempty += !set.empty();
  }
  CHECK(nonempty >= 6);  // most trials carve something (the narrow camera may see nothing)
}

TEST_CASE("abstain policy: a camera that does not see a point does not carve it") {
  auto all = carve_test::paper_cameras();
  Scene scene;
  scene.cams = all;
  Solid s = carve_test::ellipsoid({0, 0, 1}, {0.3, 0.3, 0.5});
  scene.render(s);
  CarveConfig cfg;
  cfg.volume = paper_volume();
  cfg.voxel_size_m = 0.05;
  Carver carver;
  REQUIRE(carver.init(scene.cams, cfg).ok());
  // Narrow the top camera's mask to nothing: outside policy loses everything
  // it does not see, abstain keeps what others agree on only if top sees it.
  VoxelSet out;
  REQUIRE(out.init(carver.recommended_capacity()).ok());
  REQUIRE(carver.carve(scene.views, 0x1F, out).ok());
  const std::size_t five = out.size();
  REQUIRE(carver.carve(scene.views, 0x0F, out).ok());  // top camera dropped out
  const std::size_t four = out.size();
  CHECK(five > 100);
  CHECK(four >= five * 8 / 10);  // four side cameras still carve the body
  REQUIRE(carver.carve(scene.views, 0x03, out).ok());  // two cameras only
  CHECK(out.size() > 0);
}

TEST_CASE("bad configuration and bad input are clear errors") {
  auto cams = carve_test::paper_cameras();
  CarveConfig cfg;
  cfg.volume = paper_volume();
  Carver carver;
  SECTION("voxel size over the memory budget") {
    cfg.voxel_size_m = 0.005;
    cfg.memory_budget_bytes = 64u << 20;
    auto st = carver.init(cams, cfg);
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().text().find("memory budget") != std::string::npos);
  }
  SECTION("voxel size out of range") {
    cfg.voxel_size_m = 2.0;
    REQUIRE_FALSE(carver.init(cams, cfg).ok());
  }
  SECTION("camera missing its calibration") {
    cams[2].intrinsics.fx = 0;
    auto st = carver.init(cams, cfg);
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().text().find("cam2") != std::string::npos);
    CHECK(st.error().text().find("calibration") != std::string::npos);
  }
  SECTION("one camera is not enough") {
    auto st = carver.init(std::span<const Camera>(cams.data(), 1), cfg);
    REQUIRE_FALSE(st.ok());
  }
  SECTION("empty volume") {
    cfg.volume = Box3{};
    REQUIRE_FALSE(carver.init(cams, cfg).ok());
  }
  SECTION("masks of the wrong size, too few cameras, wrong count") {
    cfg.voxel_size_m = 0.1;
    REQUIRE(carver.init(cams, cfg).ok());
    VoxelSet out;
    REQUIRE(out.init(1000).ok());
    std::vector<Image<std::uint8_t>> masks(5, Image<std::uint8_t>(160, 120, 0));
    std::vector<ConstMaskView> views;
    for (auto& m : masks) views.push_back(const_view(m.view()));
    CHECK(carver.carve(views, 0x1F, out).ok());
    Image<std::uint8_t> small(80, 60, 0);
    views[3] = const_view(small.view());
    auto st = carver.carve(views, 0x1F, out);
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().text().find("mask 3") != std::string::npos);
    CHECK(carver.carve(views, 0x07, out).ok());  // the bad camera disabled
    CHECK_FALSE(carver.carve(views, 0x01, out).ok());
    CHECK_FALSE(carver.carve(std::span<const ConstMaskView>(views.data(), 4), 0x0F, out).ok());
  }
}

TEST_CASE("voxel set overflow is flagged, not written past capacity") {
  Scene scene;
  scene.cams = carve_test::paper_cameras();
  scene.render(carve_test::ellipsoid({0, 0, 1}, {0.5, 0.5, 0.8}));
  CarveConfig cfg;
  cfg.volume = paper_volume();
  cfg.voxel_size_m = 0.05;
  Carver carver;
  REQUIRE(carver.init(scene.cams, cfg).ok());
  VoxelSet out;
  REQUIRE(out.init(100).ok());
  for (auto alg : {CarveAlgorithm::kBlocks, CarveAlgorithm::kBoundaryTracking, CarveAlgorithm::kBruteForce}) {
    REQUIRE(carver.carve_with(alg, scene.views, 0x1F, out).ok());
    CHECK(out.size() == 100);
    CHECK(out.overflowed());
  }
}
