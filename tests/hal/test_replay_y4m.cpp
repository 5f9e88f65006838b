// YUV4MPEG2 video files (hal/y4m.hpp) and their replay backend
// (replay:FILE.y4m, replay:DIR?camera=K with DIR/camK.y4m): lossless
// round trip, the header other tools expect, FFmpeg (through OpenCV's
// videoio) reading our files, FFmpeg's header form read by us, pacing, loop, end,
// light-flash sync, strict errors on malformed files (a table, every
// truncation, byte flips), a file that shrinks during replay, and no
// allocation per replayed frame.
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/y4m.hpp"

using namespace hullcap;

namespace {

std::string tmp(const std::string& name) { return std::string(HULLCAP_TEST_TMP) + "/" + name; }

bool exists(const std::string& path) {
  struct stat st{};
  return ::stat(path.c_str(), &st) == 0;
}

// Frame i of a W x H YUYV test video: a smooth gradient (so that other
// readers' chroma interpolation does not matter), the frame number in the
// first U byte, luminance raised by `flash_add` from frame `flash` on.
std::vector<std::uint8_t> test_frame(int w, int h, int i, int flash = 1 << 30, int flash_add = 100) {
  std::vector<std::uint8_t> px(std::size_t(w) * 2 * std::size_t(h));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; x += 2) {
      std::uint8_t* p = px.data() + std::size_t(y) * w * 2 + std::size_t(x) * 2;
      int luma = 40 + (x + y) * 60 / (w + h) + i % 3 + (i >= flash ? flash_add : 0);
      p[0] = std::uint8_t(luma);
      p[1] = std::uint8_t(100 + x * 40 / w);
      p[2] = std::uint8_t(luma + 1);
      p[3] = std::uint8_t(150 - y * 40 / h);
    }
  px[1] = std::uint8_t(i);
  return px;
}

std::string write_video(const std::string& path, int w, int h, int frames, int fps_num = 25, int fps_den = 1,
                        int flash = 1 << 30) {
  hal::Y4mWriter writer;
  REQUIRE(writer.open(path, w, h, fps_num, fps_den).ok());
  for (int i = 0; i < frames; ++i) {
    auto px = test_frame(w, h, i, flash);
    REQUIRE(writer.write_frame(YuyvView{px.data(), w, h, w * 2}).ok());
  }
  REQUIRE(writer.finish().ok());
  return path;
}

std::string read_bytes(const std::string& path) {
  auto r = hal::read_file(path);
  REQUIRE(r.ok());
  return *r;
}

std::unique_ptr<hal::CameraSource> open_started(const std::string& spec, hal::CameraConfig& cfg) {
  hal::register_builtin_camera_backends();
  auto cam = hal::open_camera(spec);
  REQUIRE(cam.ok());
  (*cam)->validate(cfg);
  Status st = (*cam)->init(cfg);
  INFO(spec << ": " << (st.ok() ? "" : st.error().text()));
  REQUIRE(st.ok());
  REQUIRE((*cam)->start().ok());
  return std::move(cam.value());
}

}  // namespace

TEST_CASE("y4m: YUYV -> .y4m -> YUYV is lossless, header and size as other tools expect") {
  const std::string path = tmp("y4m_roundtrip.y4m");
  write_video(path, 16, 6, 3, 25, 1);
  CHECK_FALSE(exists(path + ".partial"));
  const std::string bytes = read_bytes(path);
  const std::string header = "YUV4MPEG2 W16 H6 F25:1 Ip A1:1 C422\n";
  REQUIRE(bytes.compare(0, header.size(), header) == 0);
  const std::size_t frame = 16 * 6 * 2;  // 4:2:2 planar = the YUYV byte count
  CHECK(bytes.size() == header.size() + 3 * (6 + frame));
  CHECK(bytes.compare(header.size(), 6, "FRAME\n") == 0);

  hal::Y4mFile file;
  REQUIRE(file.open(path).ok());
  CHECK(file.frame_count() == 3);
  CHECK(file.format().width == 16);
  CHECK(file.format().height == 6);
  CHECK(file.format().chroma == hal::Y4mChroma::k422);
  CHECK(file.format().frame_period_ns() == 40'000'000);
  std::vector<std::uint8_t> out(frame);
  for (int i = 0; i < 3; ++i) {
    REQUIRE(file.read_frame_yuyv(i, out.data(), 32).ok());
    CHECK(out == test_frame(16, 6, i));
  }
  CHECK_FALSE(file.read_frame_yuyv(3, out.data(), 32).ok());

  // A writer dropped before finish() leaves nothing behind, not even the
  // partial file; an existing file of that name is untouched.
  {
    hal::Y4mWriter w;
    REQUIRE(w.open(path, 16, 6, 25, 1).ok());
    auto px = test_frame(16, 6, 9);
    REQUIRE(w.write_frame(YuyvView{px.data(), 16, 6, 32}).ok());
    CHECK(exists(path + ".partial"));
    auto wrong = test_frame(8, 6, 0);
    Status st = w.write_frame(YuyvView{wrong.data(), 8, 6, 16});
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().text().find("frame is 8x6, the file 16x6") != std::string::npos);
  }
  CHECK_FALSE(exists(path + ".partial"));
  CHECK(read_bytes(path) == bytes);
  hal::Y4mWriter odd;
  CHECK_FALSE(odd.open(tmp("y4m_odd.y4m"), 15, 6, 25, 1).ok());
}

TEST_CASE("y4m: FFmpeg (OpenCV videoio) reads the box's files") {
  const int w = 64, h = 48;
  const std::string ours = tmp("y4m_for_ffmpeg.y4m");
  write_video(ours, w, h, 5, 25, 1);
  cv::VideoCapture cap;
  if (!cap.open(ours, cv::CAP_FFMPEG)) {
    WARN("OpenCV has no FFmpeg backend here: interoperability not checked");
    return;
  }
  CHECK(cap.get(cv::CAP_PROP_FPS) == Approx(25.0));
  CHECK(int(cap.get(cv::CAP_PROP_FRAME_WIDTH)) == w);
  CHECK(int(cap.get(cv::CAP_PROP_FRAME_HEIGHT)) == h);
  int frames = 0;
  cv::Mat bgr;
  while (cap.read(bgr)) {
    auto px = test_frame(w, h, frames);
    cv::Mat yuyv(h, w, CV_8UC2, px.data());
    cv::Mat expect;
    cv::cvtColor(yuyv, expect, cv::COLOR_YUV2BGR_YUYV);
    cv::Mat diff;
    cv::absdiff(bgr, expect, diff);
    // Same BT.601 picture; FFmpeg and OpenCV round and interpolate chroma
    // slightly differently. Skip column 0-1 (frame number in U).
    cv::Scalar mean = cv::mean(diff(cv::Rect(2, 0, w - 2, h)));
    INFO("frame " << frames << " mean abs diff " << mean[0] << " " << mean[1] << " " << mean[2]);
    CHECK(mean[0] < 3.0);
    CHECK(mean[1] < 3.0);
    CHECK(mean[2] < 3.0);
    ++frames;
  }
  CHECK(frames == 5);

  // The other direction (FFmpeg writing, we reading) cannot be driven from
  // OpenCV: FFmpeg 5.1's yuv4mpegpipe muxer takes only wrapped AVFrames,
  // which OpenCV's writer does not produce. The header FFmpeg writes is in
  // the next test case.
}

TEST_CASE("y4m: 4:2:0, 4:4:4 and mono frames become YUYV") {
  // 4x2 pixels; Y = 10..80.
  const std::string y = std::string("\x0a\x14\x1e\x28\x32\x3c\x46\x50", 8);
  struct Case {
    const char* tag;
    std::string chroma;  // U plane then V plane
    std::vector<std::uint8_t> row1;
  };
  const std::vector<Case> cases = {
      {"C420jpeg", std::string("\x64\x6e\xc8\xd2", 4), {50, 100, 60, 200, 70, 110, 80, 210}},
      {"C420mpeg2", std::string("\x64\x6e\xc8\xd2", 4), {50, 100, 60, 200, 70, 110, 80, 210}},
      {"", std::string("\x64\x6e\xc8\xd2", 4), {50, 100, 60, 200, 70, 110, 80, 210}},  // default 4:2:0
      {"C444", std::string("\x00\x00\x00\x00\x64\x66\x0a\x0b", 8) + std::string("\x00\x00\x00\x00\xc8\xca\x14\x15", 8),
       {50, 101, 60, 201, 70, 11, 80, 21}},
      {"Cmono", "", {50, 128, 60, 128, 70, 128, 80, 128}},
  };
  for (const auto& c : cases) {
    std::string file = std::string("YUV4MPEG2 W4 H2 F25:1 ") + c.tag + "\nFRAME\n" + y + c.chroma;
    auto index = hal::index_y4m(file, "mem.y4m");
    INFO(c.tag << ": " << (index.ok() ? "" : index.error().text()));
    REQUIRE(index.ok());
    REQUIRE(index->frame_offsets.size() == 1);
    std::uint8_t out[16] = {};
    hal::y4m_planar_to_yuyv(index->format, reinterpret_cast<const std::uint8_t*>(file.data()) + index->frame_offsets[0],
                            out, 8);
    CHECK(std::vector<std::uint8_t>(out + 8, out + 16) == c.row1);
    CHECK(out[0] == 10);
  }
  // The header FFmpeg 5.1 writes for yuv420p (libavformat/yuv4mpegenc.c).
  auto ffmpeg_style = hal::index_y4m(std::string("YUV4MPEG2 W4 H2 F25:1 Ip A0:0 C420jpeg XYSCSS=420JPEG\nFRAME\n") + y +
                                         std::string("\x64\x6e\xc8\xd2", 4),
                                     "ffmpeg.y4m");
  REQUIRE(ffmpeg_style.ok());
  CHECK(ffmpeg_style->format.chroma == hal::Y4mChroma::k420);
  // FRAME lines may carry parameters; they are skipped.
  auto with_params = hal::index_y4m("YUV4MPEG2 W2 H1 F1:1 C422 XYSCSS=422\nFRAME Ixyz\nabcdFRAME\nefgh", "p.y4m");
  REQUIRE(with_params.ok());
  CHECK(with_params->frame_offsets == std::vector<std::uint64_t>{48, 58});
}

TEST_CASE("y4m: malformed files are errors naming the file, the frame or byte, and the reason") {
  const std::string good_header = "YUV4MPEG2 W4 H2 F25:1 C422\n";
  const std::string payload(16, 'x');
  struct Bad {
    std::string bytes;
    std::string where_and_reason;
  };
  const std::vector<Bad> cases = {
      {"", "byte 0: truncated header"},
      {"YUV4MP", "byte 6: truncated header"},
      {"RIFF\x10\x00\x00\x00" "AVI ", "byte 0: not a YUV4MPEG2 file (starts with 'RIFF\\x10"},
      {"YUV4MPEG2 W4 H2 F25:1 C422", "byte 26: truncated header (no newline)"},
      {"YUV4MPEG2 " + std::string(1100, 'X'), "byte 0: header longer than 1024 bytes"},
      {"YUV4MPEG2W4 H2 F25:1\n", "byte 9: expected a space after YUV4MPEG2"},
      {"YUV4MPEG2 H2 F25:1\nFRAME\n", "header: missing W (width)"},
      {"YUV4MPEG2 W4 F25:1\nFRAME\n", "header: missing H (height)"},
      {"YUV4MPEG2 W4 H2\nFRAME\n", "header: missing F (frame rate)"},
      {"YUV4MPEG2 W3 H2 F25:1\n", "header: odd width 3"},
      {"YUV4MPEG2 W0 H2 F25:1\n", "byte 10: bad width 'W0'"},
      {"YUV4MPEG2 W-4 H2 F25:1\n", "byte 10: bad width 'W-4'"},
      {"YUV4MPEG2 W4 H99999 F25:1\n", "byte 13: bad height 'H99999'"},
      {"YUV4MPEG2 W4 H2 F25\n", "byte 16: bad frame rate 'F25'"},
      {"YUV4MPEG2 W4 H2 F25:0\n", "byte 16: bad frame rate"},
      {"YUV4MPEG2 W4 H2 F5000:1\n", "byte 16: frame rate above 1000 fps"},
      {"YUV4MPEG2 W4 H2 F25:1 It\n", "byte 22: interlaced video (It) is not supported"},
      {"YUV4MPEG2 W4 H2 F25:1 C422p10\n", "byte 22: colour space C422p10 is not supported"},
      {"YUV4MPEG2 W4 H2 F25:1 Q7\n", "byte 22: unknown header field 'Q7'"},
      {good_header, "byte 27: no frame after the header"},
      {good_header + "FRA", "frame 0 at byte 27: truncated FRAME header"},
      {good_header + "FRAME", "frame 0 at byte 27: truncated FRAME header (no newline)"},
      {good_header + "FRAME\n" + payload + "FRAME\n" + payload.substr(0, 10),
       "frame 1 at byte 49: truncated, 10 of 16 payload bytes (4x2 C422)"},
      {good_header + "FRAME\n" + payload + "xFRAME\n" + payload,
       "frame 1 at byte 49: expected 'FRAME', found 'xFRAME\\x0axxxxx' (corrupt file or wrong frame size)"},
      {good_header + "FRAMES\n" + payload, "frame 0 at byte 27: expected 'FRAME' followed by a newline or a space"},
      {good_header + "FRAME " + std::string(200, 'p'), "frame 0 at byte 27: FRAME header longer than 128 bytes"},
  };
  for (const auto& c : cases) {
    auto r = hal::index_y4m(c.bytes, "bad.y4m");
    INFO("expected: " << c.where_and_reason);
    REQUIRE_FALSE(r.ok());
    INFO("got: " << r.error().text());
    CHECK(r.error().source == "bad.y4m");
    CHECK(r.error().text().find("bad.y4m:" + c.where_and_reason) == 0);
  }
  // The same through a file and the replay camera: validate() is Invalid and
  // last_error() carries the line; init() returns it; nothing crashes.
  const std::string path = tmp("y4m_truncated.y4m");
  REQUIRE(hal::write_file_atomic(path, good_header + "FRAME\n" + payload + "FRAME\n" + payload.substr(0, 10)).ok());
  hal::register_builtin_camera_backends();
  auto cam = hal::open_camera("replay:" + path + "?rate=fast");
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;
  CHECK((*cam)->validate(cfg) == hal::ConfigStatus::kInvalid);
  CHECK((*cam)->last_error() == path + ":frame 1 at byte 49: truncated, 10 of 16 payload bytes (4x2 C422)");
  Status st = (*cam)->init(cfg);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().source == path);
  CHECK_FALSE((*cam)->start().ok());
  hal::CameraFrame f;
  CHECK((*cam)->dequeue(f, 0) < 0);
  auto missing = hal::open_camera("replay:" + tmp("no-such-video.y4m"));
  REQUIRE(missing.ok());
  Status st2 = (*missing)->init(cfg);
  REQUIRE_FALSE(st2.ok());
  CHECK(st2.error().text().find("no-such-video.y4m: cannot open: No such file") != std::string::npos);
}

TEST_CASE("y4m: every truncation and every header byte flip gives an error or a consistent index, never a crash") {
  const std::string path = tmp("y4m_sweep.y4m");
  write_video(path, 8, 4, 3, 30000, 1001);
  const std::string bytes = read_bytes(path);
  const std::size_t header = bytes.find('\n') + 1;
  const std::size_t frame = 6 + 8 * 4 * 2;
  REQUIRE(bytes.size() == header + 3 * frame);
  int accepted = 0;
  for (std::size_t n = 0; n < bytes.size(); ++n) {
    auto r = hal::index_y4m(std::string_view(bytes).substr(0, n), "cut.y4m");
    // A cut exactly after a whole frame is a shorter valid video (nothing
    // marks the end of a y4m); every other cut is an error.
    const bool frame_boundary = n > header && (n - header) % frame == 0;
    INFO("cut at " << n);
    CHECK(r.ok() == frame_boundary);
    if (r.ok()) {
      CHECK(r->frame_offsets.size() == (n - header) / frame);
      ++accepted;
    } else {
      CHECK(r.error().source == "cut.y4m");
      CHECK_FALSE(r.error().reason.empty());
    }
  }
  CHECK(accepted == 2);
  // Flip every bit of the header and of the FRAME lines: any outcome but a
  // crash or an index pointing outside the data.
  std::vector<std::size_t> positions;
  for (std::size_t i = 0; i < header + 6; ++i) positions.push_back(i);
  for (std::size_t i = 0; i < 6; ++i) positions.push_back(header + frame + i);
  int errors = 0;
  for (std::size_t pos : positions)
    for (int bit = 0; bit < 8; ++bit) {
      std::string mutated = bytes;
      mutated[pos] = char(mutated[pos] ^ (1 << bit));
      auto r = hal::index_y4m(mutated, "flip.y4m");
      if (!r.ok()) {
        ++errors;
        continue;
      }
      for (auto off : r->frame_offsets) CHECK(off + r->format.frame_bytes() <= mutated.size());
    }
  CHECK(errors > int(positions.size()) * 4);  // most flips are caught
}

TEST_CASE("replay of a .y4m file: as fast as asked or at its own rate, loop, end") {
  const std::string path = write_video(tmp("y4m_replay.y4m"), 8, 4, 5, 30000, 1001);
  hal::CameraConfig cfg;  // 640x480 asked: adjusted to the file
  hal::register_builtin_camera_backends();
  {
    auto probe = hal::open_camera("replay:" + path + "?rate=fast");
    REQUIRE(probe.ok());
    CHECK((*probe)->validate(cfg) == hal::ConfigStatus::kAdjusted);
    CHECK(cfg.width == 8);
    CHECK(cfg.height == 4);
    CHECK(cfg.fps == Approx(29.97).epsilon(1e-4));
  }
  auto cam = open_started("replay:" + path + "?rate=fast", cfg);
  hal::CameraFrame f;
  std::int64_t first = 0;
  for (int i = 0; i < 5; ++i) {
    REQUIRE(cam->dequeue(f, 100) == 0);
    CHECK(f.image.width == 8);
    CHECK(f.image.row(0)[1] == i);
    CHECK(f.sequence == std::uint32_t(i));
    if (i == 0) first = f.timestamp_ns;
    CHECK(f.timestamp_ns - first == i * 33'366'667LL);  // 1001/30000 s, from the file's F tag
    cam->requeue(f);
  }
  CHECK(cam->dequeue(f, 100) == -EPIPE);
  CHECK(cam->state() == hal::CameraState::kEnded);
  CHECK(cam->counters().frames == 5);

  auto looped = open_started("replay:" + path + "?rate=fast&loop=1", cfg);
  for (int i = 0; i < 12; ++i) {
    REQUIRE(looped->dequeue(f, 100) == 0);
    CHECK(f.image.row(0)[1] == i % 5);
    looped->requeue(f);
  }

  const std::string slow = write_video(tmp("y4m_replay_2fps.y4m"), 8, 4, 3, 2, 1);  // 500 ms apart
  auto paced = open_started("replay:" + slow, cfg);
  REQUIRE(paced->dequeue(f, 100) == 0);
  const std::int64_t t0 = f.timestamp_ns;
  CHECK(paced->dequeue(f, 0) == -ETIMEDOUT);  // not due yet
  CHECK(paced->counters().timeouts == 1);
  REQUIRE(paced->dequeue(f, 2000) == 0);  // comes when due
  CHECK(f.timestamp_ns - t0 == 500'000'000);
  CHECK(f.image.row(0)[1] == 1);
}

TEST_CASE("replay of a folder of videos (DIR/camK.y4m) with light-flash sync") {
  const std::string dir = tmp("y4m_replay_flash");
  REQUIRE(hal::make_directories(dir).ok());
  write_video(dir + "/cam0.y4m", 8, 4, 9, 25, 1, 2);  // camera 0 saw the flash at its frame 2
  write_video(dir + "/cam1.y4m", 8, 4, 9, 25, 1, 5);  // camera 1 at its frame 5
  hal::CameraConfig cfg;
  auto a = open_started("replay:" + dir + "?camera=0&rate=fast&sync=flash", cfg);
  auto b = open_started("replay:" + dir + "?camera=1&rate=fast&sync=flash", cfg);
  hal::CameraFrame fa, fb;
  REQUIRE(a->dequeue(fa, 0) == 0);
  REQUIRE(b->dequeue(fb, 0) == 0);
  CHECK(fa.image.row(0)[1] == 2);  // both start at their flash frame
  CHECK(fb.image.row(0)[1] == 5);
  // ... and stay aligned: the k-th frame after the flash on both.
  for (int k = 1; k < 4; ++k) {
    REQUIRE(a->dequeue(fa, 0) == 0);
    REQUIRE(b->dequeue(fb, 0) == 0);
    CHECK(fa.image.row(0)[1] == 2 + k);
    CHECK(fb.image.row(0)[1] == 5 + k);
  }
  // Looping goes back to the flash frame, not to frame 0.
  auto looped = open_started("replay:" + dir + "?camera=1&rate=fast&sync=flash&loop=1", cfg);
  for (int k = 0; k < 4; ++k) REQUIRE(looped->dequeue(fb, 0) == 0);
  REQUIRE(looped->dequeue(fb, 0) == 0);
  CHECK(fb.image.row(0)[1] == 5);

  // No flash: an error at init naming the file.
  const std::string flat = write_video(tmp("y4m_noflash.y4m"), 8, 4, 6);
  hal::register_builtin_camera_backends();
  auto c = hal::open_camera("replay:" + flat + "?sync=flash");
  REQUIRE(c.ok());
  (*c)->validate(cfg);
  Status st = (*c)->init(cfg);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().text() == flat + ": sync=flash: no light flash found");
  // A camera the folder has no video (and no frame folder) for.
  auto none = hal::open_camera("replay:" + dir + "?camera=3");
  REQUIRE(none.ok());
  CHECK((*none)->validate(cfg) == hal::ConfigStatus::kInvalid);
  CHECK((*none)->last_error().find("recording.txt") != std::string::npos);
}

TEST_CASE("replay of a .y4m that shrinks while playing: the frame is counted as an error, named, no crash") {
  const std::string path = write_video(tmp("y4m_shrinks.y4m"), 8, 4, 4);
  hal::CameraConfig cfg;
  auto cam = open_started("replay:" + path + "?rate=fast", cfg);
  hal::CameraFrame f;
  REQUIRE(cam->dequeue(f, 0) == 0);
  const std::size_t header = read_bytes(path).find('\n') + 1;
  REQUIRE(::truncate(path.c_str(), off_t(header + 2 * (6 + 64) + 10)) == 0);  // frame 2 cut
  REQUIRE(cam->dequeue(f, 0) == 0);        // frame 1 still whole
  CHECK(cam->dequeue(f, 0) == -EIO);       // frame 2: counted, not delivered
  CHECK(cam->counters().errors == 1);
  CHECK(cam->last_error() ==
        path + ":frame 2 data at byte " + std::to_string(header + 2 * 70 + 6) + ": file shrank: 4 of 64 payload bytes");
  CHECK(cam->dequeue(f, 0) == -EIO);  // frame 3 gone too
  CHECK(cam->dequeue(f, 0) == -EPIPE);
}

TEST_CASE("replaying a .y4m allocates nothing per frame") {
  REQUIRE(alloc::hooks_installed());
  const std::string path = write_video(tmp("y4m_noalloc.y4m"), 64, 48, 10);
  hal::CameraConfig cfg;
  auto cam = open_started("replay:" + path + "?rate=fast&loop=1", cfg);
  hal::CameraFrame f;
  REQUIRE(cam->dequeue(f, 0) == 0);
  cam->requeue(f);
  alloc::Scope scope;
  double sum = 0;
  for (int i = 0; i < 200; ++i) {
    REQUIRE(cam->dequeue(f, 0) == 0);
    sum += f.image.row(1)[0];
    cam->requeue(f);
  }
  CHECK(scope.count() == 0);
  CHECK(sum > 0);
}
