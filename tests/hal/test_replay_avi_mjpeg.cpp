// MJPEG-in-AVI video files (hal/avi_mjpeg.hpp) and their replay
// (replay:FILE.avi, DIR/camK.avi): files written by OpenCV's own MJPEG AVI
// writer and by FFmpeg's AVI muxer (through OpenCV) are read frame for frame
// (and FFmpeg agrees on the frame count); replay pacing, end, loop, flash
// sync; hand-built files for the RIFF details (OpenDML AVIX, LIST rec, JUNK,
// other streams, dropped frames) and for malformed files (each error line
// asserted, every truncation refused); a corrupt JPEG inside a good file is
// counted and named during replay.
#include <catch2/catch.hpp>

#include <cerrno>
#include <cstring>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include "hullcap/hal/avi_mjpeg.hpp"
#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/file_io.hpp"

using namespace hullcap;

namespace {

constexpr int kW = 64, kH = 48;

std::string tmp(const std::string& name) { return std::string(HULLCAP_TEST_TMP) + "/" + name; }

// ---- a small RIFF builder for hand-made files --------------------------------
std::string u32(std::uint32_t v) {
  std::string s(4, '\0');
  for (int i = 0; i < 4; ++i) s[std::size_t(i)] = char((v >> (8 * i)) & 0xFF);
  return s;
}
std::string u16(std::uint16_t v) { return u32(v).substr(0, 2); }
std::string chunk(const std::string& id, const std::string& data) {
  std::string c = id + u32(std::uint32_t(data.size())) + data;
  if (data.size() % 2) c += '\0';
  return c;
}
std::string list(const std::string& type, const std::string& body) { return chunk("LIST", type + body); }
std::string riff(const std::string& form, const std::string& body) {
  return "RIFF" + u32(std::uint32_t(4 + body.size())) + form + body;
}
std::string avih(int w, int h) {
  std::string b = u32(40000) + std::string(28, '\0') + u32(std::uint32_t(w)) + u32(std::uint32_t(h)) + std::string(16, '\0');
  return chunk("avih", b);
}
std::string strh(const std::string& type, const std::string& handler, std::uint32_t scale, std::uint32_t rate) {
  std::string b = type + handler + std::string(12, '\0') + u32(scale) + u32(rate) + std::string(28, '\0');  // 56 bytes
  return chunk("strh", b);
}
std::string strf(int w, int h, const std::string& codec) {
  std::string b = u32(40) + u32(std::uint32_t(w)) + u32(std::uint32_t(h)) + u16(1) + u16(24) + codec + std::string(20, '\0');
  return chunk("strf", b);
}
std::string video_headers(int w = kW, int h = kH, const std::string& codec = "MJPG", std::uint32_t rate = 25) {
  return list("hdrl", avih(w, h) + list("strl", strh("vids", codec, 1, rate) + strf(w, h, codec)));
}
std::string jpeg_frame(int level, int w = kW, int h = kH) {
  std::vector<std::uint8_t> out;
  cv::imencode(".jpg", cv::Mat(h, w, CV_8UC3, cv::Scalar(level, level, level)), out, {cv::IMWRITE_JPEG_QUALITY, 95});
  return std::string(out.begin(), out.end());
}
std::string avi(const std::vector<std::string>& frames, const std::string& headers = video_headers()) {
  std::string movi;
  for (const auto& f : frames) movi += chunk("00dc", f);
  return riff("AVI ", headers + list("movi", movi));
}

std::vector<int> levels_of(const std::string& path, int expected_frames) {
  hal::AviMjpegFile f;
  Status st = f.open(path);
  INFO((st.ok() ? "" : st.error().text()));
  REQUIRE(st.ok());
  REQUIRE(f.frame_count() == expected_frames);
  std::vector<std::uint8_t> px(std::size_t(kW) * 2 * kH);
  std::vector<int> levels;
  for (int i = 0; i < f.frame_count(); ++i) {
    Status r = f.read_frame_yuyv(i, px.data(), kW * 2);
    INFO((r.ok() ? "" : r.error().text()));
    REQUIRE(r.ok());
    levels.push_back(px[std::size_t(kW) * kH]);  // Y of a middle pixel
    CHECK(std::abs(int(px[std::size_t(kW) * kH + 1]) - 128) <= 2);  // grey: neutral chroma
  }
  return levels;
}

std::unique_ptr<hal::CameraSource> open_started(const std::string& spec) {
  hal::register_builtin_camera_backends();
  auto cam = hal::open_camera(spec);
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;
  (*cam)->validate(cfg);
  Status st = (*cam)->init(cfg);
  INFO(spec << ": " << (st.ok() ? "" : st.error().text()));
  REQUIRE(st.ok());
  REQUIRE((*cam)->start().ok());
  return std::move(cam.value());
}

}  // namespace

TEST_CASE("avi: files from OpenCV's MJPEG writer and FFmpeg's AVI muxer are read frame for frame") {
  struct Writer {
    int api;
    const char* name;
  };
  int checked = 0;
  for (auto w : {Writer{cv::CAP_OPENCV_MJPEG, "opencv"}, Writer{cv::CAP_FFMPEG, "ffmpeg"}}) {
    const std::string path = tmp(std::string("avi_from_") + w.name + ".avi");
    cv::VideoWriter writer;
    if (!writer.open(path, w.api, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 25.0, cv::Size(kW, kH))) {
      WARN("OpenCV cannot write MJPEG AVI with the " << w.name << " backend here");
      continue;
    }
    for (int i = 0; i < 6; ++i) writer.write(cv::Mat(kH, kW, CV_8UC3, cv::Scalar::all(40 + 30 * i)));
    writer.release();
    INFO(w.name);
    auto levels = levels_of(path, 6);
    for (int i = 0; i < 6; ++i) CHECK(std::abs(levels[std::size_t(i)] - (40 + 30 * i)) <= 3);  // JPEG's full-range Y
    hal::AviMjpegFile f;
    REQUIRE(f.open(path).ok());
    CHECK(f.index().width == kW);
    CHECK(f.index().height == kH);
    CHECK(f.index().fps() == Approx(25.0));
    cv::VideoCapture cap;
    if (cap.open(path, cv::CAP_FFMPEG)) {  // an independent reader agrees on the frames
      int n = 0;
      cv::Mat m;
      while (cap.read(m)) ++n;
      CHECK(n == 6);
    }
    ++checked;
  }
  CHECK(checked >= 1);
}

TEST_CASE("replay of an .avi: fast and native pacing, end, loop, DIR/camK.avi, flash sync") {
  std::vector<std::string> frames;
  for (int i = 0; i < 6; ++i) frames.push_back(jpeg_frame(40 + i % 2 + (i >= 3 ? 100 : 0)));  // flash at frame 3
  const std::string path = tmp("avi_replay.avi");
  REQUIRE(hal::write_file_atomic(path, avi(frames)).ok());
  auto cam = open_started("replay:" + path + "?rate=fast");
  CHECK(cam->config().width == kW);
  CHECK(cam->config().fps == Approx(25.0));
  hal::CameraFrame f;
  std::int64_t t0 = 0;
  for (int i = 0; i < 6; ++i) {
    REQUIRE(cam->dequeue(f, 100) == 0);
    if (i == 0) t0 = f.timestamp_ns;
    CHECK(f.timestamp_ns - t0 == i * 40'000'000LL);
    CHECK(std::abs(int(f.image.row(kH / 2)[0]) - (40 + i % 2 + (i >= 3 ? 100 : 0))) <= 3);
    cam->requeue(f);
  }
  CHECK(cam->dequeue(f, 100) == -EPIPE);
  CHECK(cam->state() == hal::CameraState::kEnded);

  const std::string dir = tmp("avi_replay_dir");
  REQUIRE(hal::make_directories(dir).ok());
  REQUIRE(hal::write_file_atomic(dir + "/cam0.avi", avi(frames)).ok());
  auto synced = open_started("replay:" + dir + "?camera=0&rate=fast&sync=flash&loop=1");
  REQUIRE(synced->dequeue(f, 0) == 0);
  CHECK(f.image.row(kH / 2)[0] > 130);  // starts at the flash frame
  for (int i = 0; i < 2; ++i) REQUIRE(synced->dequeue(f, 0) == 0);
  REQUIRE(synced->dequeue(f, 0) == 0);  // looped back to the flash frame, not frame 0
  CHECK(f.image.row(kH / 2)[0] > 130);

  const std::string slow = tmp("avi_replay_2fps.avi");
  REQUIRE(hal::write_file_atomic(slow, avi(frames, video_headers(kW, kH, "MJPG", 2))).ok());
  auto paced = open_started("replay:" + slow);
  REQUIRE(paced->dequeue(f, 100) == 0);
  CHECK(paced->dequeue(f, 0) == -ETIMEDOUT);
  REQUIRE(paced->dequeue(f, 2000) == 0);
}

TEST_CASE("avi: OpenDML continuation, LIST rec, JUNK, other streams and dropped frames") {
  const std::string f0 = jpeg_frame(50), f1 = jpeg_frame(90), f2 = jpeg_frame(130), f3 = jpeg_frame(170);
  // An audio stream first, so the video frames are '01dc'.
  const std::string headers =
      list("hdrl", avih(kW, kH) + list("strl", strh("auds", std::string(4, '\0'), 1, 8000) + chunk("strf", std::string(16, '\0'))) +
                       list("strl", strh("vids", "MJPG", 1, 25) + strf(kW, kH, "MJPG")) + chunk("JUNK", std::string(9, 'j')));
  const std::string movi1 = list("movi", chunk("01dc", f0) + chunk("00wb", "audio") + list("rec ", chunk("01dc", f1)) +
                                             chunk("01dc", "") + chunk("JUNK", "x"));
  const std::string movi2 = list("movi", chunk("01dc", f2) + chunk("01dc", f3));
  const std::string file = riff("AVI ", headers + movi1 + chunk("idx1", std::string(16, '\0'))) + riff("AVIX", movi2);
  const std::string path = tmp("avi_odml.avi");
  REQUIRE(hal::write_file_atomic(path, file).ok());
  auto levels = levels_of(path, 5);
  CHECK(levels == std::vector<int>{levels[0], levels[1], levels[1], levels[3], levels[4]});  // frame 2 dropped: repeats 1
  CHECK(std::abs(levels[0] - 50) <= 3);
  CHECK(std::abs(levels[3] - 130) <= 3);
  CHECK(std::abs(levels[4] - 170) <= 3);
  auto index = hal::index_avi_mjpeg(file, "mem.avi");
  REQUIRE(index.ok());
  CHECK(index->frames[2].size == 0);
}

TEST_CASE("avi: malformed files are errors naming the file, the chunk or byte, and the reason") {
  const std::string jpeg = jpeg_frame(80);
  const std::string good = avi({jpeg, jpeg});
  struct Bad {
    std::string bytes;
    std::string where_and_reason;
  };
  const std::string hdr = video_headers();
  const std::vector<Bad> cases = {
      {"", "byte 0: truncated RIFF header"},
      {"YUV4MPEG2 W4", "byte 0: not a RIFF file (starts with 'YUV4')"},
      {riff("WAVE", ""), "byte 8: RIFF form 'WAVE' is not AVI"},
      {good.substr(0, good.size() - 10), "byte 0: RIFF size " + std::to_string(good.size() - 8) +
                                            " runs past the end of the file (" + std::to_string(good.size() - 10) +
                                            " bytes): truncated"},
      {riff("AVI ", hdr + "LIST" + u32(5000) + "movi"), "chunk 'LIST' at byte " + std::to_string(12 + hdr.size()) +
                                                        ": size 5000 runs past the end of its list at byte " +
                                                        std::to_string(12 + hdr.size() + 12) + " (truncated file?)"},
      {riff("AVI ", list("hdrl", avih(kW, kH)) + list("movi", chunk("00dc", jpeg))),
       "chunk 'LIST' at byte 88: movi before a video stream header"},
      {riff("AVI ", list("hdrl", avih(kW, kH))), "header: no video stream (no strh of type 'vids')"},
      {avi({jpeg}, video_headers(kW, kH, "H264")), "chunk 'strf' at byte 164: video codec 'H264' is not MJPEG"},
      {avi({jpeg}, video_headers(63, kH)), "chunk 'strf' at byte 164: odd width 63 (YUYV needs an even width)"},
      {avi({jpeg}, list("hdrl", chunk("avih", std::string(56, '\0')) +
                                    list("strl", strh("vids", "MJPG", 1, 0) + strf(kW, kH, "MJPG")))),
       "chunk 'strh' at byte 100: no frame rate"},
      {avi({}), "movi: no video frames"},
      {avi({"", jpeg}), "frame 0: the first frame is a dropped (empty) frame"},
      {riff("AVI ", hdr + list("movi", chunk("00db", std::string(10, 'r')))), "chunk '00db' at byte 224: uncompressed video frames are not supported"},
      {good + "junk", "byte " + std::to_string(good.size()) + ": truncated: 4 bytes after the last RIFF chunk"},
      {good + "JUNKJUNKJUNK", "byte " + std::to_string(good.size()) + ": unexpected 'JUNK' after the RIFF chunk"},
  };
  for (const auto& c : cases) {
    auto r = hal::index_avi_mjpeg(c.bytes, "bad.avi");
    INFO("expected: " << c.where_and_reason);
    REQUIRE_FALSE(r.ok());
    INFO("got: " << r.error().text());
    CHECK(r.error().text().find("bad.avi:" + c.where_and_reason) == 0);
  }
  // Every truncation of a good file is refused (the RIFF size says how long it is).
  int refused = 0;
  for (std::size_t n = 0; n < good.size(); ++n) refused += !hal::index_avi_mjpeg(std::string_view(good).substr(0, n), "cut.avi").ok();
  CHECK(refused == int(good.size()));
  // Byte flips in the headers: an error or a consistent index, never a crash.
  for (std::size_t pos = 0; pos < 240 && pos < good.size(); ++pos) {
    std::string m = good;
    m[pos] = char(m[pos] ^ 0x41);
    auto r = hal::index_avi_mjpeg(m, "flip.avi");
    if (r.ok())
      for (const auto& fr : r->frames) CHECK(fr.offset + fr.size <= m.size());
  }
}

TEST_CASE("replay of an .avi with a corrupt JPEG inside: the frame is counted and named, the next one plays") {
  std::string bad = jpeg_frame(100);
  for (std::size_t i = bad.size() / 2; i < bad.size() - 2; ++i) bad[i] = char(0xFF);  // entropy data destroyed
  const std::string path = tmp("avi_corrupt_frame.avi");
  REQUIRE(hal::write_file_atomic(path, avi({jpeg_frame(60), bad, jpeg_frame(140)})).ok());
  auto cam = open_started("replay:" + path + "?rate=fast");
  hal::CameraFrame f;
  REQUIRE(cam->dequeue(f, 0) == 0);
  CHECK(cam->dequeue(f, 0) == -EIO);
  CHECK(cam->counters().errors == 1);
  INFO(cam->last_error());
  CHECK(cam->last_error().rfind(path + ":frame 1 at byte ", 0) == 0);
  CHECK(cam->last_error().find(": corrupt JPEG") != std::string::npos);
  REQUIRE(cam->dequeue(f, 0) == 0);
  CHECK(std::abs(int(f.image.row(kH / 2)[0]) - 140) <= 3);
  CHECK(cam->dequeue(f, 0) == -EPIPE);
}
