// hullcapd's --config file: console settings and the box-only keys
// (real time, watchdog, pipeline, fit) reach the pipeline's configuration;
// a bad line is named and changes nothing.
#include <catch2/catch.hpp>

#include <cmath>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "box_config.hpp"

using namespace hullcap;

TEST_CASE("config file: box-only keys reach the pipeline configuration") {
  fw::Settings settings;
  fw::BoxExtras extras;
  const char* text =
      "# a hand-written box.conf\n"
      "voxel_mm = 35\n"
      "rt.priority = 10\n"
      "rt.processing_cpu = 1\n"
      "rt.capture_cpu = 0\n"
      "pipeline.ring_depth = 3\n"
      "pipeline.group_max_wait_ms = 200\n"
      "pipeline.learn_frames = 30\n"
      "fit.silhouettes = 0\n";
  REQUIRE(fw::apply_config_text(text, "box.conf", settings, extras).ok());
  const fw::PipelineConfig c = fw::pipeline_config_from(settings, extras);
  CHECK(c.voxel_mm == 35.0);
  CHECK(c.rt_priority == 10);
  CHECK(c.processing_cpu == 1);
  CHECK(c.capture_cpu == 0);
  CHECK(c.ring_depth == 3);
  CHECK(c.group_max_wait_ms == 200.0);
  CHECK(c.learn_frames == 30);
  CHECK_FALSE(c.fit_silhouettes);
}

TEST_CASE("config file: the fit's silhouette term is on by default") {
  fw::Settings settings;
  fw::BoxExtras extras;
  CHECK(fw::pipeline_config_from(settings, extras).fit_silhouettes);
  REQUIRE(fw::apply_config_text("fit.silhouettes = 1\n", "box.conf", settings, extras).ok());
  CHECK(fw::pipeline_config_from(settings, extras).fit_silhouettes);
}

TEST_CASE("config file: a bad line is named, and nothing is changed") {
  fw::Settings settings;
  fw::BoxExtras extras;
  const fw::Settings settings_before = settings;
  auto st = fw::apply_config_text("rt.priority = 5\nfit.silhouettes = maybe\n", "box.conf", settings, extras);
  REQUIRE_FALSE(st.ok());
  const std::string text = st.error().text();
  CHECK(text.find("box.conf") != std::string::npos);
  CHECK(text.find("line 2") != std::string::npos);
  CHECK(extras.rt_priority == 0);  // line 1 was not applied either
  CHECK(extras.fit_silhouettes);
  CHECK(settings == settings_before);

  auto st2 = fw::apply_config_text("voxel_mm = 35\nnot a key value line\n", "box.conf", settings, extras);
  REQUIRE_FALSE(st2.ok());
  CHECK(st2.error().text().find("line 2") != std::string::npos);
  CHECK(settings == settings_before);
}

TEST_CASE("fit.init_iterations_per_frame: default 90, from a config file and the console's set, validated") {
  fw::Settings settings;
  fw::BoxExtras extras;
  CHECK(fw::pipeline_config_from(settings, extras).fit_init_iterations_per_frame == 90);
  CHECK(fw::PipelineConfig{}.fit_init_iterations_per_frame == 90);
  const fw::SettingSpec* spec = fw::find_setting("fit.init_iterations_per_frame");
  REQUIRE(spec);
  CHECK(spec->restart);  // the tracker is sized at init: takes effect after restart
  CHECK(fw::describe_range(*spec) == "int 0..10000");
  REQUIRE(fw::apply_config_text("fit.init_iterations_per_frame = 40\n", "box.conf", settings, extras).ok());
  CHECK(fw::pipeline_config_from(settings, extras).fit_init_iterations_per_frame == 40);
  // What the console's `set` calls.
  REQUIRE(settings.set("fit.init_iterations_per_frame", "25").ok());
  CHECK(fw::pipeline_config_from(settings, extras).fit_init_iterations_per_frame == 25);
  for (const char* bad : {"-1", "10001", "many", "2.5"}) {
    const fw::Settings before = settings;
    auto st = settings.set("fit.init_iterations_per_frame", bad);
    CHECK_FALSE(st.ok());
    CHECK(st.error().text().find("fit.init_iterations_per_frame") != std::string::npos);
    CHECK(settings == before);
  }
  auto st = fw::apply_config_text("fit.init_iterations_per_frame = 20000\n", "box.conf", settings, extras);
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().text().find("box.conf") != std::string::npos);
  CHECK(st.error().text().find("line 1") != std::string::npos);
  CHECK(fw::pipeline_config_from(settings, extras).fit_init_iterations_per_frame == 25);
}

namespace {
// The pipeline configuration's fields that settings feed, as text.
std::string settings_fields(const fw::PipelineConfig& c) {
  std::ostringstream o;
  o << c.width << ' ' << c.height << ' ' << c.fps << ' ' << c.group_tolerance_ms << ' ' << c.voxel_mm << ' '
    << int(c.fit_mode) << ' ' << c.obe_iterations << ' ' << c.can.heartbeat_ms << ' ' << c.learn_frames << ' '
    << c.learn_at_boot << ' ' << c.background.alpha_tol << ' ' << c.background.alpha_shadow << ' '
    << c.background.adaptation_alpha << ' ' << c.calibration_path << ' ' << c.can.base_id << ' ' << c.can.bitrate << ' '
    << c.can.fd << ' ' << c.can.fd_data_bitrate << ' ' << c.can.output_divider << ' ' << c.can.sync_trigger << ' '
    << c.can.sync_id << ' ' << int(c.can.node_id) << ' ' << c.fit_init_iterations_per_frame << ' '
    << c.performer.stature_m << ' ' << c.performer.arm_scale << ' ' << c.performer.leg_scale << ' '
    << c.performer.girth_scale;
  return o.str();
}
}  // namespace

TEST_CASE("no forgotten setting: each one changes the pipeline's configuration, or is read where it is used") {
  // Until the eighth session the console took and saved fit.max_iterations,
  // tracking.auto_init, can.heartbeat_ms, can.enable and can.iface, and the
  // box never read them. Now every key either changes what
  // pipeline_config_from() gives, or is one of these, read where it is used:
  const std::set<std::string> read_elsewhere = {
      "camera.backend", "camera.count", "camera.devices", "camera.replay_path",  // camera_specs_from()
      "can.enable", "can.iface", "can.log_path", "console.baud",                 // hullcapd at start
      "record.path",                                                             // at each 'record start'
      "log.level",                                                               // at once (apply_setting)
  };
  CHECK(fw::find_setting("tracking.auto_init") == nullptr);  // removed: the box always finds the person itself
  const fw::BoxExtras extras;
  const std::string defaults = settings_fields(fw::pipeline_config_from(fw::Settings{}, extras));
  int checked = 0;
  for (const fw::SettingSpec& spec : fw::setting_specs()) {
    const std::string key(spec.key);
    if (read_elsewhere.count(key)) continue;
    // A valid value other than the default.
    std::vector<std::string> candidates;
    switch (spec.type) {
      case fw::SettingType::kBool: candidates = {spec.default_value == "on" ? "off" : "on"}; break;
      case fw::SettingType::kEnum: {
        std::string choices(spec.choices);
        for (std::size_t p = 0; p <= choices.size();) {
          const std::size_t bar = std::min(choices.find('|', p), choices.size());
          candidates.push_back(choices.substr(p, bar - p));
          p = bar + 1;
        }
        break;
      }
      case fw::SettingType::kString: candidates = {"/tmp/elsewhere"}; break;
      default: {
        const long lo = long(std::ceil(spec.min)), hi = long(std::floor(spec.max));
        for (long v : {hi, lo, (lo + hi) / 2, lo + 1}) candidates.push_back(std::to_string(v));
        if (spec.type == fw::SettingType::kFloat)  // a range inside one integer (performer.arm_scale)
          for (double v : {spec.max, spec.min}) candidates.push_back(std::to_string(v));
      }
    }
    bool changed = false, accepted = false;
    for (const std::string& v : candidates) {
      if (v == spec.default_value) continue;
      fw::Settings s;
      if (!s.set(key, v).ok()) continue;
      accepted = true;
      changed = settings_fields(fw::pipeline_config_from(s, extras)) != defaults;
      if (changed) break;
    }
    INFO(key);
    CHECK(accepted);
    CHECK(changed);
    // The pipeline's configuration is built at start and restart, so such a
    // key takes effect after a restart and says so; background.frames also
    // at each 'background learn' (BoxConsoleHost passes it with the command).
    // performer.* at once too (apply_setting -> Pipeline::set_performer; `performer keep`).
    if (key != "background.frames" && key.rfind("performer.", 0) != 0) CHECK(spec.restart);
    ++checked;
  }
  CHECK(checked >= 20);
}
