#pragma once
// The simulated board's cameras: the virtual studio (studio.hpp) rendering a
// ground-truth motion from a rig, behind the very same hal::CameraSource
// interface as V4L2, so the firmware cannot tell which it runs on.
//
//   sim::VirtualFeedOptions o;               // linear_walk, default rig, 30 empty frames
//   auto feed = std::make_shared<sim::VirtualFeed>();
//   if (auto st = feed->init(o); !st) ...    // renders everything ONCE, into memory
//   sim::register_virtual_camera_backend(feed);
//   auto cam = hal::open_camera("virtual:2");   // camera 2 of the rig
//
// Rendering happens in init() (start-up, on `render_threads` threads, one
// Studio each), so it does not count against the box's processing budget;
// dequeue() only paces by the clock and hands out pointers into the feed.
// Timeline (shared by all cameras, frame n due at start_ns + n * period):
//   n < empty_frames                    the empty scene (background learning)
//   then the motion, in a loop: forth and back (ping_pong, no jump at the
//   loop point) or restarting at frame 0.
// All cameras stamp frame n with the same time (+ optional per-camera
// jitter), like hardware-synchronized cameras.
//
// Fault injection (tests, `hullcapd --sim-fault`): unplug a camera (its
// dequeue returns -ENODEV and it goes kLost until plugged back and
// reconnect() is called), or make a camera skip frames.

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "hullcap/core/result.hpp"
#include "hullcap/core/rig.hpp"
#include "hullcap/hal/camera_source.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "hullcap/sim/studio.hpp"

namespace hullcap::sim {

struct VirtualFeedOptions {
  std::string sequence = "linear_walk";  // a benchmark sequence name
  std::string shared_dir;                // "" = $HULLCAP_SHARED_DIR or <source>/../shared
  std::string rig_path;                  // "" = hal::default_rig_path()
  int empty_frames = 30;                 // empty-scene frames rendered (and shown first)
  int max_motion_frames = 0;             // 0 = the whole sequence
  bool ping_pong = true;                 // loop forth and back
  int render_threads = 2;
  std::int64_t jitter_ns = 0;            // per-camera timestamp offset step (camera k: k * jitter)
  double speed = 1.0;                    // > 1: frames come that many times faster than real time
  StudioOptions studio;                  // seed, noise, shadows
};

class VirtualFeed {
 public:
  VirtualFeed();
  ~VirtualFeed();
  VirtualFeed(const VirtualFeed&) = delete;
  VirtualFeed& operator=(const VirtualFeed&) = delete;

  // Loads rig and motion and renders every frame. `rig` overrides rig_path;
  // `motion` overrides the sequence (tests).
  Status init(const VirtualFeedOptions& options, const Rig* rig = nullptr, const GroundTruthMotion* motion = nullptr);

  int camera_count() const;
  int width(int camera) const;
  int height(int camera) const;
  double fps() const;
  std::int64_t period_ns() const;
  const Rig& rig() const;
  const GroundTruthMotion& motion() const;
  const VirtualFeedOptions& options() const;
  double render_seconds() const;  // what init() spent rendering (wall)
  std::size_t memory_bytes() const;

  // Timeline. The first camera to start() sets the start time.
  void start_clock(std::int64_t start_ns);
  std::int64_t start_ns() const { return start_ns_.load(); }
  bool clock_started() const { return start_ns_.load() != 0; }
  // Index of the pose shown at frame n, or -1 for an empty-scene frame.
  int pose_index(std::uint64_t frame_number) const;
  // The frame n of a camera: pixels (w*h*2, YUYV, valid for the feed's life).
  const std::uint8_t* pixels(int camera, std::uint64_t frame_number) const;
  // Frame number whose due time is nearest to a timestamp of camera 0.
  std::int64_t frame_at(std::int64_t timestamp_ns) const;

  // Shows the empty scene from frame `from` for `count` frames (background
  // learning on command: the performer "leaves the room").
  void show_empty(std::uint64_t from, int count);

  // Fault injection.
  void set_unplugged(int camera, bool unplugged);
  bool unplugged(int camera) const;
  // Unplugs the camera right after its next frame is delivered, before the
  // frame is given back: the device lost at requeue, not at dequeue.
  void unplug_after_next_frame(int camera);
  bool take_unplug_after_frame(int camera);  // the camera's side of it
  // Camera skips frames [from, from + count) (they never arrive).
  void skip_frames(int camera, std::uint64_t from, int count);
  bool skipped(int camera, std::uint64_t frame_number) const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
  std::atomic<std::int64_t> start_ns_{0};
};

// A camera of the feed (not yet initialized).
std::unique_ptr<hal::CameraSource> make_virtual_camera(std::shared_ptr<VirtualFeed> feed, int camera);
// Registers scheme "virtual" ("virtual:K" = camera K of this feed); a later
// call replaces the feed used by new cameras.
void register_virtual_camera_backend(std::shared_ptr<VirtualFeed> feed);

}  // namespace hullcap::sim
