// The sim board's virtual cameras behind the hal::CameraSource interface:
// timeline (empty frames, then the motion forth and back), synchronized
// timestamps, configuration adjustment, unplug -> Lost -> reconnect, skipped
// frames. A small rig (the paper rig at 1/10 resolution) keeps it cheap.
#include <catch2/catch.hpp>

#include <cerrno>
#include <cstring>
#include <memory>

#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/virtual_camera.hpp"

using namespace hullcap;

namespace {
std::shared_ptr<sim::VirtualFeed> small_feed() {
  auto rig = hal::load_rig_file(std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig");
  REQUIRE(rig.ok());
  Rig small = *rig;
  small.cameras.resize(2);
  for (auto& c : small.cameras) {
    auto& in = c.intrinsics;
    in.width = 64;
    in.height = 48;
    in.fx /= 10;
    in.fy /= 10;
    in.cx = (in.cx + 0.5) / 10 - 0.5;
    in.cy = (in.cy + 0.5) / 10 - 0.5;
  }
  sim::GroundTruthMotion motion;
  motion.name = "standing";
  motion.shape = body::default_body_shape();
  for (int i = 0; i < 4; ++i) {
    body::Pose p = body::Pose::Zero();
    p[body::kRootZ] = 1.0;
    p[body::kRootX] = 0.1 * i;
    motion.poses.push_back(p);
  }
  sim::VirtualFeedOptions o;
  o.empty_frames = 3;
  auto feed = std::make_shared<sim::VirtualFeed>();
  REQUIRE(feed->init(o, &small, &motion).ok());
  return feed;
}
}  // namespace

TEST_CASE("virtual feed timeline: empty scene first, then the motion forth and back") {
  auto feed = small_feed();
  CHECK(feed->camera_count() == 2);
  CHECK(feed->period_ns() == 40'000'000);
  int expect[] = {-1, -1, -1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2};
  for (int n = 0; n < 14; ++n) CHECK(feed->pose_index(std::uint64_t(n)) == expect[n]);
  // The performer changes the image; the empty frames differ only by noise.
  const std::size_t bytes = 64 * 48 * 2;
  auto changed = [&](std::uint64_t a, std::uint64_t b) {  // pixels whose Y differs by > 30 levels
    int n = 0;
    for (std::size_t i = 0; i < bytes; i += 2) n += std::abs(int(feed->pixels(0, a)[i]) - int(feed->pixels(0, b)[i])) > 30;
    return n;
  };
  CHECK(changed(3, 0) > 20);  // the performer
  CHECK(changed(1, 0) < 3);   // noise only
  feed->show_empty(20, 5);
  CHECK(feed->pose_index(20) == -1);
  CHECK(feed->pose_index(24) == -1);
  CHECK(feed->pose_index(25) >= 0);
}

TEST_CASE("virtual cameras: adjusted configuration, synchronized timestamps, unplug and reconnect") {
  auto feed = small_feed();
  sim::register_virtual_camera_backend(feed);
  auto a = hal::open_camera("virtual:0");
  auto b = hal::open_camera("virtual:1");
  REQUIRE(a.ok());
  REQUIRE(b.ok());
  CHECK_FALSE(hal::open_camera("virtual:2").ok());  // the rig has 2 cameras
  hal::CameraConfig cfg;                             // 640x480 asked
  CHECK((*a)->validate(cfg) == hal::ConfigStatus::kAdjusted);
  CHECK(cfg.width == 64);
  CHECK(cfg.height == 48);
  CHECK(cfg.fps == Approx(25));
  cfg.buffer_count = 16;  // a slow test thread must not make the camera skip ahead
  REQUIRE((*a)->init(cfg).ok());
  REQUIRE((*b)->init(cfg).ok());
  REQUIRE((*a)->start().ok());
  REQUIRE((*b)->start().ok());
  hal::CameraFrame fa, fb;
  REQUIRE((*a)->dequeue(fa, 1000) == 0);
  REQUIRE((*b)->dequeue(fb, 1000) == 0);
  // Same frame number, same capture time (hardware-synchronized cameras).
  while (fb.sequence < fa.sequence) REQUIRE((*b)->dequeue(fb, 1000) == 0);
  while (fa.sequence < fb.sequence) REQUIRE((*a)->dequeue(fa, 1000) == 0);
  CHECK(fa.timestamp_ns == fb.timestamp_ns);
  CHECK(fa.image.width == 64);
  hal::CameraFrame next;
  REQUIRE((*a)->dequeue(next, 1000) == 0);
  CHECK(next.sequence == fa.sequence + 1);
  CHECK(next.timestamp_ns - fa.timestamp_ns == 40'000'000);

  feed->set_unplugged(1, true);
  CHECK((*b)->dequeue(fb, 100) == -ENODEV);
  CHECK((*b)->state() == hal::CameraState::kLost);
  CHECK((*b)->counters().lost_events == 1);
  CHECK((*b)->reconnect() == -ENODEV);  // still unplugged
  CHECK((*a)->dequeue(fa, 1000) == 0);  // the other camera is not affected
  feed->set_unplugged(1, false);
  CHECK((*b)->reconnect() == 0);
  CHECK((*b)->state() == hal::CameraState::kStreaming);
  CHECK((*b)->counters().reconnects == 1);
  REQUIRE((*b)->dequeue(fb, 1000) == 0);

  // Skipped frames never arrive; the sequence jumps over them.
  std::uint64_t from = std::uint64_t(fb.sequence) + 3;
  feed->skip_frames(1, from, 2);
  std::uint32_t last = fb.sequence;
  for (int i = 0; i < 5; ++i) {
    REQUIRE((*b)->dequeue(fb, 1000) == 0);
    CHECK((fb.sequence < from || fb.sequence >= from + 2));
    CHECK(fb.sequence > last);
    last = fb.sequence;
  }
}

TEST_CASE("virtual cameras: next_frame_ns says when the next frame is due, so a capture loop can sleep until then") {
  auto feed = small_feed();
  sim::register_virtual_camera_backend(feed);
  auto a = hal::open_camera("virtual:0");
  REQUIRE(a.ok());
  CHECK((*a)->next_frame_ns() == -1);  // not streaming
  hal::CameraConfig cfg;
  (void)(*a)->validate(cfg);
  cfg.buffer_count = 16;
  REQUIRE((*a)->init(cfg).ok());
  REQUIRE((*a)->start().ok());
  hal::CameraFrame f;
  for (int i = 0; i < 3; ++i) {
    const std::int64_t due = (*a)->next_frame_ns();
    REQUIRE(due > 0);
    REQUIRE((*a)->dequeue(f, 1000) == 0);
    CHECK(f.timestamp_ns == due);  // camera 0: no per-camera offset
    CHECK((*a)->next_frame_ns() == due + 40'000'000);
    // Not due yet: a poll (timeout 0) finds nothing before that time.
    if (hal::monotonic_ns() < (*a)->next_frame_ns() - 5'000'000) CHECK((*a)->dequeue(f, 0) == -ETIMEDOUT);
  }
  (*a)->stop();
  CHECK((*a)->next_frame_ns() == -1);
}
