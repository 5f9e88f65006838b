// The libcamera backend on a machine with no camera (this VM, the emulated
// board): what can honestly run without a sensor. Enumeration gives a clear
// "no camera" state (an empty list, not an error); every spec form is a
// clean error naming libcamera; the source never blocks, never claims to
// stream, counts nothing; many sources share the one CameraManager. The
// capture path (configure, requests, NV12 -> YUYV, removal -> Lost) needs a
// libcamera camera and has not run (docs/recording-and-replay.md).
#include <catch2/catch.hpp>

#include <algorithm>
#include <cerrno>
#include <string>
#include <vector>

#include "hullcap/hal/camera_source.hpp"

using namespace hullcap;

namespace {
bool have_libcamera_backend() {
  hal::register_builtin_camera_backends();
  auto names = hal::camera_backends();
  return std::find(names.begin(), names.end(), "libcamera") != names.end();
}
}  // namespace

TEST_CASE("libcamera enumeration with no camera attached: an empty list, a clear state, repeatable") {
  if (!have_libcamera_backend()) {
    auto ids = hal::libcamera_camera_ids();
    REQUIRE_FALSE(ids.ok());
    CHECK(ids.error().text() == "libcamera: hal was built without libcamera");
    return;
  }
  for (int i = 0; i < 3; ++i) {
    auto ids = hal::libcamera_camera_ids();
    INFO((ids.ok() ? "" : ids.error().text()));
    REQUIRE(ids.ok());  // the camera manager starts; no camera is not an error
    if (!ids->empty()) {
      WARN("this machine has a libcamera camera (" << ids->front() << "): the no-camera checks do not apply");
      return;
    }
  }
}

TEST_CASE("libcamera sources with no camera: every spec form is a clean error, nothing blocks or streams") {
  if (!have_libcamera_backend()) return;
  auto ids = hal::libcamera_camera_ids();
  REQUIRE(ids.ok());
  if (!ids->empty()) return;
  const std::vector<std::string> specs = {"libcamera:0", "libcamera:", "libcamera:3",
                                          "libcamera:/base/soc/i2c0mux/i2c@1/imx219@10", "libcamera:-1"};
  for (const auto& spec : specs) {
    INFO(spec);
    auto cam = hal::open_camera(spec);
    REQUIRE(cam.ok());  // opening is lazy: the device is looked up at validate/init
    auto& c = **cam;
    CHECK(c.name() == (spec == "libcamera:" ? "libcamera:0" : spec));
    CHECK(c.state() == hal::CameraState::kIdle);
    hal::CameraConfig cfg;
    CHECK(c.validate(cfg) == hal::ConfigStatus::kInvalid);
    CHECK(c.last_error() == "libcamera found no cameras");
    CHECK(cfg.width == 640);  // an invalid validate leaves the request alone
    Status st = c.init(cfg);
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().text() == c.name() + ": libcamera found no cameras");
    CHECK(c.state() == hal::CameraState::kIdle);
    CHECK_FALSE(c.start().ok());
    CHECK(c.state() == hal::CameraState::kIdle);
    hal::CameraFrame f;
    CHECK(c.dequeue(f, 1000) == -EINVAL);  // not streaming: returns at once, no wait
    c.requeue(f);                          // harmless
    c.stop();
    CHECK(c.fd() == -1);
    CHECK(c.reconnect() == -ENODEV);  // nothing to come back to
    const auto& n = c.counters();
    CHECK(n.frames == 0);
    CHECK(n.timeouts == 0);
    CHECK(n.errors == 0);
    CHECK(n.reconnects == 0);
  }
  // Many sources made and dropped share the one CameraManager; enumeration
  // still works afterwards.
  for (int i = 0; i < 20; ++i) {
    auto cam = hal::open_camera("libcamera:0");
    REQUIRE(cam.ok());
    hal::CameraConfig cfg;
    (*cam)->validate(cfg);
  }
  auto again = hal::libcamera_camera_ids();
  REQUIRE(again.ok());
  CHECK(again->empty());
}
