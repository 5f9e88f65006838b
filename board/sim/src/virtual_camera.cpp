// The simulated board's cameras: a studio rendering replayed from memory.
#include "hullcap/sim/virtual_camera.hpp"

#include <errno.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdlib>
#include <mutex>
#include <thread>

#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/rig_file.hpp"

namespace hullcap::sim {

namespace {
constexpr int kMaxFeedCameras = 16;

std::string default_shared_dir() {
  if (const char* s = std::getenv("HULLCAP_SHARED_DIR"); s && *s) return s;
  if (const char* s = std::getenv("HULLCAP_SOURCE_DIR"); s && *s) return std::string(s) + "/../shared";
#ifdef HULLCAP_SIM_SOURCE_DIR
  return std::string(HULLCAP_SIM_SOURCE_DIR) + "/../shared";
#else
  return "../shared";
#endif
}
}  // namespace

struct VirtualFeed::Impl {
  VirtualFeedOptions options;
  Rig rig;
  GroundTruthMotion motion;
  int motion_frames = 0;
  std::int64_t period_ns = 40'000'000;
  // frames[camera][i]: i < empty: empty scene i; else motion frame i - empty.
  std::vector<std::vector<std::vector<std::uint8_t>>> frames;
  double render_seconds = 0;
  std::size_t bytes = 0;
  std::atomic<std::uint64_t> empty_from{0};
  std::atomic<int> empty_count{0};
  std::array<std::atomic<bool>, kMaxFeedCameras> unplugged{};
  std::array<std::atomic<bool>, kMaxFeedCameras> unplug_after_frame{};
  std::array<std::atomic<std::uint64_t>, kMaxFeedCameras> skip_from{};
  std::array<std::atomic<int>, kMaxFeedCameras> skip_count{};
};

VirtualFeed::VirtualFeed() : impl_(std::make_unique<Impl>()) {}
VirtualFeed::~VirtualFeed() = default;

Status VirtualFeed::init(const VirtualFeedOptions& options, const Rig* rig, const GroundTruthMotion* motion) {
  auto& m = *impl_;
  m.options = options;
  if (options.empty_frames < 1) return make_error("virtual cameras", "empty_frames", "need at least 1 empty frame");
  if (rig) {
    m.rig = *rig;
  } else {
    std::string path = options.rig_path.empty() ? hal::default_rig_path() : options.rig_path;
    auto loaded = hal::load_rig_file(path);
    if (!loaded.ok()) return loaded.error();
    m.rig = std::move(loaded.value());
  }
  if (m.rig.cameras.empty() || int(m.rig.cameras.size()) > kMaxFeedCameras)
    return make_error("virtual cameras", "rig", "rig must have 1.." + std::to_string(kMaxFeedCameras) + " cameras");
  if (motion) {
    m.motion = *motion;
  } else {
    std::string shared = options.shared_dir.empty() ? default_shared_dir() : options.shared_dir;
    auto loaded = load_benchmark_sequence(options.sequence, shared);
    if (!loaded.ok()) return loaded.error();
    m.motion = std::move(loaded.value());
  }
  if (m.motion.poses.empty()) return make_error("virtual cameras", m.motion.name, "motion has no frames");
  m.motion_frames = int(m.motion.poses.size());
  if (options.max_motion_frames > 0) m.motion_frames = std::min(m.motion_frames, options.max_motion_frames);
  double fps = m.motion.fps > 0 ? m.motion.fps : 25.0;
  if (!(options.speed >= 0.01 && options.speed <= 1000)) return make_error("virtual cameras", "speed", "expected 0.01..1000");
  m.period_ns = std::int64_t(1e9 / (fps * options.speed) + 0.5);

  const int cams = int(m.rig.cameras.size());
  const int per_cam = options.empty_frames + m.motion_frames;
  m.frames.assign(std::size_t(cams), {});
  m.bytes = 0;
  for (int c = 0; c < cams; ++c) {
    const auto& in = m.rig.cameras[std::size_t(c)].intrinsics;
    std::size_t bytes = std::size_t(in.width) * std::size_t(in.height) * 2;
    m.frames[std::size_t(c)].assign(std::size_t(per_cam), std::vector<std::uint8_t>(bytes));
    m.bytes += bytes * std::size_t(per_cam);
  }

  // Render every (camera, frame) once; jobs split over threads, one Studio each.
  auto t0 = std::chrono::steady_clock::now();
  StudioOptions so = options.studio;
  so.frame_rate_hz = fps;
  const int threads = std::max(1, std::min(options.render_threads, 8));
  const int jobs = cams * per_cam;
  std::atomic<int> next_job{0};
  std::mutex error_mutex;
  Status first_error;
  auto worker = [&]() {
    Studio studio;
    Status st = studio.init(m.rig, m.motion.shape, so);
    if (!st.ok()) {
      std::lock_guard<std::mutex> lock(error_mutex);
      if (first_error.ok()) first_error = st;
      return;
    }
    for (;;) {
      int j = next_job.fetch_add(1);
      if (j >= jobs) break;
      // Frame-major order so one Studio reuses its cached pose across cameras.
      int frame = j / cams, cam = j % cams;
      std::uint8_t* out = m.frames[std::size_t(cam)][std::size_t(frame)].data();
      if (frame < options.empty_frames) {
        studio.render_empty(cam, frame, out);
      } else {
        int p = frame - options.empty_frames;
        studio.render(cam, m.motion.poses[std::size_t(p)], frame, out, MaskView{}, MaskView{});
      }
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  if (!first_error.ok()) return first_error;
  m.render_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  for (auto& u : m.unplugged) u = false;
  for (auto& u : m.unplug_after_frame) u = false;
  for (auto& s : m.skip_count) s = 0;
  m.empty_count = 0;
  start_ns_ = 0;
  return {};
}

int VirtualFeed::camera_count() const { return int(impl_->rig.cameras.size()); }
int VirtualFeed::width(int c) const { return impl_->rig.cameras[std::size_t(c)].intrinsics.width; }
int VirtualFeed::height(int c) const { return impl_->rig.cameras[std::size_t(c)].intrinsics.height; }
double VirtualFeed::fps() const { return 1e9 / double(impl_->period_ns); }
std::int64_t VirtualFeed::period_ns() const { return impl_->period_ns; }
const Rig& VirtualFeed::rig() const { return impl_->rig; }
const GroundTruthMotion& VirtualFeed::motion() const { return impl_->motion; }
const VirtualFeedOptions& VirtualFeed::options() const { return impl_->options; }
double VirtualFeed::render_seconds() const { return impl_->render_seconds; }
std::size_t VirtualFeed::memory_bytes() const { return impl_->bytes; }

void VirtualFeed::start_clock(std::int64_t start_ns) {
  std::int64_t expected = 0;
  start_ns_.compare_exchange_strong(expected, start_ns);
}

int VirtualFeed::pose_index(std::uint64_t n) const {
  const auto& m = *impl_;
  const std::uint64_t empty = std::uint64_t(m.options.empty_frames);
  if (n < empty) return -1;
  std::uint64_t from = m.empty_from.load();
  int count = m.empty_count.load();
  if (count > 0 && n >= from && n < from + std::uint64_t(count)) return -1;
  std::uint64_t k = n - empty;
  const std::uint64_t L = std::uint64_t(m.motion_frames);
  if (m.options.ping_pong && L > 1) {
    const std::uint64_t P = 2 * L - 2;
    std::uint64_t r = k % P;
    return int(r < L ? r : P - r);
  }
  return int(k % L);
}

const std::uint8_t* VirtualFeed::pixels(int camera, std::uint64_t n) const {
  const auto& m = *impl_;
  int p = pose_index(n);
  std::size_t index = p < 0 ? std::size_t(n % std::uint64_t(m.options.empty_frames))
                            : std::size_t(m.options.empty_frames + p);
  return m.frames[std::size_t(camera)][index].data();
}

std::int64_t VirtualFeed::frame_at(std::int64_t timestamp_ns) const {
  std::int64_t s = start_ns_.load();
  std::int64_t d = timestamp_ns - s;
  return (d + impl_->period_ns / 2) / impl_->period_ns;
}

void VirtualFeed::show_empty(std::uint64_t from, int count) {
  impl_->empty_count = 0;
  impl_->empty_from = from;
  impl_->empty_count = count;
}

void VirtualFeed::set_unplugged(int camera, bool u) {
  if (camera >= 0 && camera < kMaxFeedCameras) impl_->unplugged[std::size_t(camera)] = u;
}
void VirtualFeed::unplug_after_next_frame(int camera) {
  if (camera >= 0 && camera < kMaxFeedCameras) impl_->unplug_after_frame[std::size_t(camera)] = true;
}
bool VirtualFeed::take_unplug_after_frame(int camera) {
  return camera >= 0 && camera < kMaxFeedCameras && impl_->unplug_after_frame[std::size_t(camera)].exchange(false);
}
bool VirtualFeed::unplugged(int camera) const {
  return camera >= 0 && camera < kMaxFeedCameras && impl_->unplugged[std::size_t(camera)].load();
}
void VirtualFeed::skip_frames(int camera, std::uint64_t from, int count) {
  if (camera < 0 || camera >= kMaxFeedCameras) return;
  impl_->skip_count[std::size_t(camera)] = 0;
  impl_->skip_from[std::size_t(camera)] = from;
  impl_->skip_count[std::size_t(camera)] = count;
}
bool VirtualFeed::skipped(int camera, std::uint64_t n) const {
  if (camera < 0 || camera >= kMaxFeedCameras) return false;
  int count = impl_->skip_count[std::size_t(camera)].load();
  std::uint64_t from = impl_->skip_from[std::size_t(camera)].load();
  return count > 0 && n >= from && n < from + std::uint64_t(count);
}

// ---------------------------------------------------------------------------

namespace {

class VirtualCamera final : public hal::CameraSource {
 public:
  VirtualCamera(std::shared_ptr<VirtualFeed> feed, int camera)
      : feed_(std::move(feed)), camera_(camera), name_("virtual:" + std::to_string(camera)) {}

  const std::string& name() const override { return name_; }
  const hal::CameraConfig& config() const override { return config_; }
  const hal::CameraCounters& counters() const override { return counters_; }
  const std::string& last_error() const override { return last_error_; }
  hal::CameraState state() const override { return state_; }

  hal::ConfigStatus validate(hal::CameraConfig& cfg) override {
    if (camera_ < 0 || camera_ >= feed_->camera_count()) {
      last_error_ = "no such camera in the rig";
      return hal::ConfigStatus::kInvalid;
    }
    hal::ConfigStatus s = hal::ConfigStatus::kValid;
    if (cfg.width != feed_->width(camera_) || cfg.height != feed_->height(camera_) ||
        cfg.format != hal::PixelFormat::kYuyv || std::abs(cfg.fps - feed_->fps()) > 1e-6) {
      cfg.width = feed_->width(camera_);
      cfg.height = feed_->height(camera_);
      cfg.format = hal::PixelFormat::kYuyv;
      cfg.fps = feed_->fps();
      s = hal::ConfigStatus::kAdjusted;
    }
    return s;
  }

  Status init(const hal::CameraConfig& cfg) override {
    hal::CameraConfig c = cfg;
    if (validate(c) == hal::ConfigStatus::kInvalid) return make_error(name_, "", last_error_);
    if (c.width != cfg.width || c.height != cfg.height)
      return make_error(name_, "", "the rig's camera is " + std::to_string(c.width) + "x" + std::to_string(c.height));
    config_ = c;
    if (config_.buffer_count < 2) config_.buffer_count = 2;
    state_ = hal::CameraState::kConfigured;
    return {};
  }

  Status start() override {
    if (state_ != hal::CameraState::kConfigured) return make_error(name_, "", "start() before init()");
    std::int64_t now = hal::monotonic_ns();
    // The first camera sets a common start a little ahead, so every camera
    // of the rig starts on the same frame 0.
    feed_->start_clock(now + feed_->period_ns());
    next_ = std::max<std::int64_t>(0, current_frame(now));
    state_ = hal::CameraState::kStreaming;
    return {};
  }
  void stop() override {
    if (state_ == hal::CameraState::kStreaming) state_ = hal::CameraState::kConfigured;
  }

  int dequeue(hal::CameraFrame& out, int timeout_ms) override {
    if (state_ == hal::CameraState::kStreaming && feed_->unplugged(camera_)) lose("device lost: unplugged (simulated)");
    if (state_ == hal::CameraState::kLost || state_ == hal::CameraState::kReconnecting) return -ENODEV;
    if (state_ != hal::CameraState::kStreaming) return -EINVAL;
    const std::int64_t period = feed_->period_ns();
    const std::int64_t now = hal::monotonic_ns();
    // A consumer far behind: the driver's pool would have overflowed and the
    // oldest frames been lost. Jump ahead like a real driver does.
    std::int64_t newest = current_frame(now);
    if (newest - next_ >= config_.buffer_count) {
      std::int64_t resume = newest - config_.buffer_count + 1;
      counters_.sequence_gaps += std::uint64_t(resume - next_);
      next_ = resume;
    }
    while (feed_->skipped(camera_, std::uint64_t(next_))) ++next_;
    const std::int64_t due = feed_->start_ns() + next_ * period;
    if (due > now) {
      if (due - now > std::int64_t(timeout_ms) * 1'000'000) {
        if (timeout_ms > 0) hal::sleep_for_ns(std::int64_t(timeout_ms) * 1'000'000);
        ++counters_.timeouts;
        return -ETIMEDOUT;
      }
      hal::sleep_until_ns(due);
    }
    out.image = YuyvView{feed_->pixels(camera_, std::uint64_t(next_)), config_.width, config_.height,
                         std::ptrdiff_t(config_.width) * 2};
    out.timestamp_ns = due + camera_ * feed_->options().jitter_ns;
    out.sequence = std::uint32_t(next_);
    out.buffer_index = 0;
    out.bytes_used = std::uint32_t(config_.width * config_.height * 2);
    ++next_;
    ++counters_.frames;
    if (feed_->take_unplug_after_frame(camera_)) feed_->set_unplugged(camera_, true);
    return 0;
  }

  // As V4L2's QBUF on a removed device: the frame was good, the camera is
  // lost now.
  void requeue(const hal::CameraFrame&) override {
    if (state_ == hal::CameraState::kStreaming && feed_->unplugged(camera_)) {
      ++counters_.requeue_failures;
      lose("device lost: unplugged (simulated, at requeue)");
    }
  }

  std::int64_t next_frame_ns() const override {
    if (state_ != hal::CameraState::kStreaming) return -1;
    // Skipped frames (a simulated drop) are not delivered: due later, and
    // being woken early only costs one more pass.
    return feed_->start_ns() + next_ * feed_->period_ns();
  }

  int reconnect() override {
    if (state_ == hal::CameraState::kStreaming) return 0;
    if (state_ != hal::CameraState::kLost) return -EINVAL;
    if (feed_->unplugged(camera_)) return -ENODEV;
    state_ = hal::CameraState::kStreaming;
    next_ = std::max<std::int64_t>(0, current_frame(hal::monotonic_ns()) + 1);
    ++counters_.reconnects;
    last_error_.clear();
    return 0;
  }

 private:
  void lose(const char* reason) {
    state_ = hal::CameraState::kLost;
    ++counters_.lost_events;
    last_error_ = reason;
  }
  std::int64_t current_frame(std::int64_t now) const {
    std::int64_t d = now - feed_->start_ns();
    return d < 0 ? 0 : d / feed_->period_ns();
  }

  std::shared_ptr<VirtualFeed> feed_;
  int camera_;
  std::string name_;
  hal::CameraConfig config_;
  hal::CameraCounters counters_;
  hal::CameraState state_ = hal::CameraState::kIdle;
  std::string last_error_;
  std::int64_t next_ = 0;
};

std::mutex g_feed_mutex;
std::shared_ptr<VirtualFeed> g_feed;

Result<std::unique_ptr<hal::CameraSource>> make_from_spec(std::string_view location) {
  std::shared_ptr<VirtualFeed> feed;
  {
    std::lock_guard<std::mutex> lock(g_feed_mutex);
    feed = g_feed;
  }
  if (!feed) return make_error("virtual:" + std::string(location), "", "no virtual studio feed on this board");
  char* end = nullptr;
  std::string s(location);
  long k = std::strtol(s.c_str(), &end, 10);
  if (s.empty() || *end || k < 0 || k >= feed->camera_count())
    return make_error("virtual:" + s, "", "expected a camera index 0.." + std::to_string(feed->camera_count() - 1));
  return make_virtual_camera(feed, int(k));
}

}  // namespace

std::unique_ptr<hal::CameraSource> make_virtual_camera(std::shared_ptr<VirtualFeed> feed, int camera) {
  return std::make_unique<VirtualCamera>(std::move(feed), camera);
}

void register_virtual_camera_backend(std::shared_ptr<VirtualFeed> feed) {
  {
    std::lock_guard<std::mutex> lock(g_feed_mutex);
    g_feed = std::move(feed);
  }
  hal::register_camera_backend("virtual", &make_from_spec);
}

}  // namespace hullcap::sim
