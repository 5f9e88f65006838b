// `hullcap bench --stage studio`: what the virtual studio costs per
// camera-frame (paper rig, 640 x 480, a walking-like pose that changes every
// frame), so that docs/studio.md can show rendering does not limit an
// evaluation run.
#include <cmath>
#include <vector>

#include "bench.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/studio.hpp"

namespace {

using namespace hullcap;
namespace bench = hullcap::tools::bench;

int bench_studio(bench::Context& ctx) {
  auto rig = hal::load_rig_file(hal::default_rig_path());
  if (!rig) {
    std::fprintf(stderr, "%s\n", rig.error().text().c_str());
    return 1;
  }
  if (ctx.quick) rig->cameras.resize(1);
  bench::Stopwatch init_watch;
  sim::Studio studio;
  if (auto st = studio.init(*rig, body::default_body_shape()); !st) {
    std::fprintf(stderr, "%s\n", st.error().text().c_str());
    return 1;
  }
  const double init_ms = init_watch.elapsed_ms();
  const int frames = ctx.quick ? 5 : std::max(10, ctx.frames / 4);
  std::vector<std::uint8_t> yuyv(studio.frame_bytes(0));
  Image<std::uint8_t> sil(studio.width(0), studio.height(0)), shadow(studio.width(0), studio.height(0));
  std::vector<double> render_ms, empty_ms;
  for (int f = 0; f < frames; ++f) {
    body::Pose pose = body::Pose::Zero();
    const double phase = f * 0.25;
    pose[body::kRootX] = -1.0 + 0.05 * f;
    pose[body::kRootZ] = 1.0;
    pose[body::kHipLFlexion] = 0.4 * std::sin(phase);
    pose[body::kHipRFlexion] = -0.4 * std::sin(phase);
    pose[body::kKneeLFlexion] = 0.3 + 0.3 * std::sin(phase + 1);
    pose[body::kKneeRFlexion] = 0.3 - 0.3 * std::sin(phase + 1);
    pose[body::kShoulderLFlexion] = -0.3 * std::sin(phase);
    pose[body::kShoulderRFlexion] = 0.3 * std::sin(phase);
    for (int c = 0; c < studio.camera_count(); ++c) {
      bench::Stopwatch sw;
      (void)studio.render(c, pose, f, yuyv.data(), sil.view(), shadow.view());
      render_ms.push_back(sw.elapsed_ms());
      sw.restart();
      studio.render_empty(c, f, yuyv.data());
      empty_ms.push_back(sw.elapsed_ms());
    }
  }
  const bench::Summary r = bench::summarize(render_ms), e = bench::summarize(empty_ms);
  ctx.print("studio render (per camera-frame, 640x480, masks)", r);
  ctx.print("studio render_empty (per camera-frame)", e);
  std::printf("  studio init (%zu cameras: rays, room, raster grid)  %.0f ms\n", rig->cameras.size(), init_ms);
  JsonValue j = JsonValue::new_object();
  j.set("render_ms", r.to_json());
  j.set("render_empty_ms", e.to_json());
  j.set("init_ms", init_ms);
  j.set("cameras", static_cast<int>(rig->cameras.size()));
  ctx.json.set("studio", std::move(j));
  return 0;
}

}  // namespace

HULLCAP_BENCH_STAGE("studio", "virtual studio rendering per camera-frame", 5, bench_studio);
