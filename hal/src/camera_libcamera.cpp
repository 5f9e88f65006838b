// libcamera backend (Debian's libcamera 0.0.3): enumerate cameras, configure
// one YUYV or NV12 stream (NV12 converted to YUYV here), the same
// CameraSource interface. Spec: libcamera:INDEX or libcamera:<camera id>.
// This machine has no cameras, so the host test checks the clean error; the
// capture path runs on a board with a libcamera-supported sensor.
#if defined(HULLCAP_HAVE_LIBCAMERA)

#include <errno.h>
#include <sys/mman.h>

#include <chrono>
#include <condition_variable>
#include <cstdlib>
#include <deque>
#include <libcamera/libcamera.h>
#include <mutex>
#include <vector>

#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/clock.hpp"

namespace hullcap::hal {
namespace {

// One CameraManager per process (libcamera's rule).
struct Manager {
  std::mutex mutex;
  std::unique_ptr<libcamera::CameraManager> cm;
  int users = 0;
  int error = 0;
};
Manager& manager() {
  static Manager m;
  return m;
}
libcamera::CameraManager* acquire_manager(int& err) {
  auto& m = manager();
  std::lock_guard<std::mutex> lock(m.mutex);
  if (!m.cm) {
    m.cm = std::make_unique<libcamera::CameraManager>();
    m.error = m.cm->start();
    if (m.error) {
      m.cm.reset();
      err = m.error;
      return nullptr;
    }
  }
  ++m.users;
  err = 0;
  return m.cm.get();
}

class LibcameraSource final : public CameraSource {
 public:
  explicit LibcameraSource(std::string location) : location_(std::move(location)), name_("libcamera:" + location_) {}
  ~LibcameraSource() override { release(); }

  const std::string& name() const override { return name_; }
  const CameraConfig& config() const override { return config_; }
  const CameraCounters& counters() const override { return counters_; }
  const std::string& last_error() const override { return last_error_; }
  CameraState state() const override { return state_; }

  ConfigStatus validate(CameraConfig& cfg) override {
    if (!find_camera()) return ConfigStatus::kInvalid;
    bool acquired_here = false;
    if (!acquired_) {
      if (camera_->acquire() != 0) {
        last_error_ = "camera busy (acquire failed)";
        return ConfigStatus::kInvalid;
      }
      acquired_here = true;
    }
    auto conf = make_configuration(cfg);
    ConfigStatus s = ConfigStatus::kInvalid;
    if (conf) {
      auto st = conf->validate();
      if (st != libcamera::CameraConfiguration::Invalid) {
        const auto& sc = conf->at(0);
        s = st == libcamera::CameraConfiguration::Valid ? ConfigStatus::kValid : ConfigStatus::kAdjusted;
        cfg.width = int(sc.size.width);
        cfg.height = int(sc.size.height);
        cfg.buffer_count = int(sc.bufferCount);
        if (sc.pixelFormat == libcamera::formats::NV12) cfg.format = PixelFormat::kNv12;
        else if (sc.pixelFormat == libcamera::formats::YUYV) cfg.format = PixelFormat::kYuyv;
        else s = ConfigStatus::kInvalid;
      } else {
        last_error_ = "configuration invalid";
      }
    }
    if (acquired_here) camera_->release();
    return s;
  }

  Status init(const CameraConfig& requested) override {
    release();
    config_ = requested;
    if (!find_camera()) return make_error(name_, "", last_error_);
    if (camera_->acquire() != 0) return fail("camera busy (acquire failed)");
    acquired_ = true;
    conf_ = make_configuration(config_);
    if (!conf_ || conf_->validate() == libcamera::CameraConfiguration::Invalid) return fail("configuration invalid");
    auto& sc = conf_->at(0);
    if (int(sc.size.width) != config_.width || int(sc.size.height) != config_.height)
      return fail("camera offers " + sc.size.toString() + " instead of the requested size");
    if (sc.pixelFormat == libcamera::formats::NV12) config_.format = PixelFormat::kNv12;
    else if (sc.pixelFormat == libcamera::formats::YUYV) config_.format = PixelFormat::kYuyv;
    else return fail("camera offers neither YUYV nor NV12");
    if (camera_->configure(conf_.get()) != 0) return fail("configure failed");
    stream_ = sc.stream();
    stride_ = sc.stride;
    allocator_ = std::make_unique<libcamera::FrameBufferAllocator>(camera_);
    if (allocator_->allocate(stream_) < 0) return fail("buffer allocation failed");
    const auto& buffers = allocator_->buffers(stream_);
    for (std::size_t i = 0; i < buffers.size(); ++i) {
      auto req = camera_->createRequest(i);
      if (!req || req->addBuffer(stream_, buffers[i].get()) != 0) return fail("cannot create request");
      // Map every plane (they may share one dmabuf).
      Mapped m;
      for (const auto& plane : buffers[i]->planes()) {
        void* p = ::mmap(nullptr, plane.offset + plane.length, PROT_READ, MAP_SHARED, plane.fd.get(), 0);
        if (p == MAP_FAILED) return fail("mmap failed");
        m.planes.push_back({static_cast<std::uint8_t*>(p), plane.offset, plane.offset + plane.length});
      }
      mapped_.push_back(std::move(m));
      requests_.push_back(std::move(req));
    }
    convert_.assign(std::size_t(config_.width) * 2 * std::size_t(config_.height), 0);
    camera_->requestCompleted.connect(this, &LibcameraSource::on_complete);
    state_ = CameraState::kConfigured;
    return {};
  }

  Status start() override {
    if (state_ != CameraState::kConfigured) return make_error(name_, "", "start() before init()");
    libcamera::ControlList controls(libcamera::controls::controls);
    const std::int64_t frame_us = std::int64_t(1e6 / config_.fps);
    controls.set(libcamera::controls::FrameDurationLimits,
                 libcamera::Span<const std::int64_t, 2>({frame_us, frame_us}));
    if (camera_->start(&controls) != 0) return fail("start failed");
    for (auto& r : requests_)
      if (camera_->queueRequest(r.get()) != 0) return fail("queueRequest failed");
    state_ = CameraState::kStreaming;
    return {};
  }

  void stop() override {
    if (state_ == CameraState::kStreaming) {
      camera_->stop();
      state_ = CameraState::kConfigured;
      std::lock_guard<std::mutex> lock(mutex_);
      completed_.clear();
    }
  }

  int dequeue(CameraFrame& out, int timeout_ms) override {
    if (state_ == CameraState::kLost) return -ENODEV;
    if (state_ != CameraState::kStreaming) return -EINVAL;
    libcamera::Request* r = nullptr;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      if (!cv_.wait_for(lock, std::chrono::milliseconds(timeout_ms), [&] { return !completed_.empty() || removed_; })) {
        ++counters_.timeouts;
        return -ETIMEDOUT;
      }
      if (removed_) {
        state_ = CameraState::kLost;
        ++counters_.lost_events;
        last_error_ = "device lost: camera removed";
        return -ENODEV;
      }
      r = completed_.front();
      completed_.pop_front();
    }
    libcamera::FrameBuffer* fb = r->buffers().begin()->second;
    const auto& md = fb->metadata();
    if (md.status != libcamera::FrameMetadata::FrameSuccess) {
      ++counters_.errors;
      requeue_request(r);
      return -EIO;
    }
    if (have_sequence_ && md.sequence > last_sequence_ + 1) counters_.sequence_gaps += md.sequence - last_sequence_ - 1;
    last_sequence_ = md.sequence;
    have_sequence_ = true;
    const Mapped& m = mapped_[std::size_t(r->cookie())];
    if (config_.format == PixelFormat::kYuyv) {
      out.image = YuyvView{m.planes[0].data + m.planes[0].begin, config_.width, config_.height, std::ptrdiff_t(stride_)};
    } else {
      if (m.planes.size() < 2) {
        ++counters_.errors;
        requeue_request(r);
        return -EIO;
      }
      nv12_to_yuyv(m.planes[0].data + m.planes[0].begin, stride_, m.planes[1].data + m.planes[1].begin, stride_,
                   config_.width, config_.height, convert_.data(), std::ptrdiff_t(config_.width) * 2);
      out.image = YuyvView{convert_.data(), config_.width, config_.height, std::ptrdiff_t(config_.width) * 2};
    }
    out.timestamp_ns = std::int64_t(md.timestamp);
    out.sequence = md.sequence;
    out.buffer_index = int(r->cookie());
    out.bytes_used = md.planes().empty() ? 0 : md.planes()[0].bytesused;
    ++counters_.frames;
    return 0;
  }

  void requeue(const CameraFrame& frame) override {
    if (frame.buffer_index < 0 || std::size_t(frame.buffer_index) >= requests_.size()) return;
    requeue_request(requests_[std::size_t(frame.buffer_index)].get());
  }

  int reconnect() override {
    if (state_ == CameraState::kStreaming) return 0;
    state_ = CameraState::kReconnecting;
    CameraConfig wanted = config_;
    if (!init(wanted).ok() || !start().ok()) {
      release();
      state_ = CameraState::kLost;
      return -ENODEV;
    }
    ++counters_.reconnects;
    return 0;
  }

 private:
  struct Plane {
    std::uint8_t* data;
    std::size_t begin;
    std::size_t map_length;
  };
  struct Mapped {
    std::vector<Plane> planes;
  };

  bool find_camera() {
    if (camera_) return true;
    int err = 0;
    cm_ = acquire_manager(err);
    if (!cm_) {
      last_error_ = "libcamera camera manager failed to start (" + std::to_string(err) + ")";
      return false;
    }
    auto cams = cm_->cameras();
    if (cams.empty()) {
      last_error_ = "libcamera found no cameras";
      return false;
    }
    char* end = nullptr;
    long index = std::strtol(location_.c_str(), &end, 10);
    if (!location_.empty() && *end == 0) {
      if (index < 0 || std::size_t(index) >= cams.size()) {
        last_error_ = "libcamera has " + std::to_string(cams.size()) + " camera(s), no index " + location_;
        return false;
      }
      camera_ = cams[std::size_t(index)];
    } else {
      camera_ = cm_->get(location_);
      if (!camera_) {
        last_error_ = "no libcamera camera with id '" + location_ + "'";
        return false;
      }
    }
    cm_->cameraRemoved.connect(this, &LibcameraSource::on_removed);
    return true;
  }

  std::unique_ptr<libcamera::CameraConfiguration> make_configuration(const CameraConfig& cfg) {
    auto conf = camera_->generateConfiguration({libcamera::StreamRole::VideoRecording});
    if (!conf || conf->empty()) {
      last_error_ = "camera has no video stream";
      return nullptr;
    }
    auto& sc = conf->at(0);
    sc.pixelFormat = cfg.format == PixelFormat::kNv12 ? libcamera::formats::NV12 : libcamera::formats::YUYV;
    sc.size = libcamera::Size(unsigned(cfg.width), unsigned(cfg.height));
    sc.bufferCount = unsigned(cfg.buffer_count);
    // Prefer YUYV; fall back to NV12 when YUYV is adjusted away.
    if (conf->validate() == libcamera::CameraConfiguration::Adjusted && sc.pixelFormat != libcamera::formats::YUYV &&
        sc.pixelFormat != libcamera::formats::NV12) {
      sc.pixelFormat = libcamera::formats::NV12;
      sc.size = libcamera::Size(unsigned(cfg.width), unsigned(cfg.height));
    }
    return conf;
  }

  void on_complete(libcamera::Request* r) {
    if (r->status() == libcamera::Request::RequestCancelled) return;
    std::lock_guard<std::mutex> lock(mutex_);
    completed_.push_back(r);
    cv_.notify_one();
  }

  void on_removed(std::shared_ptr<libcamera::Camera> cam) {
    if (cam != camera_) return;
    std::lock_guard<std::mutex> lock(mutex_);
    removed_ = true;
    cv_.notify_one();
  }

  void requeue_request(libcamera::Request* r) {
    if (state_ != CameraState::kStreaming) return;
    r->reuse(libcamera::Request::ReuseBuffers);
    if (camera_->queueRequest(r) != 0) ++counters_.requeue_failures;
  }

  Error fail(std::string msg) {
    last_error_ = msg;
    release();
    return make_error(name_, "", msg);
  }

  void release() {
    if (camera_) {
      if (state_ == CameraState::kStreaming) camera_->stop();
      camera_->requestCompleted.disconnect(this);
    }
    for (auto& m : mapped_)
      for (auto& p : m.planes) ::munmap(p.data, p.map_length);
    mapped_.clear();
    requests_.clear();
    if (allocator_ && stream_) allocator_->free(stream_);
    allocator_.reset();
    conf_.reset();
    if (camera_ && acquired_) camera_->release();
    acquired_ = false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      completed_.clear();
      removed_ = false;
    }
    camera_.reset();
    if (state_ != CameraState::kLost) state_ = CameraState::kIdle;
  }

  std::string location_, name_;
  CameraConfig config_;
  CameraCounters counters_;
  CameraState state_ = CameraState::kIdle;
  std::string last_error_;
  libcamera::CameraManager* cm_ = nullptr;
  std::shared_ptr<libcamera::Camera> camera_;
  bool acquired_ = false;
  std::unique_ptr<libcamera::CameraConfiguration> conf_;
  std::unique_ptr<libcamera::FrameBufferAllocator> allocator_;
  libcamera::Stream* stream_ = nullptr;
  unsigned stride_ = 0;
  std::vector<std::unique_ptr<libcamera::Request>> requests_;
  std::vector<Mapped> mapped_;
  std::vector<std::uint8_t> convert_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<libcamera::Request*> completed_;
  bool removed_ = false;
  std::uint32_t last_sequence_ = 0;
  bool have_sequence_ = false;
};

}  // namespace

Result<std::unique_ptr<CameraSource>> make_libcamera_camera(std::string_view location) {
  return std::unique_ptr<CameraSource>(new LibcameraSource(std::string(location.empty() ? "0" : location)));
}

// Enumeration for tools: ids of the cameras libcamera sees, or an error.
Result<std::vector<std::string>> libcamera_camera_ids() {
  int err = 0;
  auto* cm = acquire_manager(err);
  if (!cm) return make_error("libcamera", "", "camera manager failed to start (" + std::to_string(err) + ")");
  std::vector<std::string> ids;
  for (const auto& c : cm->cameras()) ids.push_back(c->id());
  return ids;
}

}  // namespace hullcap::hal

#endif  // HULLCAP_HAVE_LIBCAMERA
