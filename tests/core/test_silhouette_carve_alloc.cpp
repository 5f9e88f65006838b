// Fixed memory: after start-up, 100 frames of silhouettes (5 cameras) and
// carving (both the block scheme and the paper's boundary tracking)
// allocate nothing on the heap.
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>

#include <vector>

#include "carve_test_shapes.hpp"
#include "hullcap/core/carve.hpp"
#include "hullcap/core/silhouette.hpp"

using namespace hullcap;

TEST_CASE("100 frames of silhouettes + carving: zero heap allocations") {
  REQUIRE(alloc::hooks_installed());
  const int w = 160, h = 120;
  auto cams = carve_test::paper_cameras(w, h);
  const int ncam = static_cast<int>(cams.size());
  // Start-up: the models, the masks, the carver, the voxel set.
  std::vector<BackgroundModel> models(ncam);
  std::vector<Image<std::uint8_t>> masks(ncam, Image<std::uint8_t>(w, h));
  std::vector<ConstMaskView> views;
  for (auto& m : masks) views.push_back(const_view(m.view()));
  CarveConfig cc;
  cc.volume = Box3{Eigen::Vector3d(-2, -2, 0), Eigen::Vector3d(2, 2, 2.2)};
  cc.voxel_size_m = 0.05;
  cc.output = VoxelOutput::kBoundaryAndInternal;
  Carver carver;
  REQUIRE(carver.init(cams, cc).ok());
  VoxelSet voxels;
  REQUIRE(voxels.init(carver.recommended_capacity()).ok());

  // Frames: a textured, noisy background; a moving body (two ellipsoids) in
  // a colour of its own. Rendered before the measured loop.
  auto background = [&](int x, int y, int k, int frame) -> std::uint8_t {
    const int noise = static_cast<int>((static_cast<unsigned>(x * 7919 + y * 104729 + frame * 31 + k * 13) * 2654435761u) >> 29);
    return static_cast<std::uint8_t>((k % 2 ? 120 + (x / 9) % 9 : 80 + ((x / 6 + y / 6) % 2) * 50) + noise);
  };
  const int kFrames = 8;
  std::vector<std::vector<std::vector<std::uint8_t>>> frames(kFrames, std::vector<std::vector<std::uint8_t>>(ncam));
  std::vector<std::uint8_t> empty(static_cast<std::size_t>(w) * h * 2);
  for (int c = 0; c < ncam; ++c) {
    REQUIRE(models[c].init(w, h, {}).ok());
    for (int f = 0; f < 30; ++f) {
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < 2 * w; ++x) empty[static_cast<std::size_t>(y) * 2 * w + x] = background(x / 2, y, x % 4, f);
      REQUIRE(models[c].learn({empty.data(), w, h, 2 * w}).ok());
    }
    REQUIRE(models[c].finish_learning().ok());
  }
  for (int f = 0; f < kFrames; ++f) {
    const double dx = 0.05 * f;
    auto body = carve_test::union_of({carve_test::ellipsoid({dx, 0, 1.0}, {0.2, 0.15, 0.5}),
                                      carve_test::ellipsoid({dx, 0, 1.65}, {0.1, 0.1, 0.12})});
    for (int c = 0; c < ncam; ++c) {
      Image<std::uint8_t> truth;
      carve_test::render_mask(cams[c], body, truth);
      auto& fr = frames[f][c];
      fr.resize(static_cast<std::size_t>(w) * h * 2);
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < 2 * w; ++x) {
          const bool person = truth.at(x / 2, y) != 0;
          const int k = x % 4;
          fr[static_cast<std::size_t>(y) * 2 * w + x] =
              person ? static_cast<std::uint8_t>(k == 1 ? 70 : k == 3 ? 190 : 200) : background(x / 2, y, k, 100 + f);
        }
    }
  }

  alloc::Scope scope;
  std::size_t total_voxels = 0;
  for (int i = 0; i < 100; ++i) {
    const auto& set = frames[i % kFrames];
    for (int c = 0; c < ncam; ++c) {
      SilhouetteStats st;
      REQUIRE(models[c].classify({set[c].data(), w, h, 2 * w}, masks[c].view(), &st).ok());
    }
    const auto alg = i % 2 ? CarveAlgorithm::kBoundaryTracking : CarveAlgorithm::kBlocks;
    REQUIRE(carver.carve_with(alg, views, i % 5 == 4 ? 0x0Fu : 0x1Fu, voxels).ok());
    total_voxels += voxels.size();
  }
  const auto allocations = scope.count();
  CHECK(allocations == 0);
  CHECK(total_voxels > 100 * 200);  // the body was carved on every frame
}
