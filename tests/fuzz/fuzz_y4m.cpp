// Fuzzes the YUV4MPEG2 parser (hal/y4m.hpp), the reader behind replay of
// .y4m video files. Properties: no crash; an accepted file's index stays
// inside the data, frames are in order and do not overlap, and every frame
// converts to YUYV (the conversion reads exactly frame_bytes()).
#include <cstdint>
#include <cstdlib>
#include <string_view>
#include <vector>

#include "hullcap/hal/y4m.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view bytes(reinterpret_cast<const char*>(data), size);
  auto index = hullcap::hal::index_y4m(bytes, "fuzz.y4m");
  if (!index) {
    if (index.error().source != "fuzz.y4m" || index.error().reason.empty()) std::abort();
    return 0;
  }
  const auto& f = index->format;
  if (f.width <= 0 || f.height <= 0 || f.width % 2 || index->frame_offsets.empty()) std::abort();
  const std::uint64_t frame = f.frame_bytes();
  std::uint64_t previous_end = 0;
  for (std::uint64_t off : index->frame_offsets) {
    if (off < previous_end || off + frame > size) std::abort();
    previous_end = off + frame;
  }
  // Convert the first and the last frame (bounded work per input).
  std::vector<std::uint8_t> yuyv(std::size_t(f.width) * 2 * std::size_t(f.height));
  hullcap::hal::y4m_planar_to_yuyv(f, data + index->frame_offsets.front(), yuyv.data(), f.width * 2);
  hullcap::hal::y4m_planar_to_yuyv(f, data + index->frame_offsets.back(), yuyv.data(), f.width * 2);
  return 0;
}
