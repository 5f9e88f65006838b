// V4L2 capture backend: mmap streaming with a fixed buffer pool, YUYV (MJPEG
// decoded to YUYV with libjpeg-turbo when built with it), format and rate
// negotiation, the driver's timestamps, ENODEV -> kLost and reconnection.
//
// Exercised against a real kernel driver (vivid) only on the emulated board
// (hullcap v4l2-check inside qemu, see docs/firmware.md); this machine has no
// video drivers, so host tests only check the error paths. The MJPEG decode
// (hal/mjpeg.hpp) is tested on its own (tests/hal/test_mjpeg_decode.cpp);
// vivid offers no MJPEG, so MJPEG capture from a driver has not run.
#include <errno.h>
#include <fcntl.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <vector>

#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/mjpeg.hpp"

namespace hullcap::hal {
namespace {

constexpr int kMaxBuffers = 16;

int xioctl(int fd, unsigned long request, void* arg) {
  int r;
  do {
    r = ::ioctl(fd, request, arg);
  } while (r < 0 && errno == EINTR);
  return r;
}

bool is_gone(int err) { return err == ENODEV || err == ENXIO || err == EIO || err == ENOENT; }

class V4l2Camera final : public CameraSource {
 public:
  explicit V4l2Camera(std::string path) : path_(std::move(path)), name_("v4l2:" + path_) {}
  ~V4l2Camera() override { release(); }

  const std::string& name() const override { return name_; }
  const CameraConfig& config() const override { return config_; }
  const CameraCounters& counters() const override { return counters_; }
  const std::string& last_error() const override { return last_error_; }
  CameraState state() const override { return state_; }
  int fd() const override { return state_ == CameraState::kStreaming ? fd_ : -1; }

  ConfigStatus validate(CameraConfig& cfg) override {
    bool was_open = fd_ >= 0;
    int fd = was_open ? fd_ : ::open(path_.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0) {
      set_error("cannot open: " + std::string(std::strerror(errno)));
      return ConfigStatus::kInvalid;
    }
    ConfigStatus status = ConfigStatus::kValid;
    v4l2_capability cap{};
    if (xioctl(fd, VIDIOC_QUERYCAP, &cap) != 0) {
      set_error("not a V4L2 device");
      status = ConfigStatus::kInvalid;
    } else {
      std::uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
      if (!(caps & V4L2_CAP_VIDEO_CAPTURE) || !(caps & V4L2_CAP_STREAMING)) {
        set_error("no video capture with streaming I/O");
        status = ConfigStatus::kInvalid;
      }
    }
    if (status != ConfigStatus::kInvalid) {
      bool has_yuyv = false, has_mjpeg = false;
      for (std::uint32_t i = 0; i < 64; ++i) {
        v4l2_fmtdesc d{};
        d.index = i;
        d.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
        if (xioctl(fd, VIDIOC_ENUM_FMT, &d) != 0) break;
        if (d.pixelformat == V4L2_PIX_FMT_YUYV) has_yuyv = true;
        if (d.pixelformat == V4L2_PIX_FMT_MJPEG || d.pixelformat == V4L2_PIX_FMT_JPEG) has_mjpeg = true;
      }
      if (!mjpeg_decoder_available()) has_mjpeg = false;
      if (cfg.format == PixelFormat::kNv12) {
        cfg.format = PixelFormat::kYuyv;
        status = ConfigStatus::kAdjusted;
      }
      if (cfg.format == PixelFormat::kYuyv && !has_yuyv) {
        if (has_mjpeg) {
          cfg.format = PixelFormat::kMjpeg;
          status = ConfigStatus::kAdjusted;
        } else {
          set_error("offers neither YUYV nor MJPEG");
          status = ConfigStatus::kInvalid;
        }
      } else if (cfg.format == PixelFormat::kMjpeg && !has_mjpeg) {
        if (has_yuyv) {
          cfg.format = PixelFormat::kYuyv;
          status = ConfigStatus::kAdjusted;
        } else {
          set_error("offers no usable format");
          status = ConfigStatus::kInvalid;
        }
      }
    }
    if (status != ConfigStatus::kInvalid) {
      v4l2_format f{};
      f.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      f.fmt.pix.width = std::uint32_t(cfg.width);
      f.fmt.pix.height = std::uint32_t(cfg.height);
      f.fmt.pix.pixelformat = fourcc(cfg.format);
      f.fmt.pix.field = V4L2_FIELD_NONE;
      f.fmt.pix.bytesperline = 0;
      f.fmt.pix.sizeimage = 0;
      if (xioctl(fd, VIDIOC_TRY_FMT, &f) == 0) {
        if (int(f.fmt.pix.width) != cfg.width || int(f.fmt.pix.height) != cfg.height) {
          cfg.width = int(f.fmt.pix.width);
          cfg.height = int(f.fmt.pix.height);
          status = ConfigStatus::kAdjusted;
        }
      }
      if (cfg.width % 2 != 0 || cfg.width <= 0 || cfg.height <= 0) status = ConfigStatus::kInvalid;
    }
    if (cfg.buffer_count < 2) {
      cfg.buffer_count = 2;
      if (status == ConfigStatus::kValid) status = ConfigStatus::kAdjusted;
    } else if (cfg.buffer_count > kMaxBuffers) {
      cfg.buffer_count = kMaxBuffers;
      if (status == ConfigStatus::kValid) status = ConfigStatus::kAdjusted;
    }
    if (!was_open) ::close(fd);
    return status;
  }

  Status init(const CameraConfig& requested) override {
    release();
    config_ = requested;
    fd_ = ::open(path_.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd_ < 0) return fail("cannot open: " + std::string(std::strerror(errno)));
    v4l2_capability cap{};
    if (xioctl(fd_, VIDIOC_QUERYCAP, &cap) != 0) return fail("VIDIOC_QUERYCAP: not a V4L2 device");

    // Stale bytesperline/sizeimage from an earlier G_FMT make drivers keep
    // the old line length: zero them before S_FMT.
    v4l2_format f{};
    f.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    f.fmt.pix.width = std::uint32_t(config_.width);
    f.fmt.pix.height = std::uint32_t(config_.height);
    f.fmt.pix.pixelformat = fourcc(config_.format);
    f.fmt.pix.field = V4L2_FIELD_NONE;
    f.fmt.pix.bytesperline = 0;
    f.fmt.pix.sizeimage = 0;
    if (xioctl(fd_, VIDIOC_S_FMT, &f) != 0) return fail("VIDIOC_S_FMT: " + std::string(std::strerror(errno)));
    if (int(f.fmt.pix.width) != config_.width || int(f.fmt.pix.height) != config_.height ||
        f.fmt.pix.pixelformat != fourcc(config_.format)) {
      char msg[160];
      std::snprintf(msg, sizeof msg, "driver gave %ux%u %.4s instead of %dx%d %s", f.fmt.pix.width,
                    f.fmt.pix.height, reinterpret_cast<const char*>(&f.fmt.pix.pixelformat), config_.width,
                    config_.height, pixel_format_name(config_.format));
      return fail(msg);
    }
    bytes_per_line_ = f.fmt.pix.bytesperline ? f.fmt.pix.bytesperline : std::uint32_t(config_.width * 2);
    size_image_ = f.fmt.pix.sizeimage ? f.fmt.pix.sizeimage : bytes_per_line_ * std::uint32_t(config_.height);

    // Frame rate: S_PARM (some inputs, e.g. vivid's HDMI, take it from the
    // DV timings and ignore this; that is not an error).
    v4l2_streamparm parm{};
    parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(fd_, VIDIOC_G_PARM, &parm) == 0 && (parm.parm.capture.capability & V4L2_CAP_TIMEPERFRAME)) {
      parm.parm.capture.timeperframe.numerator = 1000;
      parm.parm.capture.timeperframe.denominator = std::uint32_t(std::lround(config_.fps * 1000.0));
      if (xioctl(fd_, VIDIOC_S_PARM, &parm) == 0 && parm.parm.capture.timeperframe.numerator > 0)
        config_.fps = double(parm.parm.capture.timeperframe.denominator) / parm.parm.capture.timeperframe.numerator;
    }

    v4l2_requestbuffers req{};
    req.count = std::uint32_t(std::clamp(config_.buffer_count, 2, kMaxBuffers));
    req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    req.memory = V4L2_MEMORY_MMAP;
    if (xioctl(fd_, VIDIOC_REQBUFS, &req) != 0) return fail("VIDIOC_REQBUFS: " + std::string(std::strerror(errno)));
    if (req.count < 2) return fail("driver gave fewer than 2 buffers");
    buffer_count_ = int(std::min<std::uint32_t>(req.count, kMaxBuffers));
    config_.buffer_count = buffer_count_;
    for (int i = 0; i < buffer_count_; ++i) {
      v4l2_buffer b{};
      b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      b.memory = V4L2_MEMORY_MMAP;
      b.index = std::uint32_t(i);
      if (xioctl(fd_, VIDIOC_QUERYBUF, &b) != 0) return fail("VIDIOC_QUERYBUF: " + std::string(std::strerror(errno)));
      void* p = ::mmap(nullptr, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_, b.m.offset);
      if (p == MAP_FAILED) return fail("mmap: " + std::string(std::strerror(errno)));
      buffers_[std::size_t(i)] = {static_cast<std::uint8_t*>(p), b.length};
    }
    if (config_.format == PixelFormat::kMjpeg) {
      decoded_.assign(std::size_t(config_.width) * 2 * std::size_t(config_.height), 0);
      if (Status st = jpeg_.init(config_.width, config_.height); !st.ok()) return fail(st.error().reason);
    }
    state_ = CameraState::kConfigured;
    return {};
  }

  Status start() override {
    if (state_ != CameraState::kConfigured) return make_error(name_, "", "start() before init()");
    for (int i = 0; i < buffer_count_; ++i) {
      v4l2_buffer b{};
      b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      b.memory = V4L2_MEMORY_MMAP;
      b.index = std::uint32_t(i);
      if (xioctl(fd_, VIDIOC_QBUF, &b) != 0) return fail("VIDIOC_QBUF: " + std::string(std::strerror(errno)));
    }
    int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    if (xioctl(fd_, VIDIOC_STREAMON, &type) != 0) return fail("VIDIOC_STREAMON: " + std::string(std::strerror(errno)));
    state_ = CameraState::kStreaming;
    have_sequence_ = false;
    return {};
  }

  void stop() override {
    if (fd_ >= 0 && state_ == CameraState::kStreaming) {
      int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      xioctl(fd_, VIDIOC_STREAMOFF, &type);
      state_ = CameraState::kConfigured;
    }
  }

  int dequeue(CameraFrame& out, int timeout_ms) override {
    if (state_ == CameraState::kLost || state_ == CameraState::kReconnecting) return -ENODEV;
    if (state_ != CameraState::kStreaming) return -EINVAL;
    pollfd p{fd_, POLLIN, 0};
    int r = ::poll(&p, 1, timeout_ms);
    if (r < 0) return errno == EINTR ? -EINTR : -errno;
    if (r == 0) {
      ++counters_.timeouts;
      return -ETIMEDOUT;
    }
    if (p.revents & (POLLERR | POLLHUP | POLLNVAL)) {
      // POLLERR alone can be a transient driver state; DQBUF tells.
    }
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    if (xioctl(fd_, VIDIOC_DQBUF, &b) != 0) {
      int err = errno;
      if (err == EAGAIN) return -EAGAIN;
      if (is_gone(err) || (p.revents & (POLLHUP | POLLNVAL))) return lose(err);
      ++counters_.errors;
      return -err;
    }
    ++counters_.frames;
    if (have_sequence_ && b.sequence > last_sequence_ + 1) counters_.sequence_gaps += b.sequence - last_sequence_ - 1;
    last_sequence_ = b.sequence;
    have_sequence_ = true;

    out.buffer_index = int(b.index);
    out.sequence = b.sequence;
    out.bytes_used = b.bytesused;
    if ((b.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC)
      out.timestamp_ns = std::int64_t(b.timestamp.tv_sec) * 1'000'000'000 + std::int64_t(b.timestamp.tv_usec) * 1000;
    else
      out.timestamp_ns = monotonic_ns();  // the driver's clock is unknown: stamp on receipt
    const auto& buf = buffers_[b.index];
    if (b.flags & V4L2_BUF_FLAG_ERROR) {
      ++counters_.errors;
      requeue(out);
      return -EIO;
    }
    if (config_.format == PixelFormat::kYuyv) {
      if (b.bytesused != 0 && b.bytesused < bytes_per_line_ * std::uint32_t(config_.height)) {
        ++counters_.errors;  // short frame
        requeue(out);
        return -EIO;
      }
      out.image = YuyvView{buf.data, config_.width, config_.height, std::ptrdiff_t(bytes_per_line_)};
      return 0;
    }
    // MJPEG: a corrupt frame (hal/mjpeg.hpp says which) is counted and
    // given back, never delivered half-decoded.
    const std::size_t jpeg_bytes = b.bytesused ? std::min<std::size_t>(b.bytesused, buf.length) : buf.length;
    if (jpeg_.decode(buf.data, jpeg_bytes, decoded_.data(), std::ptrdiff_t(config_.width) * 2) != 0) {
      ++counters_.errors;
      set_error(jpeg_.last_error());
      requeue(out);
      return -EIO;
    }
    out.image = YuyvView{decoded_.data(), config_.width, config_.height, std::ptrdiff_t(config_.width) * 2};
    return 0;
  }

  void requeue(const CameraFrame& frame) override {
    if (fd_ < 0 || frame.buffer_index < 0 || state_ != CameraState::kStreaming) return;
    v4l2_buffer b{};
    b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = std::uint32_t(frame.buffer_index);
    if (xioctl(fd_, VIDIOC_QBUF, &b) != 0) {
      int err = errno;
      ++counters_.requeue_failures;
      if (is_gone(err)) lose(err);
    }
  }

  int reconnect() override {
    if (state_ == CameraState::kStreaming) return 0;
    struct stat st{};
    if (::stat(path_.c_str(), &st) != 0) return -ENODEV;  // not back yet
    state_ = CameraState::kReconnecting;
    CameraConfig wanted = config_;
    Status s = init(wanted);
    if (s.ok()) s = start();
    if (!s.ok()) {
      release();
      state_ = CameraState::kLost;
      return -ENODEV;
    }
    ++counters_.reconnects;
    last_error_.clear();
    return 0;
  }

 private:
  struct Buffer {
    std::uint8_t* data = nullptr;
    std::size_t length = 0;
  };

  static std::uint32_t fourcc(PixelFormat f) {
    return f == PixelFormat::kMjpeg ? V4L2_PIX_FMT_MJPEG : V4L2_PIX_FMT_YUYV;
  }

  int lose(int err) {
    if (state_ != CameraState::kLost) {
      ++counters_.lost_events;
      set_error(std::string("device lost: ") + std::strerror(err));
    }
    release();
    state_ = CameraState::kLost;
    return -ENODEV;
  }

  void set_error(std::string msg) { last_error_ = std::move(msg); }

  Error fail(std::string msg) {
    set_error(msg);
    release();
    state_ = CameraState::kIdle;
    return make_error(path_, "", msg);
  }

  void release() {
    if (fd_ >= 0 && state_ == CameraState::kStreaming) {
      int type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      xioctl(fd_, VIDIOC_STREAMOFF, &type);
    }
    for (auto& b : buffers_) {
      if (b.data) ::munmap(b.data, b.length);
      b = {};
    }
    buffer_count_ = 0;
    if (fd_ >= 0) {
      // Free the driver's buffers so the device can be re-opened cleanly.
      v4l2_requestbuffers req{};
      req.count = 0;
      req.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      req.memory = V4L2_MEMORY_MMAP;
      xioctl(fd_, VIDIOC_REQBUFS, &req);
      ::close(fd_);
    }
    fd_ = -1;
    if (state_ != CameraState::kLost) state_ = CameraState::kIdle;
  }

  MjpegDecoder jpeg_;

  std::string path_;
  std::string name_;
  CameraConfig config_;
  CameraCounters counters_;
  CameraState state_ = CameraState::kIdle;
  std::string last_error_;
  int fd_ = -1;
  std::array<Buffer, kMaxBuffers> buffers_{};
  int buffer_count_ = 0;
  std::uint32_t bytes_per_line_ = 0;
  std::uint32_t size_image_ = 0;
  std::uint32_t last_sequence_ = 0;
  bool have_sequence_ = false;
  std::vector<std::uint8_t> decoded_;
};

}  // namespace

Result<std::unique_ptr<CameraSource>> make_v4l2_camera(std::string_view location) {
  if (location.empty()) return make_error("v4l2:", "", "missing device path (v4l2:/dev/video0)");
  return std::unique_ptr<CameraSource>(new V4l2Camera(std::string(location)));
}

}  // namespace hullcap::hal
