// `hullcap bench`: per-stage time per frame (median, p99) on one core, for the
// paper rig (5 cameras, 640 x 480). Stages register in their own files
// (bench.hpp); this file holds the command and the silhouette and carving
// stages (issue 3).
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sched.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <string>
#include <vector>

#include "bench.hpp"
#include "command.hpp"
#include "hullcap/core/alloc_counter.hpp"
#include "hullcap/core/carve.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/core/silhouette.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "hullcap/sim/studio.hpp"

namespace hullcap::tools {
namespace {

std::string cpu_model() {
  auto text = hal::read_file("/proc/cpuinfo");
  if (!text) return "unknown";
  const std::string& s = *text;
  std::string cpu = "unknown";
  const auto p = s.find("model name");
  if (p != std::string::npos) {
    const auto colon = s.find(':', p), end = s.find('\n', p);
    if (colon != std::string::npos && end != std::string::npos) cpu = s.substr(colon + 2, end - colon - 2);
  }
  int n = 0;
  for (auto q = s.find("processor"); q != std::string::npos; q = s.find("processor", q + 1)) ++n;
  return cpu + " (" + std::to_string(n) + " logical CPUs)";
}

// Recorded studio input shared by the silhouette and carving stages: the
// empty scene for learning, the linear walk's frames and ground-truth masks.
struct Recording {
  Rig rig;
  int cams = 0;
  int learn = 0;
  std::vector<std::vector<std::uint8_t>> empty;                 // [cam * learn + i]
  std::vector<std::vector<std::vector<std::uint8_t>>> frames;   // [frame][cam]
  std::vector<std::vector<Image<std::uint8_t>>> truth;          // [frame][cam]
};

Result<Recording*> recording(bench::Context& ctx) {
  static Recording rec;
  static bool ready = false;
  if (ready) return &rec;
  auto rig = hal::load_rig_file(hal::default_rig_path());
  if (!rig) return rig.error();
  auto motion = sim::load_benchmark_sequence("linear_walk", ctx.shared_dir);
  if (!motion) return motion.error();
  sim::Studio studio;
  if (auto st = studio.init(*rig, motion->shape, {}); !st) return st.error();
  rec.rig = *rig;
  rec.cams = studio.camera_count();
  rec.learn = ctx.quick ? 20 : 200;
  const int nframes = std::min<int>(ctx.quick ? 4 : 24, static_cast<int>(motion->poses.size()));
  ProgressBar bar("bench: render the linear walk", static_cast<long>(rec.cams) * (rec.learn + nframes));
  long done = 0;
  rec.empty.resize(static_cast<std::size_t>(rec.cams) * rec.learn);
  for (int c = 0; c < rec.cams; ++c)
    for (int i = 0; i < rec.learn; ++i) {
      auto& buf = rec.empty[static_cast<std::size_t>(c) * rec.learn + i];
      buf.resize(studio.frame_bytes(c));
      studio.render_empty(c, i, buf.data());
      bar.update(++done);
    }
  rec.frames.resize(nframes);
  rec.truth.resize(nframes);
  for (int f = 0; f < nframes; ++f) {
    rec.frames[f].resize(rec.cams);
    rec.truth[f].resize(rec.cams);
    // Every other frame of the walk: more variety in the short loop.
    const auto& pose = motion->poses[std::min<std::size_t>(motion->poses.size() - 1, static_cast<std::size_t>(f) * 2 % motion->poses.size())];
    for (int c = 0; c < rec.cams; ++c) {
      rec.frames[f][c].resize(studio.frame_bytes(c));
      rec.truth[f][c].reset(studio.width(c), studio.height(c));
      studio.render(c, pose, rec.learn + f, rec.frames[f][c].data(), rec.truth[f][c].view(), MaskView{});
      bar.update(++done);
    }
  }
  bar.finish();
  ready = true;
  return &rec;
}

bench::Context* g_ctx = nullptr;

// Allocation counts of the measured loops (silhouettes + carving), per frame.
double g_allocs = 0;
long g_alloc_frames = 0;

void record_allocs(std::uint64_t count, long frames) {
  g_allocs += static_cast<double>(count);
  g_alloc_frames += frames;
  const double per = g_alloc_frames ? g_allocs / static_cast<double>(g_alloc_frames) : 0;
  // Stages add to the key; the value is the running figure.
  if (g_ctx) g_ctx->json.set("allocations_per_frame", per);
}

// Thread CPU time (ms): what the stage cost this thread, without the time
// other processes held the core (the machine is shared while we measure).
double thread_cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) * 1e-6;
}

bool same_pixels(const Image<std::uint8_t>& a, const Image<std::uint8_t>& b) {
  return a.width() == b.width() && a.height() == b.height() &&
         std::memcmp(a.data(), b.data(), static_cast<std::size_t>(a.width()) * a.height()) == 0;
}

// Silhouettes of the 5 cameras: first the default alone (the goal's
// figure), then three implementations side by side in one run
// (interleaved per frame, so that the machine's load hits all alike):
// classify() with the kernels init() chose (the default: AVX2 where the CPU
// has it), classify() with the baseline kernels (SSE2 here; what NEON
// builds run), and classify_reference() (the first implementation). Their
// masks are compared on every frame.
int bench_silhouettes(bench::Context& ctx) {
  auto rec = recording(ctx);
  if (!rec) return input_error(rec.error().text());
  Recording& r = **rec;
  constexpr int kVariants = 3;
  const char* names[kVariants] = {"default", "baseline", "reference"};
  std::vector<BackgroundModel> models[kVariants];
  std::vector<Image<std::uint8_t>> masks[kVariants];
  for (int v = 0; v < kVariants; ++v) {
    models[v].resize(r.cams);
    masks[v].resize(r.cams);
    BackgroundConfig cfg;
    if (v == 1) cfg.simd = SimdLevel::kBaseline;
    for (int c = 0; c < r.cams; ++c) {
      const int w = r.rig.cameras[c].intrinsics.width, h = r.rig.cameras[c].intrinsics.height;
      if (auto st = models[v][c].init(w, h, cfg); !st) return input_error(st.error().text());
      masks[v][c].reset(w, h);
      for (int i = 0; i < r.learn; ++i)
        if (auto st = models[v][c].learn({r.empty[static_cast<std::size_t>(c) * r.learn + i].data(), w, h, 2L * w}); !st)
          return input_error(st.error().text());
      if (auto st = models[v][c].finish_learning(); !st) return input_error(st.error().text());
    }
  }
  const int frames = ctx.frames;
  std::vector<double> all_ms[kVariants], cpu_ms[kVariants], per_cam_ms;
  for (int v = 0; v < kVariants; ++v) {
    all_ms[v].reserve(frames);
    cpu_ms[v].reserve(frames);
  }
  per_cam_ms.reserve(static_cast<std::size_t>(frames) * r.cams);
  long differing = 0;
  std::vector<double> alone_ms, alone_cpu_ms;
  alone_ms.reserve(frames);
  alone_cpu_ms.reserve(frames);
  std::vector<BackgroundModel> alone_models = models[0];  // its own copy: the side-by-side models stay in step
  alloc::Scope scope;
  // 1. The default alone, as the box runs it (one set of 5 models): the
  //    figures of the goal.
  for (int f = 0; f < frames; ++f) {
    const auto& set = r.frames[f % r.frames.size()];
    const double cpu0 = thread_cpu_ms();
    bench::Stopwatch all;
    for (int c = 0; c < r.cams; ++c) {
      const int w = masks[0][c].width(), h = masks[0][c].height();
      bench::Stopwatch one;
      if (auto st = alone_models[c].classify({set[c].data(), w, h, 2L * w}, masks[0][c].view()); !st)
        return input_error(st.error().text());
      per_cam_ms.push_back(one.elapsed_ms());
    }
    alone_ms.push_back(all.elapsed_ms());
    alone_cpu_ms.push_back(thread_cpu_ms() - cpu0);
  }
  // 2. The three side by side, interleaved per frame (three times the
  //    memory in use, so each runs slower than alone).
  for (int f = 0; f < frames; ++f) {
    const auto& set = r.frames[f % r.frames.size()];
    for (int v = 0; v < kVariants; ++v) {
      const double cpu0 = thread_cpu_ms();
      bench::Stopwatch all;
      for (int c = 0; c < r.cams; ++c) {
        const int w = masks[v][c].width(), h = masks[v][c].height();
        const YuyvView view{set[c].data(), w, h, 2L * w};
        auto st = v == 2 ? models[v][c].classify_reference(view, masks[v][c].view())
                         : models[v][c].classify(view, masks[v][c].view());
        if (!st) return input_error(st.error().text());
      }
      all_ms[v].push_back(all.elapsed_ms());
      cpu_ms[v].push_back(thread_cpu_ms() - cpu0);
    }
    for (int c = 0; c < r.cams; ++c)
      if (!same_pixels(masks[0][c], masks[2][c]) || !same_pixels(masks[1][c], masks[2][c])) ++differing;
  }
  const std::uint64_t allocs = scope.count();
  bench::Summary s[kVariants], cpu[kVariants];
  for (int v = 0; v < kVariants; ++v) {
    s[v] = bench::summarize(all_ms[v]);
    cpu[v] = bench::summarize(cpu_ms[v]);
  }
  const auto one = bench::summarize(per_cam_ms), alone = bench::summarize(alone_ms),
             alone_cpu = bench::summarize(alone_cpu_ms);
  const std::string kernels = models[0][0].kernel_name();
  ctx.print("silhouettes, 5 cameras 640x480 (" + kernels + " kernels)", alone);
  ctx.print("silhouettes, one camera (" + kernels + ")", one);
  std::printf("  thread CPU time, 5 cameras: median %.3f ms\n", alone_cpu.median_ms);
  std::printf("  side by side, interleaved per frame:\n");
  ctx.print("  default (" + kernels + " kernels)", s[0]);
  ctx.print("  baseline kernels", s[1]);
  ctx.print("  reference (first implementation)", s[2]);
  std::printf("    thread CPU time: median %.3f ms (%s) / %.3f ms (baseline) / %.3f ms (reference)\n",
              cpu[0].median_ms, kernels.c_str(), cpu[1].median_ms, cpu[2].median_ms);
  std::printf("    masks differing from the reference: %ld of %ld camera frames\n", differing,
              static_cast<long>(frames) * r.cams);
  ctx.json.set("silhouettes_ms", alone.median_ms);
  ctx.json.set("silhouettes_p99_ms", alone.p99_ms);
  ctx.json.set("silhouettes_one_camera_ms", one.median_ms);
  ctx.json.set("silhouettes", alone.to_json());
  ctx.json.set("silhouettes_kernels", kernels);
  ctx.json.set("silhouettes_cpu_ms", alone_cpu.median_ms);
  JsonValue variants = JsonValue::new_object();
  for (int v = 0; v < kVariants; ++v) {
    JsonValue o = s[v].to_json();
    o.set("cpu_median", cpu[v].median_ms);
    variants.set(names[v], o);
  }
  ctx.json.set("silhouettes_variants", variants);
  ctx.json.set("silhouettes_masks_differing", static_cast<double>(differing));
  ctx.json.set("silhouettes_allocations", static_cast<double>(allocs));
  record_allocs(allocs, static_cast<long>(frames) * (kVariants + 1));
  std::printf("  allocations in the silhouette loops: %llu over %d frames x (1 + %d variants)\n",
              static_cast<unsigned long long>(allocs), frames, kVariants);
  return 0;
}

Status plot_carve(const std::string& path, const std::vector<int>& sizes, const std::vector<double>& blocks,
                  const std::vector<double>& tracking) {
  const int W = 720, H = 480, L = 80, R = 30, T = 40, B = 60;
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  double ymax = 0;
  for (double v : blocks) ymax = std::max(ymax, v);
  for (double v : tracking) ymax = std::max(ymax, v);
  ymax = ymax > 0 ? ymax * 1.15 : 1;
  auto X = [&](double s) { return L + (s - 20.0) / 45.0 * (W - L - R); };
  auto Y = [&](double ms) { return H - B - ms / ymax * (H - T - B); };
  cv::line(img, {L, H - B}, {W - R, H - B}, cv::Scalar(0, 0, 0), 1);
  cv::line(img, {L, T}, {L, H - B}, cv::Scalar(0, 0, 0), 1);
  for (int s = 25; s <= 60; s += 5) {
    cv::line(img, {static_cast<int>(X(s)), H - B}, {static_cast<int>(X(s)), H - B + 5}, cv::Scalar(0, 0, 0));
    cv::putText(img, std::to_string(s), {static_cast<int>(X(s)) - 9, H - B + 22}, cv::FONT_HERSHEY_SIMPLEX, 0.5,
                cv::Scalar(0, 0, 0));
  }
  for (int k = 0; k <= 5; ++k) {
    const double v = ymax * k / 5;
    char b[32];
    std::snprintf(b, sizeof b, "%.2f", v);
    cv::putText(img, b, {8, static_cast<int>(Y(v)) + 5}, cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0));
    cv::line(img, {L, static_cast<int>(Y(v))}, {W - R, static_cast<int>(Y(v))}, cv::Scalar(225, 225, 225));
  }
  cv::putText(img, "voxel size (mm)", {W / 2 - 60, H - 15}, cv::FONT_HERSHEY_SIMPLEX, 0.55, cv::Scalar(0, 0, 0));
  cv::putText(img, "carve time per frame, 5 cameras (ms, median)", {L, 25}, cv::FONT_HERSHEY_SIMPLEX, 0.55,
              cv::Scalar(0, 0, 0));
  // Fit t = a / s^2 to the block scheme (the paper: cost ~ square of linear resolution).
  double num = 0, den = 0;
  for (std::size_t i = 0; i < sizes.size(); ++i) {
    const double x = 1.0 / (sizes[i] * sizes[i]);
    num += x * blocks[i];
    den += x * x;
  }
  const double a = den > 0 ? num / den : 0;
  std::vector<cv::Point> curve;
  for (double s = 25; s <= 60; s += 0.5) curve.emplace_back(static_cast<int>(X(s)), static_cast<int>(Y(a / (s * s))));
  cv::polylines(img, curve, false, cv::Scalar(160, 160, 160), 1, cv::LINE_AA);
  auto series = [&](const std::vector<double>& v, const cv::Scalar& col) {
    std::vector<cv::Point> pts;
    for (std::size_t i = 0; i < sizes.size() && i < v.size(); ++i) pts.emplace_back(static_cast<int>(X(sizes[i])), static_cast<int>(Y(v[i])));
    cv::polylines(img, pts, false, col, 2, cv::LINE_AA);
    for (auto& p : pts) cv::circle(img, p, 4, col, cv::FILLED, cv::LINE_AA);
  };
  series(tracking, cv::Scalar(40, 120, 230));
  series(blocks, cv::Scalar(200, 80, 20));
  cv::putText(img, "blocks (default)", {W - 250, 60}, cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(200, 80, 20));
  cv::putText(img, "boundary tracking (paper)", {W - 250, 80}, cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(40, 120, 230));
  cv::putText(img, "fit a / s^2", {W - 250, 100}, cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(140, 140, 140));
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", img, png)) return make_error(path, "", "PNG encoding failed");
  return hal::write_file_atomic(path, std::string_view(reinterpret_cast<const char*>(png.data()), png.size()));
}

std::string g_plot_path;
int g_surface_steps = 4;  // --surface-steps: bisections per edge for the surface-point timing

int bench_carve(bench::Context& ctx) {
  auto rec = recording(ctx);
  if (!rec) return input_error(rec.error().text());
  Recording& r = **rec;
  const std::vector<int> sizes = ctx.quick ? std::vector<int>{40, 60} : std::vector<int>{25, 30, 35, 40, 45, 50, 55, 60};
  JsonValue carve_ms = JsonValue::new_object(), carve_p99 = JsonValue::new_object(),
            tracking_ms = JsonValue::new_object(), voxels = JsonValue::new_object(),
            init_ms = JsonValue::new_object(), memory = JsonValue::new_object(),
            surface_ms = JsonValue::new_object();
  std::vector<double> med_blocks, med_tracking;
  std::vector<std::vector<ConstMaskView>> views(r.truth.size());
  for (std::size_t f = 0; f < r.truth.size(); ++f)
    for (auto& m : r.truth[f]) views[f].push_back(const_view(m.view()));
  const std::uint32_t enabled = (1u << r.cams) - 1u;
  std::uint64_t allocs_total = 0;
  long alloc_frames = 0;
  for (int mm : sizes) {
    CarveConfig cc;
    cc.voxel_size_m = mm / 1000.0;
    Carver carver;
    bench::Stopwatch init_sw;
    if (auto st = carver.init(r.rig, cc); !st) return input_error(st.error().text());
    const double init = init_sw.elapsed_ms();
    VoxelSet out;
    if (auto st = out.init(carver.recommended_capacity()); !st) return input_error(st.error().text());
    // Sub-voxel surface points (CarveConfig::surface_steps), timed frame by
    // frame beside the plain carve at the sizes the eval and the box use.
    const bool with_surface = mm == 35 || mm == 40;
    Carver surface_carver;
    VoxelSet surface_out;
    if (with_surface) {
      CarveConfig sc = cc;
      sc.surface_steps = g_surface_steps;
      if (auto st = surface_carver.init(r.rig, sc); !st) return input_error(st.error().text());
      if (auto st = surface_out.init(surface_carver.recommended_capacity()); !st) return input_error(st.error().text());
    }
    std::vector<double> ms_b, ms_t, ms_s;
    ms_b.reserve(ctx.frames);
    ms_t.reserve(ctx.frames);
    ms_s.reserve(ctx.frames);
    double nvox = 0, nedges = 0;
    alloc::Scope scope;
    for (int f = 0; f < ctx.frames; ++f) {
      const auto& v = views[f % views.size()];
      bench::Stopwatch sw;
      if (auto st = carver.carve_with(CarveAlgorithm::kBlocks, v, enabled, out); !st) return input_error(st.error().text());
      ms_b.push_back(sw.elapsed_ms());
      nvox += static_cast<double>(out.size());
      if (with_surface) {
        CarveStats cs;
        bench::Stopwatch ssw;
        if (auto st = surface_carver.carve_with(CarveAlgorithm::kBlocks, v, enabled, surface_out, &cs); !st)
          return input_error(st.error().text());
        ms_s.push_back(ssw.elapsed_ms());
        nedges += static_cast<double>(cs.surface_edges);
      }
    }
    const int tframes = std::max(1, ctx.frames / 4);
    for (int f = 0; f < tframes; ++f) {
      const auto& v = views[f % views.size()];
      bench::Stopwatch sw;
      if (auto st = carver.carve_with(CarveAlgorithm::kBoundaryTracking, v, enabled, out); !st)
        return input_error(st.error().text());
      ms_t.push_back(sw.elapsed_ms());
    }
    allocs_total += scope.count();
    alloc_frames += ctx.frames + tframes;
    const auto sb = bench::summarize(ms_b), st = bench::summarize(ms_t);
    ctx.print("carve " + std::to_string(mm) + " mm, blocks", sb);
    ctx.print("carve " + std::to_string(mm) + " mm, boundary tracking", st);
    const std::string key = std::to_string(mm);
    if (with_surface) {
      const auto ss = bench::summarize(ms_s);
      ctx.print("carve " + std::to_string(mm) + " mm, blocks + surface points (" + std::to_string(g_surface_steps) +
                    " steps)",
                ss);
      std::printf("    %.0f mixed edges bisected per frame; surface points / plain carve %.2f (medians, same frames)\n",
                  nedges / ctx.frames, ss.median_ms / std::max(1e-9, sb.median_ms));
      surface_ms.set(key, ss.median_ms);
    }
    carve_ms.set(key, sb.median_ms);
    carve_p99.set(key, sb.p99_ms);
    tracking_ms.set(key, st.median_ms);
    voxels.set(key, nvox / ctx.frames);
    init_ms.set(key, init);
    memory.set(key, static_cast<double>(carver.memory_bytes()) / (1024.0 * 1024.0));
    med_blocks.push_back(sb.median_ms);
    med_tracking.push_back(st.median_ms);
    std::printf("    %.0f boundary voxels per frame, tables %.1f MiB, init %.0f ms\n", nvox / ctx.frames,
                static_cast<double>(carver.memory_bytes()) / (1024.0 * 1024.0), init);
  }
  ctx.json.set("carve_ms", std::move(carve_ms));
  ctx.json.set("carve_p99_ms", std::move(carve_p99));
  ctx.json.set("carve_tracking_ms", std::move(tracking_ms));
  ctx.json.set("carve_surface_ms", std::move(surface_ms));
  ctx.json.set("carve_surface_steps", static_cast<double>(g_surface_steps));
  ctx.json.set("carve_boundary_voxels", std::move(voxels));
  ctx.json.set("carve_init_ms", std::move(init_ms));
  ctx.json.set("carve_memory_mib", std::move(memory));
  ctx.json.set("carve_allocations", static_cast<double>(allocs_total));
  record_allocs(allocs_total, alloc_frames);
  std::printf("  allocations in the carving loops: %llu over %ld frames\n", static_cast<unsigned long long>(allocs_total),
              alloc_frames);
  if (!g_plot_path.empty() && sizes.size() > 1) {
    if (auto st = plot_carve(g_plot_path, sizes, med_blocks, med_tracking); !st) return input_error(st.error().text());
    std::printf("  plot: %s\n", g_plot_path.c_str());
  }
  return 0;
}

HULLCAP_BENCH_STAGE("silhouettes", "background model, 5 cameras 640x480 (paper 3.2)", 10, bench_silhouettes);
HULLCAP_BENCH_STAGE("carve", "volume intersection, 25..60 mm voxels (paper 3.3)", 20, bench_carve);

int run_bench(Args& args) {
  if (args.help_requested()) {
    std::printf(
        "usage: hullcap bench [--json OUT] [--frames N] [--stage NAME[,NAME]] [--quick] [--plot OUT.png]\n"
        "                    [--surface-steps N]  (carve: bisections per edge of the surface-point timing, 4)\n"
        "Per-stage time per frame (median, p99 over N frames, default 200) on one core\n"
        "for the paper rig (5 cameras, 640 x 480). --plot draws carve time vs voxel size.\n"
        "stages:\n");
    for (const auto& s : bench::stages()) std::printf("  %-14s %s\n", s.name, s.summary);
    return 0;
  }
  const auto json_out = args.value("json");
  const auto plot_out = args.value("plot");
  const auto only = args.value("stage");
  const bool quick = args.flag("quick");
  g_surface_steps = static_cast<int>(args.integer("surface-steps", 1, 12).value_or(4));
  const int frames = static_cast<int>(args.integer("frames", 1, 100000).value_or(quick ? 10 : 200));
  if (!args.finish()) return usage_error(args, args.error());
  std::vector<std::string> wanted;
  if (only) {
    std::string s = *only;
    std::size_t p = 0;
    while (p <= s.size()) {
      const auto q = s.find(',', p);
      wanted.push_back(s.substr(p, q == std::string::npos ? std::string::npos : q - p));
      if (q == std::string::npos) break;
      p = q + 1;
    }
    for (const auto& w : wanted) {
      bool known = false;
      for (const auto& st : bench::stages()) known = known || w == st.name;
      if (!known) return usage_error(args, "--stage: no stage '" + w + "' (hullcap bench --help lists them)");
    }
  }
  // One core: the figures are per core, and the other core keeps the system responsive.
  cpu_set_t set;
  CPU_ZERO(&set);
  CPU_SET(0, &set);
  const bool pinned = sched_setaffinity(0, sizeof set, &set) == 0;

  bench::Context ctx;
  ctx.frames = frames;
  ctx.quick = quick;
  ctx.source_dir = source_dir();
  ctx.shared_dir = shared_dir();
  g_ctx = &ctx;
  g_plot_path = plot_out.value_or("");
  char date[64];
  const std::time_t now = std::time(nullptr);
  std::strftime(date, sizeof date, "%Y-%m-%d %H:%M UTC", std::gmtime(&now));
  ctx.json.set("date", std::string(date));
  ctx.json.set("machine", cpu_model());
  ctx.json.set("pinned_to_one_cpu", pinned);
  ctx.json.set("frames", frames);
  ctx.json.set("allocation_hooks", alloc::hooks_installed());
  std::printf("hullcap bench: %s, %s, %d frames per loop%s\n", date, cpu_model().c_str(), frames,
              pinned ? ", pinned to CPU 0" : "");
  int rc = 0;
  for (const auto& st : bench::stages()) {
    if (!wanted.empty() && std::find(wanted.begin(), wanted.end(), st.name) == wanted.end()) continue;
    std::printf("[%s] %s\n", st.name, st.summary);
    const int r = st.run(ctx);
    if (r != 0) {
      rc = r;
      break;
    }
  }
  if (json_out && rc == 0) {
    if (auto s = hal::write_file_atomic(*json_out, format_json(ctx.json) + "\n"); !s) return input_error(s.error().text());
    std::printf("json: %s\n", json_out->c_str());
  }
  g_ctx = nullptr;
  return rc;
}

}  // namespace

HULLCAP_COMMAND("bench", "per-stage time per frame (median, p99) and allocations, one core", run_bench);

}  // namespace hullcap::tools
