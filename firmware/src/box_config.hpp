#pragma once
// From the box's settings (settings.hpp: the console's registry, the config
// store, a --config file) to the pipeline's configuration, plus the few
// options of hullcapd that are not console settings (real time, watchdog).
//
//   fw::Settings s;  fw::BoxExtras extras;
//   if (auto st = fw::load_config_file("box.conf", s, extras); !st) ...   // names file:line
//   fw::PipelineConfig cfg = fw::pipeline_config_from(s, extras);

#include <string>
#include <vector>

#include "hullcap/core/result.hpp"
#include "pipeline.hpp"
#include "settings.hpp"

namespace hullcap::fw {

// hullcapd options that the console registry does not hold; set in a
// --config file as `rt.priority = 10`, `rt.processing_cpu = 1`,
// `rt.capture_cpu = 0`, `watchdog.device = /dev/watchdog`,
// `watchdog.timeout_s = 10`, `pipeline.ring_depth = 2`,
// `pipeline.learn_frames = 50`, `pipeline.group_max_wait_ms = 200`,
// `fit.silhouettes = 0` (the voxels alone).
struct BoxExtras {
  int rt_priority = 0;
  int processing_cpu = -1;
  int capture_cpu = -1;
  std::string watchdog_device;
  int watchdog_timeout_s = 10;
  int ring_depth = 2;
  int group_max_wait_ms = 0;  // `pipeline.group_max_wait_ms`; 0 = one frame period (the default)
  int learn_frames = 0;  // 0 = the setting background.frames
  bool fit_silhouettes = true;  // `fit.silhouettes = 0|1`: the fit's silhouette term
};

// The camera specs the settings describe (camera.backend, camera.devices,
// camera.count, camera.replay_path). "sim" gives virtual:0..count-1.
Result<std::vector<std::string>> camera_specs_from(const Settings& s);

// The learning length the background thresholds are normalised to
// (BackgroundConfig::reference_frames): background.frames' default.
inline constexpr int kThresholdReferenceFrames = 200;

PipelineConfig pipeline_config_from(const Settings& s, const BoxExtras& extras);
// The settings performer.* as the tracker's build.
fit::PerformerBuild performer_build_from(const Settings& s);

// A configuration file in the store's format (config_format.hpp; the CRC
// line is optional in a hand-written file). Every key is applied through
// Settings::set (or to `extras`); the first bad line is the error, and
// nothing is changed then.
Status load_config_file(const std::string& path, Settings& settings, BoxExtras& extras);
// Same from text (tests).
Status apply_config_text(std::string_view text, std::string_view source, Settings& settings, BoxExtras& extras);

}  // namespace hullcap::fw
