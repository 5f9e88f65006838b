#pragma once
// Views over caller-owned image buffers (no copy, no allocation), and a small
// owning image for buffers sized once at start-up.

#include <cstddef>
#include <cstdint>
#include <vector>

namespace hullcap {

// A 2D view; stride is in elements (T), rows may be padded.
template <class T>
struct ImageView {
  T* data = nullptr;
  int width = 0;
  int height = 0;
  std::ptrdiff_t stride = 0;

  T* row(int y) const { return data + static_cast<std::ptrdiff_t>(y) * stride; }
  T& at(int x, int y) const { return row(y)[x]; }
  bool empty() const { return data == nullptr || width <= 0 || height <= 0; }
};

// A YUYV 4:2:2 frame as cameras deliver it: per pair of pixels the bytes
// Y0 U Y1 V. width is in pixels (even); stride_bytes >= 2 * width.
struct YuyvView {
  const std::uint8_t* data = nullptr;
  int width = 0;
  int height = 0;
  std::ptrdiff_t stride_bytes = 0;

  const std::uint8_t* row(int y) const { return data + static_cast<std::ptrdiff_t>(y) * stride_bytes; }
};

// Silhouette masks: 0 = background, 255 = foreground (PNG-friendly), 128 =
// a background hole that the post-processing filled, 1 = doubtful
// background. Anything above kDoubtful is foreground to the carving
// (is_foreground()). The fit casts no viewing ray through a filled hole: it
// is either a body part the colour of the background or a real gap (between
// an arm and the trunk), and a ray there would pull the model into the gap
// (docs/fitting.md, "Filled holes cast no rays").
// Doubtful background: a pixel that differs from the background model but
// was made background by the shadow rule or removed as a speck. It is
// background to the carving and casts no ray, but the fit's
// model-inside-the-silhouettes term does not count it as background: a
// skin-coloured forearm against the beige floor passes the shadow rule
// (docs/fitting.md, eleventh session, "Doubtful background").
using MaskView = ImageView<std::uint8_t>;
using ConstMaskView = ImageView<const std::uint8_t>;
constexpr std::uint8_t kForeground = 255;
constexpr std::uint8_t kFilledHole = 128;
constexpr std::uint8_t kDoubtful = 1;
constexpr std::uint8_t kBackground = 0;
constexpr bool is_foreground(std::uint8_t mask_value) { return mask_value > kDoubtful; }

// Owning image, allocated once (constructor / reset), never per frame.
template <class T>
class Image {
 public:
  Image() = default;
  Image(int width, int height, T fill = T{}) { reset(width, height, fill); }
  void reset(int width, int height, T fill = T{}) {
    width_ = width;
    height_ = height;
    pixels_.assign(static_cast<std::size_t>(width) * static_cast<std::size_t>(height), fill);
  }
  int width() const { return width_; }
  int height() const { return height_; }
  T* data() { return pixels_.data(); }
  const T* data() const { return pixels_.data(); }
  T& at(int x, int y) { return pixels_[static_cast<std::size_t>(y) * width_ + x]; }
  const T& at(int x, int y) const { return pixels_[static_cast<std::size_t>(y) * width_ + x]; }
  ImageView<T> view() { return {pixels_.data(), width_, height_, width_}; }
  ImageView<const T> view() const { return {pixels_.data(), width_, height_, width_}; }

 private:
  std::vector<T> pixels_;
  int width_ = 0;
  int height_ = 0;
};

}  // namespace hullcap
