// `hullcap y4m` as a user runs it: a frame-folder recording of the box and a
// real studio render converted to .y4m videos that replay frame for frame;
// bad input exits 2 with one line naming the file and place, and leaves no
// partial output; --info checks a file strictly.
#include <catch2/catch.hpp>

#include <sys/stat.h>

#include <cstdio>
#include <string>
#include <vector>

#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/y4m.hpp"
#include "run_command.hpp"

using namespace hullcap;
using hullcap::test::run;

namespace {

std::string tmp(const std::string& name) { return std::string(HULLCAP_TEST_TMP) + "/" + name; }
std::string hullcap_bin() { return std::string(HULLCAP_BIN_DIR) + "/hullcap"; }
bool exists(const std::string& path) {
  struct stat st{};
  return ::stat(path.c_str(), &st) == 0;
}

std::string frame_bytes(int w, int h, int cam, int i) {
  std::string b(std::size_t(w) * 2 * h, char(128));
  for (std::size_t k = 0; k < b.size(); k += 2) b[k] = char(30 + 7 * cam + i + int(k % 50));
  return b;
}

// The box's recorder layout (firmware/src/pipeline.cpp: record_start, recorder_loop).
std::string make_box_recording(const std::string& name, int cams, int frames) {
  const std::string dir = tmp(name);
  REQUIRE(hal::make_directories(dir).ok());
  REQUIRE(hal::write_file_atomic(dir + "/recording.txt",
                                 "width 16\nheight 8\nfps 25\ncameras " + std::to_string(cams) + "\n").ok());
  for (int k = 0; k < cams; ++k) {
    REQUIRE(hal::make_directories(dir + "/cam" + std::to_string(k)).ok());
    for (int i = 0; i < frames; ++i) {
      char file[32];
      std::snprintf(file, sizeof file, "/cam%d/%06d.yuyv", k, i);
      REQUIRE(hal::write_file_atomic(dir + file, frame_bytes(16, 8, k, i)).ok());
    }
  }
  return dir;
}

}  // namespace

TEST_CASE("hullcap y4m --recording: the box's frame folders become videos that replay frame for frame") {
  const std::string rec = make_box_recording("y4m_tool_rec", 2, 4);
  const std::string out = tmp("y4m_tool_rec_out");
  auto r = run(hullcap_bin() + " y4m --recording " + rec + " --out " + out);
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK(r.output.find("16x8 at 25 fps, 8 frames in all (C422)") != std::string::npos);
  for (int k = 0; k < 2; ++k) {
    hal::Y4mFile f;
    REQUIRE(f.open(out + "/cam" + std::to_string(k) + ".y4m").ok());
    REQUIRE(f.frame_count() == 4);
    CHECK(f.format().fps_num == 25);
    CHECK(f.format().fps_den == 1);
    std::string px(16 * 8 * 2, 0);
    for (int i = 0; i < 4; ++i) {
      REQUIRE(f.read_frame_yuyv(i, reinterpret_cast<std::uint8_t*>(px.data()), 32).ok());
      CHECK(px == frame_bytes(16, 8, k, i));
    }
  }
  // The output folder is itself a replay source: replay:OUT?camera=1.
  hal::register_builtin_camera_backends();
  auto cam = hal::open_camera("replay:" + out + "?camera=1&rate=fast");
  REQUIRE(cam.ok());
  hal::CameraConfig cfg;
  CHECK((*cam)->validate(cfg) == hal::ConfigStatus::kAdjusted);
  REQUIRE((*cam)->init(cfg).ok());
  REQUIRE((*cam)->start().ok());
  hal::CameraFrame frame;
  REQUIRE((*cam)->dequeue(frame, 0) == 0);
  CHECK(std::string(reinterpret_cast<const char*>(frame.image.data), 32) == frame_bytes(16, 8, 1, 0).substr(0, 32));

  auto info = run(hullcap_bin() + " y4m --info " + out + "/cam0.y4m");
  CHECK(info.status == 0);
  CHECK(info.output.find("16x8, 25:1 fps (25.000), C422, 4 frames, 0.16 s") != std::string::npos);
}

TEST_CASE("hullcap y4m: bad input exits 2 with one line naming the file, and leaves no partial output") {
  const std::string rec = make_box_recording("y4m_tool_bad", 2, 3);
  REQUIRE(hal::write_file_atomic(rec + "/cam1/000001.yuyv", "short").ok());
  const std::string out = tmp("y4m_tool_bad_out");
  auto r = run(hullcap_bin() + " y4m --recording " + rec + " --out " + out);
  INFO(r.output);
  CHECK(r.status == 2);
  CHECK(r.output.find(rec + "/cam1/000001.yuyv: short or unreadable frame (5 of 256 bytes)") != std::string::npos);
  CHECK_FALSE(exists(out + "/cam0.y4m"));  // the first camera's finished video is removed again
  CHECK_FALSE(exists(out + "/cam1.y4m"));
  CHECK_FALSE(exists(out + "/cam1.y4m.partial"));
  CHECK_FALSE(exists(out + "/recording.txt"));

  const std::string cut = tmp("y4m_tool_cut.y4m");
  REQUIRE(hal::write_file_atomic(cut, "YUV4MPEG2 W4 H2 F25:1 C422\nFRAME\n0123456789").ok());
  auto info = run(hullcap_bin() + " y4m --info " + cut);
  CHECK(info.status == 2);
  CHECK(info.output == cut + ":frame 0 at byte 27: truncated, 10 of 16 payload bytes (4x2 C422)\n");

  CHECK(run(hullcap_bin() + " y4m --out " + out).status == 2);
  CHECK(run(hullcap_bin() + " y4m --recording " + rec).status == 2);
  CHECK(run(hullcap_bin() + " y4m --recording " + rec + " --bogus 1 --out " + out).status == 2);
  auto not_studio = run(hullcap_bin() + " y4m --studio " + rec + " --out " + out);
  CHECK(not_studio.status == 2);
  CHECK(not_studio.output.find("studio.json: cannot open") != std::string::npos);
}

TEST_CASE("hullcap y4m --studio: a studio render becomes videos with empty-scene frames first") {
  const std::string st = tmp("y4m_tool_studio");
  auto render = run(hullcap_bin() + " studio --sequence linear_walk --frames 3 --empty 4 --cameras 4 --out " + st);
  INFO(render.output);
  REQUIRE(render.status == 0);
  const std::string out = tmp("y4m_tool_studio_out");
  auto r = run(hullcap_bin() + " y4m --studio " + st + " --empty 2 --out " + out);
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK(r.output.find("2 empty + 3 frames per camera") != std::string::npos);
  hal::Y4mFile f;
  REQUIRE(f.open(out + "/cam0.y4m").ok());  // the only camera rendered (rig camera 4, "top")
  REQUIRE(f.frame_count() == 5);
  CHECK(f.format().width == 640);
  CHECK(f.format().height == 480);
  const std::size_t bytes = 640 * 480 * 2;
  std::string px(bytes, 0);
  auto empty = hal::read_file(st + "/top/empty.yuyv");
  REQUIRE(empty.ok());
  REQUIRE(f.read_frame_yuyv(1, reinterpret_cast<std::uint8_t*>(px.data()), 1280).ok());
  CHECK(px == empty->substr(bytes, bytes));  // empty-scene frame 1
  for (int i = 0; i < 3; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "/top/frame_%04d.yuyv", i);
    auto frame = hal::read_file(st + name);
    REQUIRE(frame.ok());
    REQUIRE(f.read_frame_yuyv(2 + i, reinterpret_cast<std::uint8_t*>(px.data()), 1280).ok());
    CHECK(px == *frame);  // lossless
  }
  auto txt = hal::read_file(out + "/recording.txt");
  REQUIRE(txt.ok());
  CHECK(txt->find("width 640\nheight 480\nfps 25\ncameras 1\n") == 0);
}
