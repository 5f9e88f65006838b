// MJPEG decoding (hal/mjpeg.hpp, used by the V4L2 backend for MJPEG
// cameras) without a kernel driver: JPEGs encoded here with libjpeg-turbo's
// own encoder from known YUV planes are decoded back to YUYV at the
// negotiated size and compared; webcam-style MJPEG without Huffman tables;
// progressive; corrupt, truncated, foreign-size and non-JPEG frames give a
// clear reason and no crash; the replay backend plays a folder of JPEG
// frames through the same decoder and counts a corrupt one as an error.
// (MJPEG from a real driver cannot run here or on the emulated board:
// vivid offers no MJPEG format.)
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/mjpeg.hpp"

#if __has_include(<turbojpeg.h>)
#include <turbojpeg.h>
#define HAVE_TJ_ENCODER 1
#endif

using namespace hullcap;

#if defined(HAVE_TJ_ENCODER)
namespace {

constexpr int kW = 64, kH = 48;

// A smooth YUYV test picture (JPEG-friendly) with a frame-dependent level.
std::vector<std::uint8_t> picture(int w, int h, int level) {
  std::vector<std::uint8_t> px(std::size_t(w) * 2 * h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; x += 2) {
      std::uint8_t* p = px.data() + (std::size_t(y) * w + x) * 2;
      p[0] = std::uint8_t(level + (x * 80) / w + (y * 40) / h);
      p[1] = std::uint8_t(90 + (y / 2 * 2) * 60 / h);  // chroma constant over row pairs: exact in 4:2:0
      p[2] = std::uint8_t(level + ((x + 1) * 80) / w + (y * 40) / h);
      p[3] = std::uint8_t(170 - (y / 2 * 2) * 50 / h);
    }
  return px;
}

// Encodes a YUYV picture as a JPEG with the given chroma subsampling, from
// YUV planes (no RGB step), with libjpeg-turbo's encoder.
std::vector<std::uint8_t> encode(const std::vector<std::uint8_t>& yuyv, int w, int h, int subsamp, int flags = 0,
                                 int quality = 95) {
  const int cw = subsamp == TJSAMP_GRAY ? 0 : tjPlaneWidth(1, w, subsamp);
  const int ch = subsamp == TJSAMP_GRAY ? 0 : tjPlaneHeight(1, h, subsamp);
  std::vector<std::uint8_t> yp(std::size_t(w) * h), up(std::size_t(cw) * ch + 1), vp(std::size_t(cw) * ch + 1);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) yp[std::size_t(y) * w + x] = yuyv[(std::size_t(y) * w + x) * 2];
  for (int cy = 0; cy < ch; ++cy)
    for (int cx = 0; cx < cw; ++cx) {
      const int y = subsamp == TJSAMP_420 ? cy * 2 : cy;
      const int x = subsamp == TJSAMP_444 ? cx : cx * 2;
      const std::size_t pair = (std::size_t(y) * w + (x & ~1)) * 2;
      up[std::size_t(cy) * cw + cx] = yuyv[pair + 1];
      vp[std::size_t(cy) * cw + cx] = yuyv[pair + 3];
    }
  const unsigned char* planes[3] = {yp.data(), up.data(), vp.data()};
  int strides[3] = {w, cw, cw};
  tjhandle tj = tjInitCompress();
  REQUIRE(tj);
  unsigned char* out = nullptr;
  unsigned long size = 0;
  int rc = tjCompressFromYUVPlanes(tj, planes, w, strides, h, subsamp, &out, &size, quality, flags);
  INFO((rc ? tjGetErrorStr2(tj) : ""));
  REQUIRE(rc == 0);
  std::vector<std::uint8_t> jpeg(out, out + size);
  tjFree(out);
  tjDestroy(tj);
  return jpeg;
}

struct Diff {
  double mean_y, mean_c;
  int max_y, max_c;
};
Diff compare(const std::vector<std::uint8_t>& a, const std::vector<std::uint8_t>& b) {
  REQUIRE(a.size() == b.size());
  double sy = 0, sc = 0;
  int my = 0, mc = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    int d = std::abs(int(a[i]) - int(b[i]));
    if (i % 2 == 0) {
      sy += d;
      my = std::max(my, d);
    } else {
      sc += d;
      mc = std::max(mc, d);
    }
  }
  return {sy / double(a.size() / 2), sc / double(a.size() / 2), my, mc};
}

// A length that cuts the JPEG halfway through its entropy-coded data.
std::size_t cut_in_scan(const std::vector<std::uint8_t>& jpeg) {
  for (std::size_t i = 2; i + 1 < jpeg.size(); ++i)
    if (jpeg[i] == 0xFF && jpeg[i + 1] == 0xDA) return i + (jpeg.size() - i) / 2;
  FAIL("no start of scan");
  return 0;
}

// The JPEG without its DHT segments (as many webcams send MJPEG).
std::vector<std::uint8_t> strip_huffman_tables(const std::vector<std::uint8_t>& jpeg) {
  std::vector<std::uint8_t> out(jpeg.begin(), jpeg.begin() + 2);
  std::size_t i = 2;
  while (i + 4 <= jpeg.size()) {
    REQUIRE(jpeg[i] == 0xFF);
    const std::uint8_t marker = jpeg[i + 1];
    const std::size_t len = std::size_t(jpeg[i + 2]) << 8 | jpeg[i + 3];
    if (marker == 0xDA) {  // start of scan: the rest is entropy data
      out.insert(out.end(), jpeg.begin() + long(i), jpeg.end());
      return out;
    }
    if (marker != 0xC4) out.insert(out.end(), jpeg.begin() + long(i), jpeg.begin() + long(i + 2 + len));
    i += 2 + len;
  }
  FAIL("no start of scan");
  return out;
}

}  // namespace

TEST_CASE("mjpeg: JPEGs encoded from known YUV decode to the same YUYV (4:2:2, 4:2:0, 4:4:4, grey)") {
  REQUIRE(hal::mjpeg_decoder_available());
  hal::MjpegDecoder dec;
  REQUIRE(dec.init(kW, kH).ok());
  const auto src = picture(kW, kH, 40);
  std::vector<std::uint8_t> out(src.size());
  struct Case {
    int subsamp;
    const char* name;
  };
  for (auto c : {Case{TJSAMP_422, "4:2:2"}, Case{TJSAMP_420, "4:2:0"}, Case{TJSAMP_444, "4:4:4"}}) {
    auto jpeg = encode(src, kW, kH, c.subsamp);
    std::fill(out.begin(), out.end(), 0);
    REQUIRE(dec.decode(jpeg.data(), jpeg.size(), out.data(), kW * 2) == 0);
    CHECK(std::string(dec.last_error()).empty());
    Diff d = compare(src, out);
    INFO(c.name << ": " << jpeg.size() << " bytes, Y mean " << d.mean_y << " max " << d.max_y << ", UV mean "
                << d.mean_c << " max " << d.max_c);
    CHECK(d.mean_y < 1.0);  // quality 95: lossy, but close
    CHECK(d.max_y <= 6);
    CHECK(d.mean_c < 1.0);
    CHECK(d.max_c <= 6);
  }
  auto grey = encode(src, kW, kH, TJSAMP_GRAY);
  REQUIRE(dec.decode(grey.data(), grey.size(), out.data(), kW * 2) == 0);
  for (std::size_t i = 1; i < out.size(); i += 2) REQUIRE(out[i] == 128);
  std::vector<std::uint8_t> src_grey = src;
  for (std::size_t i = 1; i < src_grey.size(); i += 2) src_grey[i] = 128;
  CHECK(compare(src_grey, out).mean_y < 1.0);

  // A padded destination (stride > width*2) is honoured.
  auto jpeg = encode(src, kW, kH, TJSAMP_422);
  std::vector<std::uint8_t> padded(std::size_t(kW * 2 + 16) * kH, 0xEE);
  REQUIRE(dec.decode(jpeg.data(), jpeg.size(), padded.data(), kW * 2 + 16) == 0);
  REQUIRE(dec.decode(jpeg.data(), jpeg.size(), out.data(), kW * 2) == 0);
  for (int y = 0; y < kH; ++y) {
    CHECK(std::memcmp(padded.data() + std::size_t(y) * (kW * 2 + 16), out.data() + std::size_t(y) * kW * 2, kW * 2) == 0);
    CHECK(padded[std::size_t(y) * (kW * 2 + 16) + kW * 2] == 0xEE);  // the padding is untouched
  }
}

TEST_CASE("mjpeg: webcam frames without Huffman tables, progressive JPEG, odd sizes at 16-pixel blocks") {
  hal::MjpegDecoder dec;
  REQUIRE(dec.init(kW, kH).ok());
  const auto src = picture(kW, kH, 60);
  auto jpeg = encode(src, kW, kH, TJSAMP_422);
  std::vector<std::uint8_t> with_tables(src.size()), without(src.size());
  REQUIRE(dec.decode(jpeg.data(), jpeg.size(), with_tables.data(), kW * 2) == 0);
  auto bare = strip_huffman_tables(jpeg);
  REQUIRE(bare.size() < jpeg.size());  // the DHT segments are gone
  REQUIRE(dec.decode(bare.data(), bare.size(), without.data(), kW * 2) == 0);
  CHECK(without == with_tables);  // libjpeg-turbo's default tables are the encoder's standard ones

  auto progressive = encode(src, kW, kH, TJSAMP_422, TJFLAG_PROGRESSIVE);
  std::vector<std::uint8_t> out(src.size());
  REQUIRE(dec.decode(progressive.data(), progressive.size(), out.data(), kW * 2) == 0);
  CHECK(compare(src, out).mean_y < 1.0);

  // A size that is not a multiple of the MCU (640x480 is; 90x30 is not).
  hal::MjpegDecoder odd;
  REQUIRE(odd.init(90, 30).ok());
  const auto src_odd = picture(90, 30, 50);
  for (int subsamp : {TJSAMP_422, TJSAMP_420}) {
    auto j = encode(src_odd, 90, 30, subsamp);
    std::vector<std::uint8_t> o(src_odd.size());
    REQUIRE(odd.decode(j.data(), j.size(), o.data(), 180) == 0);
    CHECK(compare(src_odd, o).mean_y < 1.0);
  }
}

TEST_CASE("mjpeg: corrupt, truncated, foreign and non-JPEG frames are refused with the reason, never a crash") {
  hal::MjpegDecoder dec;
  std::vector<std::uint8_t> out(std::size_t(kW) * 2 * kH, 0);
  CHECK(dec.decode(out.data(), out.size(), out.data(), kW * 2) == -EINVAL);  // before init
  REQUIRE(dec.init(kW, kH).ok());
  const auto src = picture(kW, kH, 40);
  const auto jpeg = encode(src, kW, kH, TJSAMP_422);

  std::vector<std::uint8_t> not_jpeg(1000, 0x42);
  CHECK(dec.decode(not_jpeg.data(), not_jpeg.size(), out.data(), kW * 2) == -EBADMSG);
  CHECK(std::string(dec.last_error()) == "not a JPEG: starts with 42 42, not FF D8");
  CHECK(dec.decode(jpeg.data(), 0, out.data(), kW * 2) == -EBADMSG);
  CHECK(std::string(dec.last_error()) == "empty or tiny frame");

  auto other = encode(picture(32, 48, 40), 32, 48, TJSAMP_422);
  CHECK(dec.decode(other.data(), other.size(), out.data(), kW * 2) == -EBADMSG);
  CHECK(std::string(dec.last_error()) == "JPEG of another size: 32x48, expected 64x48");

  std::vector<std::uint8_t> garbage_header = {0xFF, 0xD8, 0xFF, 0x00, 0x12, 0x34, 0x56, 0x78, 0x9a};
  CHECK(dec.decode(garbage_header.data(), garbage_header.size(), out.data(), kW * 2) == -EBADMSG);
  CHECK(std::string(dec.last_error()) == "corrupt JPEG header: no frame header (SOF) before the data ends");
  std::vector<std::uint8_t> bad_dqt = {0xFF, 0xD8, 0xFF, 0xDB, 0x00, 0x43, 0x0F};  // table index 15
  bad_dqt.resize(80, 0x01);
  CHECK(dec.decode(bad_dqt.data(), bad_dqt.size(), out.data(), kW * 2) == -EBADMSG);
  INFO(dec.last_error());
  CHECK(std::string(dec.last_error()).rfind("corrupt JPEG header: Bogus DQT index 15", 0) == 0);
  // ... and the next good frame decodes (libjpeg-turbo 2.1 would otherwise
  // stay inside the broken header: see hal/src/mjpeg.cpp).
  REQUIRE(dec.decode(jpeg.data(), jpeg.size(), out.data(), kW * 2) == 0);

  // Every truncation is refused (libjpeg-turbo's "premature end" warning
  // stops the decode) and the output is never read past the end.
  int refused = 0;
  for (std::size_t n = 2; n < jpeg.size(); ++n) {
    std::vector<std::uint8_t> cut(jpeg.begin(), jpeg.begin() + long(n));  // exact size: ASan would see overreads
    if (dec.decode(cut.data(), cut.size(), out.data(), kW * 2) != 0) ++refused;
  }
  INFO("refused " << refused << " of " << jpeg.size() - 2 << " truncations; last: " << dec.last_error());
  CHECK(refused == int(jpeg.size()) - 2);

  // A frame cut inside its entropy data (a USB transfer cut short): the
  // reason names the corruption.
  std::vector<std::uint8_t> half(jpeg.begin(), jpeg.begin() + long(cut_in_scan(jpeg)));
  CHECK(dec.decode(half.data(), half.size(), out.data(), kW * 2) == -EBADMSG);
  CHECK(std::string(dec.last_error()).rfind("corrupt JPEG data: ", 0) == 0);

  // Byte flips anywhere: decoded or refused, no crash; the decoder still
  // works afterwards.
  int flipped_refused = 0;
  for (std::size_t pos = 2; pos < jpeg.size(); pos += 3) {
    auto bad = jpeg;
    bad[pos] = std::uint8_t(bad[pos] ^ 0x5A);
    if (dec.decode(bad.data(), bad.size(), out.data(), kW * 2) != 0) {
      ++flipped_refused;
      CHECK(std::string(dec.last_error()).size() > 5);
    }
  }
  CHECK(flipped_refused > 0);
  REQUIRE(dec.decode(jpeg.data(), jpeg.size(), out.data(), kW * 2) == 0);
  CHECK(compare(src, out).mean_y < 1.0);
  CHECK(std::string(dec.last_error()).empty());

  // 4:4:0 is refused by name.
  auto s440 = encode(src, kW, kH, TJSAMP_440);
  CHECK(dec.decode(s440.data(), s440.size(), out.data(), kW * 2) == -EBADMSG);
  CHECK(std::string(dec.last_error()) == "unsupported chroma subsampling: 4:4:0");
}

TEST_CASE("mjpeg: decoding allocates a bounded, constant amount per frame (libjpeg-turbo's pools)") {
  REQUIRE(alloc::hooks_installed());
  hal::MjpegDecoder dec;
  REQUIRE(dec.init(kW, kH).ok());
  const auto jpeg = encode(picture(kW, kH, 40), kW, kH, TJSAMP_422);
  std::vector<std::uint8_t> out(std::size_t(kW) * 2 * kH);
  REQUIRE(dec.decode(jpeg.data(), jpeg.size(), out.data(), kW * 2) == 0);
  alloc::Scope one;
  REQUIRE(dec.decode(jpeg.data(), jpeg.size(), out.data(), kW * 2) == 0);
  const auto per_frame = one.count();
  int failures = 0;
  alloc::Scope many;
  for (int i = 0; i < 100; ++i) failures += dec.decode(jpeg.data(), jpeg.size(), out.data(), kW * 2) != 0;
  const auto count = many.count();
  REQUIRE(failures == 0);
  // Our code allocates nothing; libjpeg-turbo's memory manager takes and
  // frees its pools with malloc for every image (documented in
  // docs/recording-and-replay.md). Assert it stays bounded and constant.
  INFO("MJPEG decode: " << per_frame << " malloc calls per frame inside libjpeg-turbo");
  CHECK(count == 100 * per_frame);
  CHECK(per_frame <= 32);
}

TEST_CASE("mjpeg: replay of a folder of JPEG frames decodes through the camera interface, a corrupt frame is counted") {
  const std::string dir = std::string(HULLCAP_TEST_TMP) + "/mjpeg_replay";
  REQUIRE(hal::make_directories(dir + "/cam0").ok());
  REQUIRE(hal::write_file_atomic(dir + "/recording.txt", "width 64\nheight 48\nfps 25\ncameras 1\n").ok());
  for (int i = 0; i < 4; ++i) {
    auto jpeg = encode(picture(kW, kH, 30 + 20 * i), kW, kH, TJSAMP_422);
    if (i == 2) jpeg.resize(cut_in_scan(jpeg));  // frame 2 arrived cut short
    char name[32];
    std::snprintf(name, sizeof name, "/cam0/%06d.jpg", i);
    REQUIRE(hal::write_file_atomic(dir + name, std::string(jpeg.begin(), jpeg.end())).ok());
  }
  hal::register_builtin_camera_backends();
  auto cam = hal::open_camera("replay:" + dir + "?camera=0&rate=fast");
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;
  (*cam)->validate(cfg);
  Status st = (*cam)->init(cfg);
  INFO((st.ok() ? "" : st.error().text()));
  REQUIRE(st.ok());
  REQUIRE((*cam)->start().ok());
  hal::CameraFrame f;
  std::vector<int> levels;
  for (int i = 0; i < 4; ++i) {
    int rc = (*cam)->dequeue(f, 0);
    if (i == 2) {
      CHECK(rc == -EIO);
      CHECK((*cam)->last_error().find("000002.jpg: corrupt JPEG data") != std::string::npos);
      continue;
    }
    REQUIRE(rc == 0);
    CHECK(f.image.width == kW);
    levels.push_back(f.image.row(0)[0]);
    (*cam)->requeue(f);
  }
  CHECK((*cam)->counters().errors == 1);
  CHECK((*cam)->counters().frames == 3);
  REQUIRE(levels.size() == 3);
  CHECK(levels[0] == Approx(30).margin(3));
  CHECK(levels[1] == Approx(50).margin(3));
  CHECK(levels[2] == Approx(90).margin(3));
  CHECK((*cam)->dequeue(f, 0) == -EPIPE);
}

#else
TEST_CASE("mjpeg: the decoder reports a clear error when hal has no libturbojpeg") {
  hal::MjpegDecoder dec;
  if (hal::mjpeg_decoder_available()) {
    WARN("libturbojpeg present in hal but <turbojpeg.h> not found by the test: encoder tests skipped");
    return;
  }
  Status st = dec.init(64, 48);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().reason.find("libturbojpeg") != std::string::npos);
}
#endif
