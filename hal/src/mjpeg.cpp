// MJPEG -> YUYV with libjpeg-turbo (hal/include/hullcap/hal/mjpeg.hpp).
// The JPEG's own YCbCr planes are decoded (no RGB round trip) and packed.
#include "hullcap/hal/mjpeg.hpp"

#include "planar_yuv.hpp"

#include <errno.h>

#include <cstdio>
#include <cstring>
#include <string>

#if defined(HULLCAP_HAVE_LIBTURBOJPEG)
#include <turbojpeg.h>
#endif

namespace hullcap::hal {

void MjpegDecoder::set_error(const char* what, const char* detail) {
  std::snprintf(error_, sizeof error_, "%s%s%s", what, detail && *detail ? ": " : "", detail ? detail : "");
}

#if defined(HULLCAP_HAVE_LIBTURBOJPEG)

bool mjpeg_decoder_available() { return true; }

// libjpeg-turbo 2.1's tjDecompressHeader3() returns from an error without
// aborting the decompressor, which stays "inside a header": every later
// frame then fails ("Bogus DQT index"). A fresh handle after any failure
// keeps one corrupt frame from spoiling the stream (tested). Error path
// only: the steady state keeps its handle.
void MjpegDecoder::reset_handle() {
  if (handle_) tjDestroy(static_cast<tjhandle>(handle_));
  handle_ = tjInitDecompress();
}

MjpegDecoder::~MjpegDecoder() {
  if (handle_) tjDestroy(static_cast<tjhandle>(handle_));
}

Status MjpegDecoder::init(int width, int height) {
  if (width <= 0 || height <= 0 || width % 2)
    return make_error("mjpeg", "", "bad frame size " + std::to_string(width) + "x" + std::to_string(height));
  width_ = width;
  height_ = height;
  planar_.assign(std::size_t(width) * std::size_t(height) * 3, 0);  // room for 4:4:4
  if (!handle_) handle_ = tjInitDecompress();
  if (!handle_) return make_error("mjpeg", "", std::string("tjInitDecompress failed: ") + tjGetErrorStr2(nullptr));
  error_[0] = 0;
  return {};
}

int MjpegDecoder::decode(const std::uint8_t* jpeg, std::size_t size, std::uint8_t* yuyv, std::ptrdiff_t stride) {
  if (!handle_) {
    set_error("decoder not initialized", nullptr);
    return -EINVAL;
  }
  auto tj = static_cast<tjhandle>(handle_);
  if (jpeg == nullptr || size < 4) {
    set_error("empty or tiny frame", nullptr);
    return -EBADMSG;
  }
  if (jpeg[0] != 0xFF || jpeg[1] != 0xD8) {
    char detail[48];
    std::snprintf(detail, sizeof detail, "starts with %02x %02x, not FF D8", jpeg[0], jpeg[1]);
    set_error("not a JPEG", detail);
    return -EBADMSG;
  }
  int w = 0, h = 0, subsamp = 0, colorspace = 0;
  if (tjDecompressHeader3(tj, jpeg, static_cast<unsigned long>(size), &w, &h, &subsamp, &colorspace) != 0) {
    set_error("corrupt JPEG header", tjGetErrorStr2(tj));
    reset_handle();
    return -EBADMSG;
  }
  if (w <= 0 || h <= 0) {  // tables only, or the data ended before a frame header
    set_error("corrupt JPEG header", "no frame header (SOF) before the data ends");
    reset_handle();
    return -EBADMSG;
  }
  if (w != width_ || h != height_) {
    char detail[64];
    std::snprintf(detail, sizeof detail, "%dx%d, expected %dx%d", w, h, width_, height_);
    set_error("JPEG of another size", detail);
    return -EBADMSG;
  }
  if (subsamp != TJSAMP_422 && subsamp != TJSAMP_420 && subsamp != TJSAMP_444 && subsamp != TJSAMP_GRAY) {
    set_error("unsupported chroma subsampling", subsamp == TJSAMP_440 ? "4:4:0" : subsamp == TJSAMP_411 ? "4:1:1" : "?");
    return -EBADMSG;
  }
  if (colorspace != TJCS_YCbCr && colorspace != TJCS_GRAY) {
    set_error("unsupported JPEG colour space", colorspace == TJCS_RGB ? "RGB" : colorspace == TJCS_CMYK ? "CMYK" : "YCCK");
    return -EBADMSG;
  }
  const int cw = subsamp == TJSAMP_GRAY ? 0 : tjPlaneWidth(1, w, subsamp);
  const int ch = subsamp == TJSAMP_GRAY ? 0 : tjPlaneHeight(1, h, subsamp);
  unsigned char* planes[3] = {planar_.data(), planar_.data() + std::size_t(w) * h,
                              planar_.data() + std::size_t(w) * h + std::size_t(cw) * ch};
  int strides[3] = {w, cw, cw};
  // Warnings (truncated or corrupt entropy data) stop the decode: such a
  // frame is refused (see the header).
  if (tjDecompressToYUVPlanes(tj, jpeg, static_cast<unsigned long>(size), planes, w, strides, h,
                              TJFLAG_STOPONWARNING) != 0) {
    set_error(tjGetErrorCode(tj) == TJERR_WARNING ? "corrupt JPEG data" : "JPEG decode failed", tjGetErrorStr2(tj));
    reset_handle();
    return -EBADMSG;
  }
  const detail::PlanarChroma chroma = subsamp == TJSAMP_GRAY  ? detail::PlanarChroma::kMono
                                      : subsamp == TJSAMP_420 ? detail::PlanarChroma::k420
                                      : subsamp == TJSAMP_444 ? detail::PlanarChroma::k444
                                                              : detail::PlanarChroma::k422;
  detail::planar_to_yuyv(chroma, planes[0], planes[1], planes[2], w, h, cw, yuyv, stride);
  error_[0] = 0;
  return 0;
}

#else  // built without libturbojpeg

bool mjpeg_decoder_available() { return false; }
MjpegDecoder::~MjpegDecoder() = default;
Status MjpegDecoder::init(int, int) {
  set_error("hal was built without libturbojpeg", nullptr);
  return make_error("mjpeg", "", "hal was built without libturbojpeg (tools/setup/packages.txt: libturbojpeg0-dev)");
}
void MjpegDecoder::reset_handle() {}
int MjpegDecoder::decode(const std::uint8_t*, std::size_t, std::uint8_t*, std::ptrdiff_t) {
  set_error("hal was built without libturbojpeg", nullptr);
  return -ENOTSUP;
}

#endif

}  // namespace hullcap::hal
