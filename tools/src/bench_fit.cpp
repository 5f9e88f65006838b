// `hullcap bench --stage fit`: posture fitting per frame, warm-started, on
// the voxels of a real motion (linear_walk rendered in the studio with its
// ground-truth masks, carved at 40 mm), obe and full mode, and the paper's
// gradient method for comparison; with the silhouettes (FitInput: the
// silhouette-consistency term, the default path when masks are given) and
// on voxels only. Also counts allocations in the loop.

#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "bench.hpp"
#include "eval_pipeline.hpp"
#include "hullcap/core/alloc_counter.hpp"
#include "hullcap/core/carve.hpp"
#include "hullcap/core/fit.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"

namespace hullcap::tools {
namespace {

int bench_fit(bench::Context& ctx) {
  auto rig = hal::load_rig_file(ctx.shared_dir + "/benchmark/paper_rig.json");
  if (!rig) return input_error(rig.error().text());
  auto motion = sim::load_benchmark_sequence("linear_walk", ctx.shared_dir);
  if (!motion) return input_error(motion.error().text());
  if (ctx.quick && motion->poses.size() > 6) motion->poses.resize(6);
  eval::RenderOptions ro;
  ro.from_images = false;  // the fit's input only; silhouettes are benchmarked in their own stage
  auto seq = eval::render_sequence(*rig, *motion, ro, nullptr);
  if (!seq) return input_error(seq.error().text());

  CarveConfig cc;
  cc.voxel_size_m = 0.040;
  Carver carver;
  if (auto st = carver.init(*rig, cc); !st) return input_error(st.error().text());
  VoxelSet vs;
  if (auto st = vs.init(carver.recommended_capacity()); !st) return input_error(st.error().text());
  std::vector<std::vector<Eigen::Vector3f>> frames;
  std::vector<std::vector<ConstMaskView>> frame_views;
  for (const auto& masks : seq->masks) {
    std::vector<ConstMaskView> views;
    for (const auto& m : masks) views.push_back(m.view());
    frame_views.push_back(views);
    if (auto st = carver.carve(views, 0xffffffffu >> (32 - views.size()), vs); !st) return input_error(st.error().text());
    frames.emplace_back(vs.centers().begin(), vs.centers().end());
  }
  long voxel_sum = 0;
  for (const auto& f : frames) voxel_sum += static_cast<long>(f.size());

  struct Variant {
    const char* label;
    const char* key;
    fit::FitMode mode;
    fit::Optimizer optimizer;
    bool silhouettes;
    bool arm_reseed = true;  // false: FitConfig::arm_reseed_iterations = 0 (to show what the re-seeding costs)
    int mesh_rays = -1;      // 0 / 1: FitConfig::silhouette_mesh_rays forced off / on (-1: the default)
  };
  const Variant variants[] = {
      {"fit obe + silhouettes (LM, 40 mm, warm)", "fit_obe_ms", fit::FitMode::kObe, fit::Optimizer::kLevenbergMarquardt, true},
      {"fit full + silhouettes (LM, 40 mm, warm)", "fit_full_ms", fit::FitMode::kFull, fit::Optimizer::kLevenbergMarquardt, true},
      {"fit full + silhouettes, ellipsoid rays (LM, 40 mm, warm)", "fit_full_ellipsoid_rays_ms", fit::FitMode::kFull,
       fit::Optimizer::kLevenbergMarquardt, true, true, 0},
      {"fit full + silhouettes, mesh-tight rays (LM, 40 mm, warm)", "fit_full_mesh_rays_ms", fit::FitMode::kFull,
       fit::Optimizer::kLevenbergMarquardt, true, true, 1},
      {"fit obe + silhouettes, no arm re-seeding (LM, 40 mm, warm)", "fit_obe_no_reseed_ms", fit::FitMode::kObe,
       fit::Optimizer::kLevenbergMarquardt, true, false},
      {"fit obe, voxels only (LM, 40 mm, warm)", "fit_obe_voxels_only_ms", fit::FitMode::kObe, fit::Optimizer::kLevenbergMarquardt, false},
      {"fit full, voxels only (LM, 40 mm, warm)", "fit_full_voxels_only_ms", fit::FitMode::kFull, fit::Optimizer::kLevenbergMarquardt, false},
      {"fit obe (paper gradient, 40 mm, voxels only)", "fit_obe_gradient_ms", fit::FitMode::kObe, fit::Optimizer::kGradient, false},
  };
  // Developer aid: HULLCAP_BENCH_FIT_VARIANTS=fit_obe_ms,fit_full_ms runs only
  // those variants (by JSON key), for quick side-by-side runs of two binaries.
  const char* only = std::getenv("HULLCAP_BENCH_FIT_VARIANTS");
  const auto selected = [&](const char* key) {
    if (!only || !*only) return true;
    const std::string list = std::string(",") + only + ",";
    return list.find(std::string(",") + key + ",") != std::string::npos;
  };
  for (const Variant& v : variants) {
    if (!selected(v.key)) continue;
    fit::FitConfig cfg;
    cfg.mode = v.mode;
    cfg.optimizer = v.optimizer;
    if (!v.arm_reseed) cfg.arm_reseed_iterations = 0;
    if (v.mesh_rays >= 0) cfg.silhouette_mesh_rays = v.mesh_rays == 1;
    fit::PostureTracker tracker;
    if (auto st = tracker.init(seq->shape, cfg); !st) return input_error(st.error().text());
    if (v.silhouettes)
      if (auto st = tracker.set_cameras(rig->cameras); !st) return input_error(st.error().text());
    const auto input = [&](std::size_t f) {
      fit::FitInput in;
      in.voxels = frames[f];
      if (v.silhouettes) in.masks = frame_views[f];
      return in;
    };
    body::Pose pose;
    fit::FitReport report;
    std::vector<double> ms;
    const int target = v.optimizer == fit::Optimizer::kGradient ? std::min(ctx.frames, 40) : ctx.frames;
    ms.reserve(static_cast<std::size_t>(target));  // so that only the tracker's allocations are counted
    std::uint64_t allocations = 0;
    int reinits = 0;
    long iterations = 0;  // optimiser iterations of the timed frames (re-seeding included)
    while (static_cast<int>(ms.size()) < target) {
      // Each pass over the clip starts with an initialisation (not timed).
      tracker.reset();
      if (auto st = tracker.track(input(0), pose, report); !st) return input_error(st.error().text());
      for (std::size_t f = 1; f < frames.size() && static_cast<int>(ms.size()) < target; ++f) {
        alloc::Scope scope;
        bench::Stopwatch sw;
        const fit::FitInput in = input(f);
        (void)tracker.track(in, pose, report);
        ms.push_back(sw.elapsed_ms());
        allocations += scope.count();
        reinits += report.initialized ? 1 : 0;
        iterations += report.iterations;
      }
    }
    const auto s = bench::summarize(ms);
    ctx.print(v.label, s);
    std::printf("    %.1f optimiser iterations per frame\n", static_cast<double>(iterations) / static_cast<double>(ms.size()));
    JsonValue j = s.to_json();
    j.set("allocations", static_cast<double>(allocations));
    j.set("reinitializations", reinits);
    j.set("iterations_per_frame", static_cast<double>(iterations) / static_cast<double>(ms.size()));
    j.set("mean_voxels", static_cast<double>(voxel_sum) / frames.size());
    ctx.json.set(v.key, j);
  }
  std::printf("  (%zu frames of linear_walk, %.0f voxels per frame on average)\n", frames.size(),
              static_cast<double>(voxel_sum) / frames.size());
  return 0;
}

}  // namespace

HULLCAP_BENCH_STAGE("fit", "posture fitting per frame (obe, full, paper gradient)", 30, bench_fit);

}  // namespace hullcap::tools
