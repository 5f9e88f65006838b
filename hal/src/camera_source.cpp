// Backend registry and small helpers shared by the camera backends.
#include "hullcap/hal/camera_source.hpp"

#include <mutex>
#include <utility>

namespace hullcap::hal {

// Defined by the backends in this folder.
Result<std::unique_ptr<CameraSource>> make_v4l2_camera(std::string_view location);
Result<std::unique_ptr<CameraSource>> make_replay_camera(std::string_view location);
#if defined(HULLCAP_HAVE_LIBCAMERA)
Result<std::unique_ptr<CameraSource>> make_libcamera_camera(std::string_view location);
#endif

namespace {

struct Registry {
  std::mutex mutex;
  std::vector<std::pair<std::string, CameraFactory>> backends;
};
Registry& registry() {
  static Registry r;
  return r;
}

}  // namespace

const char* pixel_format_name(PixelFormat f) {
  switch (f) {
    case PixelFormat::kYuyv: return "YUYV";
    case PixelFormat::kNv12: return "NV12";
    case PixelFormat::kMjpeg: return "MJPEG";
  }
  return "?";
}

const char* config_status_name(ConfigStatus s) {
  switch (s) {
    case ConfigStatus::kValid: return "valid";
    case ConfigStatus::kAdjusted: return "adjusted";
    case ConfigStatus::kInvalid: return "invalid";
  }
  return "?";
}

const char* camera_state_name(CameraState s) {
  switch (s) {
    case CameraState::kIdle: return "idle";
    case CameraState::kConfigured: return "configured";
    case CameraState::kStreaming: return "streaming";
    case CameraState::kLost: return "lost";
    case CameraState::kReconnecting: return "reconnecting";
    case CameraState::kEnded: return "ended";
  }
  return "?";
}

bool register_camera_backend(std::string_view scheme, CameraFactory factory) {
  auto& r = registry();
  std::lock_guard<std::mutex> lock(r.mutex);
  for (auto& [name, f] : r.backends)
    if (name == scheme) return false;
  r.backends.emplace_back(std::string(scheme), factory);
  return true;
}

void register_builtin_camera_backends() {
  register_camera_backend("v4l2", &make_v4l2_camera);
  register_camera_backend("replay", &make_replay_camera);
#if defined(HULLCAP_HAVE_LIBCAMERA)
  register_camera_backend("libcamera", &make_libcamera_camera);
#endif
}

std::vector<std::string> camera_backends() {
  auto& r = registry();
  std::lock_guard<std::mutex> lock(r.mutex);
  std::vector<std::string> names;
  for (auto& [name, f] : r.backends) names.push_back(name);
  return names;
}

Result<std::unique_ptr<CameraSource>> open_camera(std::string_view spec) {
  auto colon = spec.find(':');
  if (colon == std::string_view::npos || colon == 0)
    return make_error(std::string(spec), "", "camera spec must be scheme:location (e.g. v4l2:/dev/video0)");
  std::string_view scheme = spec.substr(0, colon);
  CameraFactory factory = nullptr;
  {
    auto& r = registry();
    std::lock_guard<std::mutex> lock(r.mutex);
    for (auto& [name, f] : r.backends)
      if (name == scheme) factory = f;
  }
  if (!factory) {
    std::string known;
    for (auto& n : camera_backends()) known += (known.empty() ? "" : ", ") + n;
    return make_error(std::string(spec), "", "unknown camera backend '" + std::string(scheme) + "' (known: " + known + ")");
  }
  return factory(spec.substr(colon + 1));
}

Result<std::vector<std::string>> split_camera_specs(std::string_view list) {
  std::vector<std::string> out;
  std::string scheme;
  std::size_t pos = 0;
  while (pos <= list.size()) {
    auto comma = list.find(',', pos);
    if (comma == std::string_view::npos) comma = list.size();
    std::string item(list.substr(pos, comma - pos));
    if (item.empty()) return make_error("--cameras", "item " + std::to_string(out.size() + 1), "empty camera spec");
    auto colon = item.find(':');
    // "/dev/video1" after "v4l2:/dev/video0" repeats the scheme; a colon
    // after a slash is part of the location.
    bool has_scheme = colon != std::string::npos && item.find('/') > colon && colon > 0;
    if (has_scheme) {
      scheme = item.substr(0, colon);
    } else {
      if (scheme.empty())
        return make_error("--cameras", "item " + std::to_string(out.size() + 1),
                          "'" + item + "' has no scheme (write v4l2:/dev/video0)");
      item = scheme + ":" + item;
    }
    out.push_back(item);
    pos = comma + 1;
  }
  return out;
}

#if !defined(HULLCAP_HAVE_LIBCAMERA)
Result<std::vector<std::string>> libcamera_camera_ids() {
  return make_error("libcamera", "", "hal was built without libcamera");
}
#endif

double mean_luminance(const YuyvView& image, int step) {
  if (image.data == nullptr || image.width <= 0 || image.height <= 0) return 0.0;
  if (step < 1) step = 1;
  std::uint64_t sum = 0, count = 0;
  for (int y = 0; y < image.height; y += step) {
    const std::uint8_t* row = image.row(y);
    for (int x = 0; x < image.width; x += 2 * step) {
      sum += row[2 * x];
      ++count;
    }
  }
  return count ? double(sum) / double(count) : 0.0;
}

int find_light_flash(const std::vector<double>& lum, double jump) {
  // Running mean of what came before; the flash is the first frame well above it.
  double sum = 0;
  for (std::size_t i = 0; i < lum.size(); ++i) {
    if (i > 0) {
      double before = sum / double(i);
      if (lum[i] - before > jump) return int(i);
    }
    sum += lum[i];
  }
  return -1;
}

void nv12_to_yuyv(const std::uint8_t* y_plane, std::ptrdiff_t y_stride, const std::uint8_t* uv_plane,
                  std::ptrdiff_t uv_stride, int width, int height, std::uint8_t* yuyv,
                  std::ptrdiff_t yuyv_stride) {
  for (int y = 0; y < height; ++y) {
    const std::uint8_t* yr = y_plane + y * y_stride;
    const std::uint8_t* uvr = uv_plane + (y / 2) * uv_stride;
    std::uint8_t* out = yuyv + y * yuyv_stride;
    for (int x = 0; x + 1 < width; x += 2) {
      out[2 * x + 0] = yr[x];
      out[2 * x + 1] = uvr[x];      // U
      out[2 * x + 2] = yr[x + 1];
      out[2 * x + 3] = uvr[x + 1];  // V
    }
  }
}

}  // namespace hullcap::hal
