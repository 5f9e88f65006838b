#pragma once
// MJPEG frame decoding (libjpeg-turbo's TurboJPEG API) to YUYV 4:2:2, as
// the V4L2 backend does for cameras that stream MJPEG. Factored out of
// camera_v4l2.cpp so that it runs, and is tested, without a kernel driver
// (tests/hal/test_mjpeg_decode.cpp feeds it JPEGs encoded in the test).
//
//   hal::MjpegDecoder dec;
//   if (auto st = dec.init(640, 480); !st.ok()) ...   // buffers sized once
//   int rc = dec.decode(jpeg, size, yuyv, 640 * 2);    // 0, or -EBADMSG / -EINVAL
//   if (rc != 0) log(dec.last_error());                  // "corrupt JPEG: ..." (no allocation)
//
// Accepted: baseline or progressive JPEG of exactly the size given to
// init(), chroma 4:2:2 (webcams), 4:2:0 (chroma repeated on both rows),
// 4:4:4 (averaged over the pixel pair) or grey (neutral chroma), and
// webcam MJPEG without Huffman tables (libjpeg-turbo supplies the standard
// ones). Refused, with the reason in last_error(): not a JPEG, another size,
// other subsamplings (4:4:0, 4:1:1), and corrupt data. libjpeg-turbo's
// warnings (premature end of data, corrupt entropy data: the rest of the
// picture would be grey) count as corrupt: the frame is refused, because a
// half-grey frame would carve phantoms.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "hullcap/core/result.hpp"

namespace hullcap::hal {

// False when hal was built without libturbojpeg (then init() fails).
bool mjpeg_decoder_available();

class MjpegDecoder {
 public:
  MjpegDecoder() = default;
  ~MjpegDecoder();
  MjpegDecoder(const MjpegDecoder&) = delete;
  MjpegDecoder& operator=(const MjpegDecoder&) = delete;

  // Sizes the planar scratch buffer and creates the decompressor.
  Status init(int width, int height);
  // Decodes one JPEG into YUYV (stride in bytes, at least width*2).
  // 0 on success; -EBADMSG for data that is not a usable JPEG of the
  // configured size, -EINVAL before init(). No allocation.
  int decode(const std::uint8_t* jpeg, std::size_t size, std::uint8_t* yuyv, std::ptrdiff_t yuyv_stride);
  // Why the last decode failed ("" after a success).
  const char* last_error() const { return error_; }

  int width() const { return width_; }
  int height() const { return height_; }

 private:
  void set_error(const char* what, const char* detail);
  void reset_handle();
  void* handle_ = nullptr;  // tjhandle
  int width_ = 0, height_ = 0;
  std::vector<std::uint8_t> planar_;
  char error_[160] = {};
};

}  // namespace hullcap::hal
