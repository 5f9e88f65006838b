#pragma once
// The camera interface of the box (libcamera / ArduPilot AP_HAL style): one
// small abstract class, backends picked by name, the simulator implementing
// the very same interface so the firmware cannot tell which it runs on.
//
// Life cycle (no exceptions; errors are Status / negative errno):
//
//   auto cam = hal::open_camera("v4l2:/dev/video0");        // Result<unique_ptr>
//   hal::CameraConfig cfg{640, 480, 25.0};
//   if (cam.value()->validate(cfg) == hal::ConfigStatus::kInvalid) ...  // cfg may be adjusted
//   cam.value()->init(cfg);     // opens the device, negotiates, allocates the fixed buffer pool
//   cam.value()->start();       // streaming
//   hal::CameraFrame f;
//   int rc = cam.value()->dequeue(f, 50);   // 0, -ETIMEDOUT, -ENODEV (lost), -EPIPE (ended), ...
//   ... use f.image (valid until requeue) ...
//   cam.value()->requeue(f);    // give the buffer back to the driver
//   cam.value()->stop();
//
// A camera that disappears (ENODEV: unplugged, driver removed) goes to
// CameraState::kLost; the owner calls reconnect() now and then (it does not
// block for long) and the camera returns to kStreaming when the device is back
// with the same configuration. dequeue() on a lost camera returns -ENODEV at
// once, so a caller never waits forever for a camera that is gone.
//
// Spec strings ("scheme:location[?key=value&...]"), backends built in:
//   v4l2:/dev/video0        V4L2 mmap streaming (hal/src/camera_v4l2.cpp)
//   libcamera:0 | libcamera:<id>   libcamera (hal/src/camera_libcamera.cpp)
//   replay:DIR[?rate=native|fast][&loop=1][&camera=N]   frame folders (camera_replay.cpp)
//   virtual:N               the studio (board/sim: sim::register_virtual_camera_backend())
// Static libraries drop unreferenced self-registering objects, so backends
// are registered explicitly: register_builtin_camera_backends() (hal) and the
// board's own (the sim board adds "virtual"). That is also how a board picks
// which backends it has.

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/image.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::hal {

enum class PixelFormat : std::uint8_t {
  kYuyv,   // YUYV 4:2:2 packed: what the pipeline consumes
  kNv12,   // converted to YUYV by the backend (libcamera)
  kMjpeg,  // decoded to YUYV by the backend (V4L2 with libjpeg-turbo)
};
const char* pixel_format_name(PixelFormat f);

// What the owner asks for. validate() may adjust it to what the device can do.
struct CameraConfig {
  int width = 640;
  int height = 480;
  double fps = 25.0;
  PixelFormat format = PixelFormat::kYuyv;
  int buffer_count = 4;  // the fixed buffer pool (driver buffers)
};

enum class ConfigStatus : std::uint8_t {
  kValid,     // usable exactly as asked
  kAdjusted,  // usable after changes written back into the config (say which)
  kInvalid,   // not usable at all
};
const char* config_status_name(ConfigStatus s);

enum class CameraState : std::uint8_t {
  kIdle,          // constructed or stopped
  kConfigured,    // init() succeeded, not streaming
  kStreaming,
  kLost,          // the device went away (ENODEV) or failed hard
  kReconnecting,  // device back, being re-opened and re-negotiated
  kEnded,         // a finite source (replay without loop) has no more frames
};
const char* camera_state_name(CameraState s);

// One captured frame. `image` points into a buffer of the camera's fixed
// pool (or the backend's conversion buffer) and is valid until requeue().
struct CameraFrame {
  YuyvView image;
  std::int64_t timestamp_ns = 0;  // the driver's capture time, CLOCK_MONOTONIC
  std::uint32_t sequence = 0;     // the driver's frame counter
  int buffer_index = -1;          // for requeue()
  std::uint32_t bytes_used = 0;   // payload size the driver reported
};

// Counted, never thrown.
struct CameraCounters {
  std::uint64_t frames = 0;          // dequeued
  std::uint64_t sequence_gaps = 0;   // frames the driver skipped (sequence jumps)
  std::uint64_t timeouts = 0;        // dequeue() that timed out
  std::uint64_t errors = 0;          // failed ioctls, short or corrupt frames
  std::uint64_t lost_events = 0;     // transitions into kLost
  std::uint64_t reconnects = 0;      // successful reconnections
  std::uint64_t requeue_failures = 0;
};

class CameraSource {
 public:
  virtual ~CameraSource() = default;

  // The spec it was opened with ("v4l2:/dev/video0"); for logs and status.
  virtual const std::string& name() const = 0;

  // Checks a requested configuration against the device; may write the
  // nearest usable values back (kAdjusted). May open the device briefly.
  virtual ConfigStatus validate(CameraConfig& config) = 0;
  // Opens, negotiates and allocates the fixed buffer pool. After init the
  // configuration actually in use is config().
  virtual Status init(const CameraConfig& config) = 0;
  virtual Status start() = 0;
  virtual void stop() = 0;

  // Waits at most timeout_ms (0: poll) for the next frame.
  // Returns 0 (frame in `out`), -ETIMEDOUT, -ENODEV (lost), -EPIPE (ended),
  // or another negative errno.
  virtual int dequeue(CameraFrame& out, int timeout_ms) = 0;
  // Gives the frame's buffer back. Every dequeued frame must be requeued.
  virtual void requeue(const CameraFrame& frame) = 0;

  // When kLost: one attempt to reopen the device with the same configuration
  // (bounded time). Returns 0 when streaming again, negative errno otherwise.
  virtual int reconnect() = 0;

  // The pollable file descriptor of a streaming device, or -1 (not pollable).
  virtual int fd() const { return -1; }
  // A source that paces itself by the clock instead of an fd (virtual
  // cameras, a replay at its own rate): the monotonic time its next frame is
  // due, so that a capture loop can sleep until then. -1: not known (a
  // pollable device, a fast replay, not streaming).
  virtual std::int64_t next_frame_ns() const { return -1; }

  virtual CameraState state() const = 0;
  virtual const CameraConfig& config() const = 0;
  virtual const CameraCounters& counters() const = 0;
  // Human-readable reason for the last error or state change ("" if none).
  virtual const std::string& last_error() const = 0;
};

// ---- backends by name -------------------------------------------------------

// A backend makes a camera from the part of the spec after "scheme:".
using CameraFactory = Result<std::unique_ptr<CameraSource>> (*)(std::string_view location);

// Returns false if the scheme is already taken.
bool register_camera_backend(std::string_view scheme, CameraFactory factory);
// v4l2, libcamera (when built with it), replay.
void register_builtin_camera_backends();
std::vector<std::string> camera_backends();

// "scheme:location" -> a camera (not yet initialized). An unknown scheme or
// a malformed spec is an Error naming the spec.
Result<std::unique_ptr<CameraSource>> open_camera(std::string_view spec);
// Comma-separated specs; "v4l2:/dev/video0,/dev/video1" repeats the scheme.
Result<std::vector<std::string>> split_camera_specs(std::string_view list);

// Ids of the cameras libcamera enumerates (an error when hal was built
// without libcamera or its camera manager does not start). An empty list is
// not an error: no camera is attached.
Result<std::vector<std::string>> libcamera_camera_ids();

// ---- helpers for backends and replay ---------------------------------------

// Mean luminance (Y) of a YUYV frame, sampling every `step`-th pixel pair.
double mean_luminance(const YuyvView& image, int step = 4);

// Light-flash synchronization of unsynchronized recordings (paper section
// 5.2): the index of the first frame whose mean luminance rises by more than
// `jump` (0..255 scale) over the mean of the frames before it, or -1.
int find_light_flash(const std::vector<double>& mean_luminance_per_frame, double jump = 25.0);

// NV12 (Y plane + interleaved UV plane) -> YUYV, into a caller-owned buffer.
void nv12_to_yuyv(const std::uint8_t* y_plane, std::ptrdiff_t y_stride, const std::uint8_t* uv_plane,
                  std::ptrdiff_t uv_stride, int width, int height, std::uint8_t* yuyv,
                  std::ptrdiff_t yuyv_stride);

}  // namespace hullcap::hal
