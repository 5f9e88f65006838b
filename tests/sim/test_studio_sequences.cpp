// Every paper sequence renders in the studio: the performer is inside every
// camera's image, casts a floor shadow, and moves (one camera per sequence,
// three frames each, to keep the test cheap).
#include <catch2/catch.hpp>
#include <string>

#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "hullcap/sim/studio.hpp"

using namespace hullcap;

TEST_CASE("the four paper sequences render with the performer in view and a cast shadow") {
  auto rig = hal::load_rig_file(std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig");
  REQUIRE(rig.ok());
  const char* names[] = {"linear_walk", "circular_walk", "run", "gymnastic"};
  const int camera_of[] = {0, 1, 2, 4};  // a different camera for each
  for (int s = 0; s < 4; ++s) {
    INFO("sequence " << names[s]);
    auto motion = sim::load_benchmark_sequence(names[s], HULLCAP_SHARED_DIR);
    REQUIRE(motion.ok());
    REQUIRE(motion->poses.size() >= 30);
    Rig one = *rig;
    one.cameras = {rig->cameras[camera_of[s]]};
    sim::Studio studio;
    REQUIRE(studio.init(one, motion->shape).ok());
    const int w = studio.width(0), h = studio.height(0);
    std::vector<std::uint8_t> yuyv(studio.frame_bytes(0)), first;
    Image<std::uint8_t> sil(w, h), shadow(w, h);
    const int n = static_cast<int>(motion->poses.size());
    for (int f : {0, n / 2, n - 1}) {
      INFO("frame " << f);
      const sim::RenderStats st = studio.render(0, motion->poses[f], f, yuyv.data(), sil.view(), shadow.view());
      CHECK(st.silhouette_pixels > 400);
      CHECK(st.shadow_pixels > 20);
      // Inside the image: no silhouette pixel on the border.
      int border = 0;
      for (int x = 0; x < w; ++x) border += (sil.at(x, 0) != 0) + (sil.at(x, h - 1) != 0);
      for (int y = 0; y < h; ++y) border += (sil.at(0, y) != 0) + (sil.at(w - 1, y) != 0);
      CHECK(border == 0);
      if (f == 0) first.assign(sil.data(), sil.data() + w * h);
      else CHECK_FALSE(std::equal(first.begin(), first.end(), sil.data()));  // the performer moves
    }
  }
}
