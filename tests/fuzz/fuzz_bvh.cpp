// Fuzzes the BVH reader (core/bvh.hpp). Properties: no crash; an accepted
// clip is self-consistent and forward kinematics runs on its frames.
#include <cstdint>
#include <cstdlib>
#include <string_view>
#include <vector>

#include "hullcap/core/bvh.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto clip = hullcap::bvh::parse_bvh(text, "fuzz.bvh");
  if (!clip) return 0;
  if (clip->values.size() != static_cast<size_t>(clip->frame_count) * static_cast<size_t>(clip->channel_count))
    std::abort();
  std::vector<Eigen::Isometry3d> world;
  if (clip->frame_count > 0) {
    hullcap::bvh::bvh_forward_kinematics(*clip, 0, world);
    hullcap::bvh::bvh_forward_kinematics(*clip, clip->frame_count - 1, world);
  }
  (void)hullcap::bvh::format_bvh(*clip);
  return 0;
}
