#include "box_config.hpp"

#include <cstdlib>

#include "hullcap/core/config_format.hpp"
#include "hullcap/hal/file_io.hpp"

namespace hullcap::fw {

Result<std::vector<std::string>> camera_specs_from(const Settings& s) {
  std::string backend = s.get_string("camera.backend");
  long count = s.get_int("camera.count");
  std::vector<std::string> specs;
  if (backend == "sim") {
    for (long k = 0; k < count; ++k) specs.push_back("virtual:" + std::to_string(k));
    return specs;
  }
  if (backend == "replay") {
    std::string dir = s.get_string("camera.replay_path");
    if (dir.empty()) return make_error("settings", "camera.replay_path", "empty (needed by camera.backend replay)");
    for (long k = 0; k < count; ++k) specs.push_back("replay:" + dir + "?camera=" + std::to_string(k));
    return specs;
  }
  std::string devices = s.get_string("camera.devices");
  std::size_t pos = 0;
  while (pos <= devices.size() && long(specs.size()) < count) {
    auto comma = devices.find(',', pos);
    if (comma == std::string::npos) comma = devices.size();
    std::string d = devices.substr(pos, comma - pos);
    if (!d.empty()) specs.push_back(backend + ":" + d);
    pos = comma + 1;
  }
  if (long(specs.size()) != count)
    return make_error("settings", "camera.devices",
                      "lists " + std::to_string(specs.size()) + " devices, camera.count is " + std::to_string(count));
  return specs;
}

fit::PerformerBuild performer_build_from(const Settings& s) {
  fit::PerformerBuild b;
  b.stature_m = s.get_float("performer.stature_m");
  b.arm_scale = s.get_float("performer.arm_scale");
  b.leg_scale = s.get_float("performer.leg_scale");
  b.girth_scale = s.get_float("performer.girth_scale");
  return b;
}

PipelineConfig pipeline_config_from(const Settings& s, const BoxExtras& extras) {
  PipelineConfig c;
  c.width = int(s.get_int("camera.width"));
  c.height = int(s.get_int("camera.height"));
  c.fps = double(s.get_int("camera.fps"));
  c.group_tolerance_ms = s.get_float("camera.sync_tolerance_ms");
  c.voxel_mm = double(s.get_int("voxel_mm"));
  c.fit_mode = s.get_string("mode") == "full" ? fit::FitMode::kFull : fit::FitMode::kObe;
  c.obe_iterations = int(s.get_int("fit.max_iterations"));
  c.learn_frames = extras.learn_frames > 0 ? extras.learn_frames : int(s.get_int("background.frames"));
  c.learn_at_boot = s.get_bool("background.auto_learn");
  c.background.alpha_tol = s.get_float("background.alpha_tol");
  // alpha_tol means the same whatever background.frames is: thresholds as
  // if learned from the default 200 frames (a 30-frame learning alone gives
  // five times the noise specks, and slower silhouettes: docs/firmware.md).
  c.background.reference_frames = kThresholdReferenceFrames;
  c.background.alpha_shadow = s.get_float("background.alpha_shadow");
  c.background.adaptation_alpha = s.get_float("background.update_rate");
  c.calibration_path = s.get_string("calibration.path");
  c.can = s.can_config();
  c.rt_priority = extras.rt_priority;
  c.processing_cpu = extras.processing_cpu;
  c.capture_cpu = extras.capture_cpu;
  c.ring_depth = extras.ring_depth;
  if (extras.group_max_wait_ms > 0) c.group_max_wait_ms = extras.group_max_wait_ms;
  c.fit_silhouettes = extras.fit_silhouettes;
  c.fit_init_iterations_per_frame = int(s.get_int("fit.init_iterations_per_frame"));
  c.performer = performer_build_from(s);
  return c;
}

namespace {
Result<long> to_long(const std::string& v, std::string_view source, int line, long lo, long hi) {
  char* end = nullptr;
  long x = std::strtol(v.c_str(), &end, 0);
  if (v.empty() || *end || x < lo || x > hi)
    return make_error(std::string(source), "line " + std::to_string(line),
                      "expected an integer " + std::to_string(lo) + ".." + std::to_string(hi));
  return x;
}
}  // namespace

Status apply_config_text(std::string_view text, std::string_view source, Settings& settings, BoxExtras& extras) {
  // Accept hand-written files without the CRC line: parse line by line with
  // the store's key/value rules.
  Settings s = settings;
  BoxExtras e = extras;
  int line_no = 0;
  std::size_t pos = 0;
  while (pos < text.size()) {
    auto nl = text.find('\n', pos);
    std::string_view line = text.substr(pos, nl == std::string_view::npos ? std::string_view::npos : nl - pos);
    pos = nl == std::string_view::npos ? text.size() : nl + 1;
    ++line_no;
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t')) line.remove_suffix(1);
    while (!line.empty() && (line.front() == ' ' || line.front() == '\t')) line.remove_prefix(1);
    if (line.empty() || line.front() == '#') continue;
    if (line.rfind("hullcap-config", 0) == 0 || line.rfind("generation ", 0) == 0 || line.rfind("crc32 ", 0) == 0) continue;
    auto eq = line.find('=');
    const std::string where = "line " + std::to_string(line_no);
    if (eq == std::string_view::npos) return make_error(std::string(source), where, "expected 'key = value'");
    std::string_view k = line.substr(0, eq), v = line.substr(eq + 1);
    while (!k.empty() && (k.back() == ' ' || k.back() == '\t')) k.remove_suffix(1);
    while (!v.empty() && (v.front() == ' ' || v.front() == '\t')) v.remove_prefix(1);
    std::string key(k), value(v);
    if (!config::valid_key(key)) return make_error(std::string(source), where, "bad key '" + key + "'");
    if (key == "rt.priority") {
      auto x = to_long(value, source, line_no, 0, 99);
      if (!x.ok()) return x.error();
      e.rt_priority = int(*x);
    } else if (key == "rt.processing_cpu" || key == "rt.capture_cpu") {
      auto x = to_long(value, source, line_no, -1, 1023);
      if (!x.ok()) return x.error();
      (key == "rt.capture_cpu" ? e.capture_cpu : e.processing_cpu) = int(*x);
    } else if (key == "watchdog.device") {
      e.watchdog_device = value;
    } else if (key == "watchdog.timeout_s") {
      auto x = to_long(value, source, line_no, 1, 600);
      if (!x.ok()) return x.error();
      e.watchdog_timeout_s = int(*x);
    } else if (key == "pipeline.ring_depth") {
      auto x = to_long(value, source, line_no, 1, 16);
      if (!x.ok()) return x.error();
      e.ring_depth = int(*x);
    } else if (key == "pipeline.group_max_wait_ms") {
      // How long a frame set waits for its last camera (0: one frame period).
      auto x = to_long(value, source, line_no, 0, 10000);
      if (!x.ok()) return x.error();
      e.group_max_wait_ms = int(*x);
    } else if (key == "fit.silhouettes") {
      auto x = to_long(value, source, line_no, 0, 1);
      if (!x.ok()) return x.error();
      e.fit_silhouettes = *x != 0;
    } else if (key == "pipeline.learn_frames") {
      auto x = to_long(value, source, line_no, 1, 10000);
      if (!x.ok()) return x.error();
      e.learn_frames = int(*x);
    } else {
      if (auto st = s.set(key, value); !st.ok())
        return make_error(std::string(source), where, st.error().text());
    }
  }
  settings = s;
  extras = e;
  return {};
}

Status load_config_file(const std::string& path, Settings& settings, BoxExtras& extras) {
  auto text = hal::read_file(path);
  if (!text.ok()) return text.error();
  return apply_config_text(*text, path, settings, extras);
}

}  // namespace hullcap::fw
