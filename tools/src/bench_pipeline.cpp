// `hullcap bench --stage pipeline`: the firmware pipeline on the default
// profile (5 cameras 640 x 480 at 25 fps from the virtual studio, 40 mm
// voxels, obe fitting), in real time: end-to-end latency from the arrival
// of the last frame of a set to the CAN write (median, p99, max) and the
// CPU the pipeline's threads used, as % of one core.
#include <algorithm>
#include <cstdlib>
#include <cstdio>
#include <memory>
#include <vector>

#include "bench.hpp"
#include "hullcap/hal/can_bus.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/sim/virtual_camera.hpp"
#include "pipeline.hpp"

namespace {

using namespace hullcap;

int bench_pipeline(tools::bench::Context& ctx) {
  sim::VirtualFeedOptions vo;
  vo.shared_dir = ctx.shared_dir;
  vo.rig_path = ctx.source_dir + "/data/rigs/paper-5cam.rig";
  vo.empty_frames = 25;
  auto feed = std::make_shared<sim::VirtualFeed>();
  if (auto st = feed->init(vo); !st.ok()) {
    std::fprintf(stderr, "bench pipeline: %s\n", st.error().text().c_str());
    return 1;
  }
  sim::register_virtual_camera_backend(feed);
  fw::PipelineConfig cfg;
  for (int k = 0; k < feed->camera_count(); ++k) cfg.cameras.push_back("virtual:" + std::to_string(k));
  cfg.fps = feed->fps();
  cfg.learn_frames = 25;
  cfg.voxel_mm = 40;
  cfg.fit_mode = fit::FitMode::kObe;
  const int sets = ctx.quick ? 50 : std::max(100, ctx.frames);
  cfg.latency_log_capacity = sets + 1000;
  std::string log = ctx.source_dir + "/build/bench-pipeline.log";
  if (const char* t = std::getenv("HULLCAP_TEST_TMP")) log = std::string(t) + "/bench-pipeline.log";
  auto bus = hal::open_candump_log(log, "can0", true);
  if (!bus.ok()) {
    std::fprintf(stderr, "bench pipeline: %s\n", bus.error().text().c_str());
    return 1;
  }
  fw::Pipeline box;
  if (auto st = box.init(cfg, bus->get(), &feed->rig()); !st.ok()) {
    std::fprintf(stderr, "bench pipeline: %s\n", st.error().text().c_str());
    return 1;
  }
  if (auto st = box.start(); !st.ok()) return 1;
  // Learning first, then measure `sets` tracked sets.
  const std::int64_t give_up = hal::monotonic_ns() + std::int64_t((sets / cfg.fps + 60) * 1e9);
  while (box.state() == fw::BoxState::kLearnBackground && hal::monotonic_ns() < give_up) hal::sleep_for_ns(20'000'000);
  const std::uint64_t start_sets = box.sets_processed();
  const double cpu0 = box.processing_cpu_seconds(), cap0 = box.capture_cpu_seconds();
  const std::int64_t t0 = hal::monotonic_ns();
  tools::ProgressBar bar("pipeline", sets);
  while (box.sets_processed() < start_sets + std::uint64_t(sets) && hal::monotonic_ns() < give_up) {
    hal::sleep_for_ns(50'000'000);
    bar.update(long(box.sets_processed() - start_sets));
  }
  bar.finish();
  const double wall = double(hal::monotonic_ns() - t0) * 1e-9;
  const double cpu = box.processing_cpu_seconds() - cpu0, cap = box.capture_cpu_seconds() - cap0;
  fw::PipelineStatus status;
  box.snapshot(status);
  box.stop();
  std::vector<float> lat = box.latency_log();
  // Only the measured window (the log holds everything since tracking began).
  std::vector<double> ms;
  for (std::size_t i = 0; i < lat.size(); ++i) ms.push_back(lat[i]);
  if (ms.size() > std::size_t(sets)) ms.erase(ms.begin(), ms.end() - sets);
  auto s = tools::bench::summarize(ms);
  ctx.print("pipeline latency (last frame of a set -> CAN write)", s);
  const double fps = double(box.sets_processed() - start_sets) / wall;
  std::printf("  pipeline  %.2f sets/s, CPU processing thread %.1f %% + capture thread %.1f %% of one core, %llu sets dropped\n",
              fps, 100.0 * cpu / wall, 100.0 * cap / wall, static_cast<unsigned long long>(status.sets_dropped));
  JsonValue j = JsonValue::new_object();
  j.set("latency_ms", s.to_json());
  j.set("fps", JsonValue(fps));
  j.set("cpu_percent_processing", JsonValue(100.0 * cpu / wall));
  j.set("cpu_percent_capture", JsonValue(100.0 * cap / wall));
  j.set("sets_dropped", JsonValue(double(status.sets_dropped)));
  j.set("cameras", JsonValue(double(feed->camera_count())));
  j.set("voxel_mm", JsonValue(40.0));
  ctx.json.set("pipeline", j);
  return 0;
}

}  // namespace

HULLCAP_BENCH_STAGE("pipeline", "hullcapd pipeline in real time: latency to the CAN write, CPU", 40, bench_pipeline);
