// Fuzzes the MJPEG-in-AVI (RIFF) indexer (hal/avi_mjpeg.hpp), the reader
// behind replay of .avi files. Properties: no crash; an accepted file has a
// sane size and rate, and every frame lies inside the data.
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "hullcap/hal/avi_mjpeg.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view bytes(reinterpret_cast<const char*>(data), size);
  auto index = hullcap::hal::index_avi_mjpeg(bytes, "fuzz.avi");
  if (!index) {
    if (index.error().source != "fuzz.avi" || index.error().reason.empty()) std::abort();
    return 0;
  }
  if (index->width <= 0 || index->height <= 0 || index->width % 2 || index->frames.empty()) std::abort();
  if (!(index->fps() > 0 && index->fps() <= 1000)) std::abort();
  if (index->frames.front().size == 0) std::abort();
  for (const auto& f : index->frames)
    if (f.offset > size || f.size > size - f.offset || f.size > index->largest_frame) std::abort();
  return 0;
}
