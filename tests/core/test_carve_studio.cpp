// The fast carving scheme and the paper's boundary tracking give the same
// boundary voxels as the brute-force reference on the studio's sequences
// (ground-truth silhouettes of the paper rig, 640 x 480). Needs the studio
// (board/sim): skipped in core-only builds (the ARM cross-build).
#include <catch2/catch.hpp>

#if __has_include("hullcap/sim/studio.hpp")
#include <set>
#include <tuple>

#include "hullcap/core/carve.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "hullcap/sim/studio.hpp"

using namespace hullcap;

TEST_CASE("studio sequences: blocks == boundary tracking == brute force, one part") {
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig.ok());
  for (const char* name : {"linear_walk", "gymnastic", "cartwheel"}) {
    auto motion = sim::load_benchmark_sequence(name, HULLCAP_SHARED_DIR);
    REQUIRE(motion.ok());
    sim::Studio studio;
    sim::StudioOptions so;
    so.shadows = false;
    REQUIRE(studio.init(*rig, motion->shape, so).ok());
    const int ncam = studio.camera_count();
    std::vector<Image<std::uint8_t>> masks;
    std::vector<std::uint8_t> yuyv(studio.frame_bytes(0));
    for (int c = 0; c < ncam; ++c) masks.emplace_back(studio.width(c), studio.height(c));
    std::vector<ConstMaskView> views;
    for (auto& m : masks) views.push_back(const_view(m.view()));
    for (double mm : {40.0, 60.0}) {
      CarveConfig cc;
      cc.voxel_size_m = mm / 1000;
      cc.output = VoxelOutput::kBoundaryAndInternal;
      Carver carver;
      REQUIRE(carver.init(*rig, cc).ok());
      VoxelSet out;
      REQUIRE(out.init(carver.recommended_capacity()).ok());
      for (std::size_t f = 0; f < motion->poses.size(); f += motion->poses.size() / 2) {
        for (int c = 0; c < ncam; ++c) studio.render(c, motion->poses[f], static_cast<int>(f), yuyv.data(), masks[c].view(), {});
        std::set<std::tuple<int, int, int, int>> ref;
        int ref_parts = 0;
        for (auto alg : {CarveAlgorithm::kBruteForce, CarveAlgorithm::kBoundaryTracking, CarveAlgorithm::kBlocks}) {
          REQUIRE(carver.carve_with(alg, views, (1u << ncam) - 1, out).ok());
          REQUIRE_FALSE(out.overflowed());
          std::set<std::tuple<int, int, int, int>> s;
          for (std::size_t i = 0; i < out.size(); ++i)
            s.insert({out.indices()[i].x, out.indices()[i].y, out.indices()[i].z, out.kinds()[i]});
          if (alg == CarveAlgorithm::kBruteForce) {
            ref = s;
            ref_parts = out.part_count();
            CHECK(out.boundary_count() > 300);
          } else {
            INFO(name << " frame " << f << " " << mm << " mm algorithm " << int(alg));
            CHECK(s == ref);
            CHECK(out.part_count() == ref_parts);
          }
        }
        // The performer is one part (the largest); phantoms, if any, are small.
        CHECK(out.part_sizes()[0] > static_cast<int>(out.size()) * 8 / 10);
      }
    }
  }
}
#else
TEST_CASE("studio sequences: blocks == boundary tracking == brute force, one part") {
  WARN("core-only build: the studio is not available, nothing to compare");
}
#endif
