// Camera interface and backends that run without a kernel video driver:
// registry and specs, V4L2 error paths (the capture path runs on the
// emulated board: hullcap v4l2-check), replay (rates, loop, end, light-flash
// sync, bad recordings), libcamera with no camera attached, helpers.
#include <catch2/catch.hpp>

#include <cerrno>
#include <cstring>
#include <string>
#include <vector>

#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/file_io.hpp"

using namespace hullcap;

namespace {
std::string tmp(const std::string& name) { return std::string(HULLCAP_TEST_TMP) + "/" + name; }

// A recording of `frames` frames of 8x4 YUYV for `cameras` cameras; frame i
// of camera k has luminance base + (i >= flash[k] ? 100 : 0).
std::string make_recording(const std::string& name, int cameras, int frames, std::vector<int> flash = {},
                           int fps = 50) {
  std::string dir = tmp(name);
  REQUIRE(hal::make_directories(dir).ok());
  REQUIRE(hal::write_file_atomic(dir + "/recording.txt",
                                 "width 8\nheight 4\nfps " + std::to_string(fps) + "\ncameras 2\n").ok());
  for (int k = 0; k < cameras; ++k) {
    std::string cam = dir + "/cam" + std::to_string(k);
    REQUIRE(hal::make_directories(cam).ok());
    for (int i = 0; i < frames; ++i) {
      std::string bytes(8 * 4 * 2, char(128));
      std::uint8_t y = std::uint8_t(40 + i % 3 + (int(flash.size()) > k && i >= flash[std::size_t(k)] ? 100 : 0));
      for (std::size_t b = 0; b < bytes.size(); b += 2) bytes[b] = char(y);
      bytes[1] = char(i);  // frame number in the first U byte
      char file[32];
      std::snprintf(file, sizeof file, "/%06d.yuyv", i);
      REQUIRE(hal::write_file_atomic(cam + file, bytes).ok());
    }
  }
  return dir;
}
}  // namespace

TEST_CASE("camera backends are picked by name; bad specs are clear errors") {
  hal::register_builtin_camera_backends();
  auto names = hal::camera_backends();
  CHECK(std::find(names.begin(), names.end(), "v4l2") != names.end());
  CHECK(std::find(names.begin(), names.end(), "replay") != names.end());
  auto bad = hal::open_camera("nope:/dev/video0");
  REQUIRE_FALSE(bad.ok());
  CHECK(bad.error().text().find("unknown camera backend 'nope'") != std::string::npos);
  CHECK_FALSE(hal::open_camera("/dev/video0").ok());  // no scheme
  auto specs = hal::split_camera_specs("v4l2:/dev/video0,/dev/video1,replay:/data/rec?camera=1");
  REQUIRE(specs.ok());
  CHECK(*specs == std::vector<std::string>{"v4l2:/dev/video0", "v4l2:/dev/video1", "replay:/data/rec?camera=1"});
  CHECK_FALSE(hal::split_camera_specs("/dev/video0").ok());
  CHECK_FALSE(hal::split_camera_specs("v4l2:/dev/video0,,/dev/video2").ok());
}

TEST_CASE("V4L2 without a device: Invalid from validate and an error naming the device, no crash") {
  hal::register_builtin_camera_backends();
  auto cam = hal::open_camera("v4l2:/dev/video-hullcap-none");
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;
  CHECK((*cam)->validate(cfg) == hal::ConfigStatus::kInvalid);
  CHECK((*cam)->last_error().find("cannot open") != std::string::npos);
  Status st = (*cam)->init(cfg);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().source == "/dev/video-hullcap-none");
  CHECK_FALSE((*cam)->start().ok());
  hal::CameraFrame f;
  CHECK((*cam)->dequeue(f, 0) < 0);
  CHECK((*cam)->reconnect() == -ENODEV);  // device not there
  // A file that is not a video device.
  auto null_cam = hal::open_camera("v4l2:/dev/null");
  REQUIRE(null_cam.ok());
  Status st2 = (*null_cam)->init(cfg);
  REQUIRE_FALSE(st2.ok());
  CHECK(st2.error().reason.find("not a V4L2 device") != std::string::npos);
}

TEST_CASE("replay plays a recording as fast as asked, loops or ends with -EPIPE") {
  hal::register_builtin_camera_backends();
  std::string dir = make_recording("replay_basic", 2, 5);
  auto cam = hal::open_camera("replay:" + dir + "?camera=1&rate=fast");
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;  // 640x480 asked: adjusted to the recording's size
  CHECK((*cam)->validate(cfg) == hal::ConfigStatus::kAdjusted);
  CHECK(cfg.width == 8);
  CHECK(cfg.height == 4);
  CHECK(cfg.fps == 50);
  REQUIRE((*cam)->init(cfg).ok());
  REQUIRE((*cam)->start().ok());
  hal::CameraFrame f;
  std::int64_t last = 0;
  for (int i = 0; i < 5; ++i) {
    REQUIRE((*cam)->dequeue(f, 100) == 0);
    CHECK(f.image.row(0)[1] == i);
    CHECK(f.sequence == std::uint32_t(i));
    if (i) CHECK(f.timestamp_ns - last == 20'000'000);  // the recording's own period
    last = f.timestamp_ns;
    (*cam)->requeue(f);
  }
  CHECK((*cam)->next_frame_ns() == -1);  // fast: paced by its reader, not the clock
  CHECK((*cam)->dequeue(f, 100) == -EPIPE);
  CHECK((*cam)->state() == hal::CameraState::kEnded);

  auto looped = hal::open_camera("replay:" + dir + "?camera=0&rate=fast&loop=1");
  REQUIRE(looped.ok());
  REQUIRE((*looped)->init(cfg).ok());
  REQUIRE((*looped)->start().ok());
  for (int i = 0; i < 12; ++i) {
    REQUIRE((*looped)->dequeue(f, 100) == 0);
    CHECK(f.image.row(0)[1] == i % 5);
  }
}

TEST_CASE("replay at the native rate paces frames by the recording's fps") {
  hal::register_builtin_camera_backends();
  std::string dir = make_recording("replay_native", 1, 4, {}, 2);  // 2 fps: 500 ms apart
  auto cam = hal::open_camera("replay:" + dir);
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;
  (*cam)->validate(cfg);
  REQUIRE((*cam)->init(cfg).ok());
  REQUIRE((*cam)->start().ok());
  hal::CameraFrame f;
  REQUIRE((*cam)->dequeue(f, 100) == 0);
  const std::int64_t first = f.timestamp_ns;
  CHECK((*cam)->next_frame_ns() == first + 500'000'000);  // a capture loop sleeps until then
  CHECK((*cam)->dequeue(f, 0) == -ETIMEDOUT);  // the next one is not due yet
  REQUIRE((*cam)->dequeue(f, 2000) == 0);      // it comes when due
  CHECK(f.timestamp_ns - first == 500'000'000);
}

TEST_CASE("light-flash synchronization aligns unsynchronized recordings") {
  hal::register_builtin_camera_backends();
  // Camera 0 saw the flash at its frame 2, camera 1 at its frame 5.
  std::string dir = make_recording("replay_flash", 2, 9, {2, 5});
  auto a = hal::open_camera("replay:" + dir + "?camera=0&rate=fast&sync=flash");
  auto b = hal::open_camera("replay:" + dir + "?camera=1&rate=fast&sync=flash");
  REQUIRE(a.ok());
  REQUIRE(b.ok());
  hal::CameraConfig cfg;
  (*a)->validate(cfg);
  REQUIRE((*a)->init(cfg).ok());
  REQUIRE((*b)->init(cfg).ok());
  REQUIRE((*a)->start().ok());
  REQUIRE((*b)->start().ok());
  hal::CameraFrame fa, fb;
  REQUIRE((*a)->dequeue(fa, 0) == 0);
  REQUIRE((*b)->dequeue(fb, 0) == 0);
  CHECK(fa.image.row(0)[1] == 2);  // both start at their flash frame
  CHECK(fb.image.row(0)[1] == 5);
  // No flash in the recording: an error at init, not a silent misalignment.
  std::string flat = make_recording("replay_noflash", 1, 6);
  auto c = hal::open_camera("replay:" + flat + "?camera=0&sync=flash");
  REQUIRE(c.ok());
  Status st = (*c)->init(cfg);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().reason.find("no light flash") != std::string::npos);

  std::vector<double> lum = {40, 41, 39, 40, 120, 121, 119};
  CHECK(hal::find_light_flash(lum) == 4);
  CHECK(hal::find_light_flash({40, 42, 44, 46, 48}) == -1);  // slow drift is not a flash
}

TEST_CASE("replay rejects bad recordings with the file and the reason") {
  hal::register_builtin_camera_backends();
  std::string dir = tmp("replay_bad");
  REQUIRE(hal::make_directories(dir + "/cam0").ok());
  REQUIRE(hal::write_file_atomic(dir + "/recording.txt", "width 7\nheight 4\n").ok());
  auto cam = hal::open_camera("replay:" + dir + "?camera=0");
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;
  CHECK((*cam)->validate(cfg) == hal::ConfigStatus::kInvalid);
  CHECK((*cam)->last_error().find("recording.txt") != std::string::npos);
  REQUIRE(hal::write_file_atomic(dir + "/recording.txt", "width 8\nheight 4\nfps 25\n").ok());
  REQUIRE(hal::write_file_atomic(dir + "/cam0/000000.yuyv", "short").ok());
  cfg.width = 8;
  cfg.height = 4;
  REQUIRE((*cam)->init(cfg).ok());
  REQUIRE((*cam)->start().ok());
  hal::CameraFrame f;
  CHECK((*cam)->dequeue(f, 100) == -EIO);  // a short frame is counted, not delivered
  CHECK((*cam)->counters().errors == 1);
  CHECK_FALSE(hal::open_camera("replay:" + dir + "?speed=3").ok());
  CHECK_FALSE(hal::open_camera("replay:" + dir + "?camera=x").ok());
}

TEST_CASE("libcamera with no camera attached: a clean error, no crash") {
  hal::register_builtin_camera_backends();
  auto names = hal::camera_backends();
  if (std::find(names.begin(), names.end(), "libcamera") == names.end()) {
    WARN("hal built without libcamera");
    return;
  }
  auto ids = hal::libcamera_camera_ids();
  if (ids.ok() && !ids->empty()) {
    WARN("this machine has a libcamera camera; the no-camera path is not exercised");
    return;
  }
  auto cam = hal::open_camera("libcamera:0");
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;
  CHECK((*cam)->validate(cfg) == hal::ConfigStatus::kInvalid);
  Status st = (*cam)->init(cfg);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().text().find("libcamera") != std::string::npos);
  hal::CameraFrame f;
  CHECK((*cam)->dequeue(f, 0) < 0);
}

TEST_CASE("NV12 to YUYV conversion and mean luminance") {
  const int w = 4, h = 2;
  std::uint8_t y[w * h] = {10, 20, 30, 40, 50, 60, 70, 80};
  std::uint8_t uv[w] = {100, 200, 110, 210};  // one chroma row for two luma rows
  std::uint8_t out[w * h * 2] = {};
  hal::nv12_to_yuyv(y, w, uv, w, w, h, out, w * 2);
  const std::uint8_t expect_row1[8] = {50, 100, 60, 200, 70, 110, 80, 210};
  CHECK(std::memcmp(out + 8, expect_row1, 8) == 0);
  CHECK(out[0] == 10);
  CHECK(out[1] == 100);
  YuyvView v{out, w, h, w * 2};
  CHECK(hal::mean_luminance(v, 1) == Approx((10 + 30 + 50 + 70) / 4.0));
}
