// Replay backend: plays back a frame folder (the box's recorder, or frames
// exported for it) or a YUV4MPEG2 video file (hullcap y4m, ffmpeg) as a
// camera, at the recording's own rate or as fast as the consumer takes them.
//
// Layouts (docs/recording-and-replay.md):
//   DIR/recording.txt      "width 640\nheight 480\nfps 25\ncameras 5\n"
//   DIR/camK/NNNNNN.yuyv   raw YUYV 4:2:2, width*2 bytes per row, no header
//   DIR/camK/NNNNNN.jpg    or JPEG frames (an MJPEG recording; decoded with
//                          hal/mjpeg.hpp, a corrupt frame counted as an error)
//   FILE.y4m               one camera's video (hal/y4m.hpp)
//   FILE.avi               one camera's MJPEG-in-AVI video (hal/avi_mjpeg.hpp)
//   DIR/camK.y4m|.avi      a folder of videos, one per camera (when DIR/camK/
//                          does not exist); DIR/recording.txt is optional
// Spec: replay:DIR?camera=K[&rate=native|fast][&loop=1][&sync=flash]
//       replay:FILE.y4m|FILE.avi[?rate=native|fast][&loop=1][&sync=flash]
//   sync=flash: unsynchronized recordings (paper section 5.2) start at the
//   first frame whose mean luminance jumps (a light flashed at the start).
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/avi_mjpeg.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/mjpeg.hpp"
#include "hullcap/hal/y4m.hpp"

namespace hullcap::hal {
namespace {

struct ReplayOptions {
  std::string dir;
  int camera = 0;
  bool fast = false;
  bool loop = false;
  bool flash_sync = false;
};

bool ends_with(const std::string& s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}
bool is_directory(const std::string& path) {
  struct stat st{};
  return ::stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode);
}
bool is_file(const std::string& path) {
  struct stat st{};
  return ::stat(path.c_str(), &st) == 0 && S_ISREG(st.st_mode);
}

Result<ReplayOptions> parse_location(std::string_view location) {
  ReplayOptions o;
  auto q = location.find('?');
  o.dir = std::string(location.substr(0, q));
  if (o.dir.empty()) return make_error("replay:", "", "missing folder or file (replay:DIR?camera=0, replay:FILE.y4m)");
  if (q == std::string_view::npos) return o;
  std::string_view rest = location.substr(q + 1);
  while (!rest.empty()) {
    auto amp = rest.find('&');
    std::string_view kv = rest.substr(0, amp);
    rest = amp == std::string_view::npos ? std::string_view{} : rest.substr(amp + 1);
    auto eq = kv.find('=');
    std::string key(kv.substr(0, eq));
    std::string value = eq == std::string_view::npos ? "" : std::string(kv.substr(eq + 1));
    if (key == "camera") {
      char* end = nullptr;
      long v = std::strtol(value.c_str(), &end, 10);
      if (value.empty() || *end || v < 0 || v > 63)
        return make_error("replay:" + std::string(location), "key camera", "expected 0..63");
      o.camera = int(v);
    } else if (key == "rate") {
      if (value == "fast") o.fast = true;
      else if (value == "native") o.fast = false;
      else return make_error("replay:" + std::string(location), "key rate", "expected native or fast");
    } else if (key == "loop") {
      o.loop = value != "0";
    } else if (key == "sync") {
      if (value != "flash") return make_error("replay:" + std::string(location), "key sync", "expected flash");
      o.flash_sync = true;
    } else {
      return make_error("replay:" + std::string(location), "key " + key, "unknown option (camera, rate, loop, sync)");
    }
  }
  return o;
}

class ReplayCamera final : public CameraSource {
 public:
  ReplayCamera(ReplayOptions o, std::string name) : opt_(std::move(o)), name_(std::move(name)) {}

  const std::string& name() const override { return name_; }
  const CameraConfig& config() const override { return config_; }
  const CameraCounters& counters() const override { return counters_; }
  const std::string& last_error() const override { return last_error_; }
  CameraState state() const override { return state_; }

  ConfigStatus validate(CameraConfig& cfg) override {
    auto info = open_source();
    if (!info.ok()) {
      last_error_ = info.error().text();
      return ConfigStatus::kInvalid;
    }
    ConfigStatus s = ConfigStatus::kValid;
    if (cfg.width != info->width || cfg.height != info->height || cfg.format != PixelFormat::kYuyv) {
      cfg.width = info->width;
      cfg.height = info->height;
      cfg.format = PixelFormat::kYuyv;
      s = ConfigStatus::kAdjusted;
    }
    if (cfg.fps != info->fps) {
      cfg.fps = info->fps;
      s = ConfigStatus::kAdjusted;
    }
    return s;
  }

  Status init(const CameraConfig& requested) override {
    auto info = open_source();
    if (!info.ok()) return info.error();
    if (requested.width != info->width || requested.height != info->height)
      return make_error(name_, "", "recording is " + std::to_string(info->width) + "x" + std::to_string(info->height));
    config_ = requested;
    config_.fps = info->fps;
    config_.format = PixelFormat::kYuyv;
    config_.buffer_count = 1;
    period_ns_ = info->period_ns;
    frame_bytes_ = std::size_t(config_.width) * 2 * std::size_t(config_.height);
    if (is_video()) return init_video();
    std::string cam_dir = opt_.dir + "/cam" + std::to_string(opt_.camera);
    DIR* d = ::opendir(cam_dir.c_str());
    if (!d) return make_error(cam_dir, "", std::string("cannot open folder: ") + std::strerror(errno));
    files_.clear();
    std::vector<std::string> jpegs;
    while (dirent* e = ::readdir(d)) {
      std::string n = e->d_name;
      if (ends_with(n, ".yuyv")) files_.push_back(cam_dir + "/" + n);
      else if (ends_with(n, ".jpg") || ends_with(n, ".jpeg")) jpegs.push_back(cam_dir + "/" + n);
    }
    ::closedir(d);
    jpeg_mode_ = files_.empty() && !jpegs.empty();
    if (jpeg_mode_) files_ = std::move(jpegs);
    std::sort(files_.begin(), files_.end());
    if (files_.empty()) return make_error(cam_dir, "", "no .yuyv or .jpg frames");
    if (jpeg_mode_) {
      // One read buffer as large as the largest frame file, sized here.
      std::size_t largest = 0;
      for (const auto& f : files_) {
        struct stat st{};
        if (::stat(f.c_str(), &st) == 0) largest = std::max(largest, std::size_t(st.st_size));
      }
      jpeg_buffer_.assign(largest, 0);
      if (auto st = jpeg_.init(config_.width, config_.height); !st.ok()) return make_error(cam_dir, "", st.error().reason);
    }
    buffer_.assign(frame_bytes_, 0);
    first_ = 0;
    if (opt_.flash_sync) {
      std::vector<double> lum;
      lum.reserve(files_.size());
      for (std::size_t i = 0; i < files_.size(); ++i) {
        if (read_frame(i) != 0) return make_error(name_, "", last_error_);
        lum.push_back(mean_luminance(view()));
      }
      int flash = find_light_flash(lum);
      if (flash < 0) return make_error(cam_dir, "", "sync=flash: no light flash found");
      first_ = std::size_t(flash);
    }
    next_ = first_;
    state_ = CameraState::kConfigured;
    return {};
  }

  Status start() override {
    if (state_ != CameraState::kConfigured) return make_error(name_, "", "start() before init()");
    state_ = CameraState::kStreaming;
    start_ns_ = monotonic_ns();
    delivered_ = 0;
    return {};
  }
  void stop() override {
    if (state_ == CameraState::kStreaming || state_ == CameraState::kEnded) state_ = CameraState::kConfigured;
  }

  int dequeue(CameraFrame& out, int timeout_ms) override {
    if (state_ == CameraState::kEnded) return -EPIPE;
    if (state_ != CameraState::kStreaming) return -EINVAL;
    if (next_ >= frame_count()) {
      if (!opt_.loop) {
        state_ = CameraState::kEnded;
        return -EPIPE;
      }
      next_ = first_;
    }
    const std::int64_t period_ns = period_ns_;
    std::int64_t due = start_ns_ + std::int64_t(delivered_) * period_ns;
    if (!opt_.fast) {
      std::int64_t now = monotonic_ns();
      if (due > now) {
        if (due - now > std::int64_t(timeout_ms) * 1'000'000) {
          sleep_for_ns(std::int64_t(timeout_ms) * 1'000'000);
          ++counters_.timeouts;
          return -ETIMEDOUT;
        }
        sleep_until_ns(due);
      }
    }
    if (read_frame(next_) != 0) {
      ++counters_.errors;
      ++next_;
      return -EIO;
    }
    out.image = view();
    out.timestamp_ns = due;
    out.sequence = std::uint32_t(delivered_);
    out.buffer_index = 0;
    out.bytes_used = std::uint32_t(frame_bytes_);
    ++next_;
    ++delivered_;
    ++counters_.frames;
    return 0;
  }
  void requeue(const CameraFrame&) override {}
  int reconnect() override { return state_ == CameraState::kStreaming ? 0 : -ENODEV; }
  std::int64_t next_frame_ns() const override {
    if (state_ != CameraState::kStreaming || opt_.fast) return -1;
    return start_ns_ + std::int64_t(delivered_) * period_ns_;
  }

 private:
  struct Info {
    int width = 0, height = 0;
    double fps = 25;
    std::int64_t period_ns = 40'000'000;
  };

  // A .y4m or .avi file (or DIR/camK.y4m|.avi when DIR/camK/ is not there)
  // or a frame folder.
  std::string video_path() const {
    if (ends_with(opt_.dir, ".y4m") || ends_with(opt_.dir, ".avi")) return opt_.dir;
    std::string cam_dir = opt_.dir + "/cam" + std::to_string(opt_.camera);
    if (is_directory(cam_dir)) return {};
    for (const char* ext : {".y4m", ".avi"})
      if (is_file(cam_dir + ext)) return cam_dir + ext;
    return {};
  }

  Result<Info> open_source() {
    std::string path = video_path();
    video_.close();
    avi_.close();
    if (path.empty()) return read_info();
    Info info;
    if (ends_with(path, ".avi")) {
      if (auto st = avi_.open(path); !st.ok()) return st.error();
      const AviMjpegIndex& x = avi_.index();
      info.width = x.width;
      info.height = x.height;
      info.fps = x.fps();
      info.period_ns = x.frame_period_ns();
      return info;
    }
    if (auto st = video_.open(path); !st.ok()) return st.error();
    const Y4mFormat& f = video_.format();
    info.width = f.width;
    info.height = f.height;
    info.fps = f.fps();
    info.period_ns = f.frame_period_ns();
    return info;
  }

  bool is_video() const { return video_.is_open() || avi_.is_open(); }
  int video_frames() const { return avi_.is_open() ? avi_.frame_count() : video_.frame_count(); }
  const std::string& video_file() const { return avi_.is_open() ? avi_.path() : video_.path(); }
  Status read_video_frame(int i) {
    const std::ptrdiff_t stride = std::ptrdiff_t(config_.width) * 2;
    return avi_.is_open() ? avi_.read_frame_yuyv(i, buffer_.data(), stride) : video_.read_frame_yuyv(i, buffer_.data(), stride);
  }

  Status init_video() {
    buffer_.assign(frame_bytes_, 0);
    first_ = 0;
    if (opt_.flash_sync) {
      std::vector<double> lum;
      lum.reserve(std::size_t(video_frames()));
      for (int i = 0; i < video_frames(); ++i) {
        if (auto st = read_video_frame(i); !st.ok()) return st.error();
        lum.push_back(mean_luminance(view()));
      }
      int flash = find_light_flash(lum);
      if (flash < 0) return make_error(video_file(), "", "sync=flash: no light flash found");
      first_ = std::size_t(flash);
    }
    next_ = first_;
    state_ = CameraState::kConfigured;
    return {};
  }

  std::size_t frame_count() const { return is_video() ? std::size_t(video_frames()) : files_.size(); }
  Result<Info> read_info() const {
    std::string path = opt_.dir + "/recording.txt";
    auto text = read_file(path);
    if (!text.ok()) return text.error();
    Info info;
    int line_no = 0;
    std::size_t pos = 0;
    const std::string& t = *text;
    while (pos < t.size()) {
      auto nl = t.find('\n', pos);
      std::string line = t.substr(pos, nl == std::string::npos ? std::string::npos : nl - pos);
      pos = nl == std::string::npos ? t.size() : nl + 1;
      ++line_no;
      if (line.empty() || line[0] == '#') continue;
      char key[32];
      double v = 0;
      if (std::sscanf(line.c_str(), "%31s %lf", key, &v) != 2)
        return make_error(path, "line " + std::to_string(line_no), "expected 'key value'");
      std::string k = key;
      if (k == "width") info.width = int(v);
      else if (k == "height") info.height = int(v);
      else if (k == "fps") info.fps = v;
    }
    if (info.width <= 0 || info.width % 2 || info.height <= 0)
      return make_error(path, "", "missing or bad width/height (even width needed)");
    if (!(info.fps > 0 && info.fps <= 1000)) return make_error(path, "key fps", "expected 0 < fps <= 1000");
    info.period_ns = std::int64_t(1e9 / info.fps);
    return info;
  }

  int read_frame(std::size_t i) {
    if (is_video()) {
      Status st = read_video_frame(int(i));
      if (!st.ok()) {
        last_error_ = st.error().text();
        return -EIO;
      }
      return 0;
    }
    int fd = ::open(files_[i].c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) {
      last_error_ = files_[i] + ": cannot open: " + std::strerror(errno);
      return -EIO;
    }
    std::uint8_t* dest = jpeg_mode_ ? jpeg_buffer_.data() : buffer_.data();
    const std::size_t want = jpeg_mode_ ? jpeg_buffer_.size() : frame_bytes_;
    std::size_t got = 0;
    while (got < want) {
      ssize_t n = ::read(fd, dest + got, want - got);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) break;
      got += std::size_t(n);
    }
    ::close(fd);
    if (jpeg_mode_) {
      if (jpeg_.decode(dest, got, buffer_.data(), std::ptrdiff_t(config_.width) * 2) != 0) {
        last_error_ = files_[i] + ": " + jpeg_.last_error();
        return -EIO;
      }
      return 0;
    }
    if (got != frame_bytes_) {
      last_error_ = files_[i] + ": short or unreadable frame (" + std::to_string(got) + " of " +
                    std::to_string(frame_bytes_) + " bytes)";
      return -EIO;
    }
    return 0;
  }
  YuyvView view() const { return {buffer_.data(), config_.width, config_.height, std::ptrdiff_t(config_.width) * 2}; }

  ReplayOptions opt_;
  std::string name_;
  CameraConfig config_;
  CameraCounters counters_;
  CameraState state_ = CameraState::kIdle;
  std::string last_error_;
  std::vector<std::string> files_;
  std::vector<std::uint8_t> buffer_;
  std::size_t frame_bytes_ = 0;
  std::size_t first_ = 0, next_ = 0;
  std::uint64_t delivered_ = 0;
  std::int64_t start_ns_ = 0;
  std::int64_t period_ns_ = 40'000'000;
  Y4mFile video_;
  AviMjpegFile avi_;
  bool jpeg_mode_ = false;
  MjpegDecoder jpeg_;
  std::vector<std::uint8_t> jpeg_buffer_;
};

}  // namespace

Result<std::unique_ptr<CameraSource>> make_replay_camera(std::string_view location) {
  auto o = parse_location(location);
  if (!o.ok()) return o.error();
  return std::unique_ptr<CameraSource>(new ReplayCamera(std::move(o.value()), "replay:" + std::string(location)));
}

}  // namespace hullcap::hal
