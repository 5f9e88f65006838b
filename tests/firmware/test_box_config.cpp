// hullcapd's --config file: console settings and the box-only keys
// (real time, watchdog, pipeline, fit) reach the pipeline's configuration;
// a bad line is named and changes nothing.
#include <catch2/catch.hpp>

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
