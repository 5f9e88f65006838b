#pragma once
// Planar Y'CbCr (what y4m files and JPEG decoders hold) to packed YUYV
// 4:2:2, the box's frame format. Internal to hal.
#include <cstddef>
#include <cstdint>

namespace hullcap::hal::detail {

enum class PlanarChroma { kMono, k420, k422, k444 };

// Planes y (stride width), u and v (stride chroma_stride; rows halved for
// 4:2:0). 4:4:4 chroma is averaged over each pixel pair; mono gets neutral
// chroma (128).
inline void planar_to_yuyv(PlanarChroma chroma, const std::uint8_t* y_plane, const std::uint8_t* u_plane,
                           const std::uint8_t* v_plane, int width, int height, int chroma_stride,
                           std::uint8_t* yuyv, std::ptrdiff_t stride) {
  const int w = width;
  for (int y = 0; y < height; ++y) {
    const std::uint8_t* yr = y_plane + std::size_t(y) * w;
    std::uint8_t* o = yuyv + std::ptrdiff_t(y) * stride;
    if (chroma == PlanarChroma::kMono) {
      for (int x = 0; x + 1 < w; x += 2) {
        o[2 * x] = yr[x];
        o[2 * x + 1] = 128;
        o[2 * x + 2] = yr[x + 1];
        o[2 * x + 3] = 128;
      }
      continue;
    }
    const int cy = chroma == PlanarChroma::k420 ? y / 2 : y;
    const std::uint8_t* ur = u_plane + std::size_t(cy) * chroma_stride;
    const std::uint8_t* vr = v_plane + std::size_t(cy) * chroma_stride;
    if (chroma == PlanarChroma::k444) {
      for (int x = 0; x + 1 < w; x += 2) {
        o[2 * x] = yr[x];
        o[2 * x + 1] = std::uint8_t((ur[x] + ur[x + 1] + 1) / 2);
        o[2 * x + 2] = yr[x + 1];
        o[2 * x + 3] = std::uint8_t((vr[x] + vr[x + 1] + 1) / 2);
      }
    } else {
      for (int x = 0; x + 1 < w; x += 2) {
        o[2 * x] = yr[x];
        o[2 * x + 1] = ur[x / 2];
        o[2 * x + 2] = yr[x + 1];
        o[2 * x + 3] = vr[x / 2];
      }
    }
  }
}

}  // namespace hullcap::hal::detail
