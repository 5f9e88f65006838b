// `hullcap bench --stage pipeline`: the firmware pipeline on the default
// profile (5 cameras 640 x 480 at 25 fps from the virtual studio, 40 mm
// voxels, obe fitting), in real time: end-to-end latency from the arrival
// of the last frame of a set to the CAN write (median, p99, max) and the
// CPU the pipeline's threads used, as % of one core.
#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>
#include <unistd.h>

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
  // `hullcap bench` pins itself to CPU 0; the box has a capture and a
  // processing thread that each want a core, as in hullcapd: let the
  // pipeline's threads (created now, inheriting this mask) use every CPU.
  cpu_set_t pinned, all;
  CPU_ZERO(&all);
  for (int c = 0; c < CPU_SETSIZE && c < 64; ++c) CPU_SET(c, &all);
  const bool had_mask = pthread_getaffinity_np(pthread_self(), sizeof pinned, &pinned) == 0;
  (void)pthread_setaffinity_np(pthread_self(), sizeof all, &all);
  const Status started = box.start();
  if (had_mask) (void)pthread_setaffinity_np(pthread_self(), sizeof pinned, &pinned);
  if (!started.ok()) return 1;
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

// The machine's own scheduling gaps, without hullcapd: a thread pinned to
// the last CPU (SCHED_FIFO 20 when allowed, so no guest process can preempt
// it) alternates 2 ms of reading CLOCK_MONOTONIC in a loop with 2 ms of
// sleep. Any gap between two consecutive clock reads is time the thread did
// not run although the guest kernel had it running: interrupts (us) or the
// hypervisor not running the virtual CPU (ms). Also the lateness of each
// 2 ms sleep's wake-up. The guest's involuntary context switches of the
// thread are counted to tell guest preemption from the rest.
int bench_vcpu_gaps(tools::bench::Context& ctx) {
  const double seconds = ctx.quick ? 1.0 : std::max(5.0, ctx.frames / 20.0);
  const int cpus = int(sysconf(_SC_NPROCESSORS_ONLN));
  const int cpu = std::max(0, cpus - 1);
  cpu_set_t set;
  CPU_ZERO(&set);
  CPU_SET(cpu, &set);
  cpu_set_t before;
  const bool had_mask = pthread_getaffinity_np(pthread_self(), sizeof before, &before) == 0;
  (void)pthread_setaffinity_np(pthread_self(), sizeof set, &set);
  int old_policy = 0;
  sched_param old_param{};
  pthread_getschedparam(pthread_self(), &old_policy, &old_param);
  sched_param rt{};
  rt.sched_priority = 20;
  const bool fifo = pthread_setschedparam(pthread_self(), SCHED_FIFO, &rt) == 0;
  rusage r0{}, r1{};
  getrusage(RUSAGE_THREAD, &r0);
  std::vector<double> gaps_ms, wake_late_ms;
  gaps_ms.reserve(1 << 16);
  wake_late_ms.reserve(1 << 16);
  double gap_total_ms = 0;
  long gaps_over_1ms = 0, gaps_over_10ms = 0;
  const std::int64_t t_end = hal::monotonic_ns() + std::int64_t(seconds * 1e9);
  std::int64_t spun_ns = 0;
  while (hal::monotonic_ns() < t_end) {
    std::int64_t prev = hal::monotonic_ns();
    const std::int64_t spin_end = prev + 2'000'000;
    const std::int64_t spin_start = prev;
    while (prev < spin_end) {
      const std::int64_t now = hal::monotonic_ns();
      const std::int64_t gap = now - prev;
      if (gap > 100'000) {
        gaps_ms.push_back(double(gap) * 1e-6);
        gap_total_ms += double(gap) * 1e-6;
        if (gap > 1'000'000) ++gaps_over_1ms;
        if (gap > 10'000'000) ++gaps_over_10ms;
      }
      prev = now;
    }
    spun_ns += prev - spin_start;
    const std::int64_t due = hal::monotonic_ns() + 2'000'000;
    hal::sleep_until_ns(due);
    wake_late_ms.push_back(double(hal::monotonic_ns() - due) * 1e-6);
  }
  getrusage(RUSAGE_THREAD, &r1);
  pthread_setschedparam(pthread_self(), old_policy, &old_param);
  if (had_mask) (void)pthread_setaffinity_np(pthread_self(), sizeof before, &before);
  auto wake = tools::bench::summarize(wake_late_ms);
  std::sort(gaps_ms.begin(), gaps_ms.end());
  const double max_gap = gaps_ms.empty() ? 0.0 : gaps_ms.back();
  std::printf("  vcpu-gaps  CPU %d, %s, %.0f s: %.1f s spinning, %zu gaps > 0.1 ms totalling %.1f ms (%.2f %% of the "
              "spin), %ld > 1 ms, %ld > 10 ms, longest %.2f ms; guest preemptions of the thread: %ld involuntary "
              "switches\n",
              cpu, fifo ? "SCHED_FIFO 20" : "normal scheduling (SCHED_FIFO refused)", seconds, double(spun_ns) * 1e-9,
              gaps_ms.size(), gap_total_ms, 100.0 * gap_total_ms / std::max(1e-9, double(spun_ns) * 1e-6),
              gaps_over_1ms, gaps_over_10ms, max_gap, r1.ru_nivcsw - r0.ru_nivcsw);
  ctx.print("vcpu-gaps: lateness of a 2 ms sleep's wake-up", wake);
  JsonValue j = JsonValue::new_object();
  j.set("cpu", JsonValue(double(cpu)));
  j.set("sched_fifo", JsonValue(fifo));
  j.set("gaps_over_0_1ms", JsonValue(double(gaps_ms.size())));
  j.set("gaps_over_1ms", JsonValue(double(gaps_over_1ms)));
  j.set("gaps_over_10ms", JsonValue(double(gaps_over_10ms)));
  j.set("gap_total_ms", JsonValue(gap_total_ms));
  j.set("longest_gap_ms", JsonValue(max_gap));
  j.set("involuntary_switches", JsonValue(double(r1.ru_nivcsw - r0.ru_nivcsw)));
  j.set("wake_lateness_ms", wake.to_json());
  ctx.json.set("vcpu_gaps", j);
  return 0;
}

// Do the stalls hit every CPU at once? One thread per online CPU, each
// pinned and spinning on CLOCK_MONOTONIC for the whole window (normal
// scheduling: spinning SCHED_FIFO on every CPU would starve the guest),
// records its gaps > 1 ms. A stall that one CPU sees while another runs
// could be hidden by a second processing thread (hedged processing); a
// stall that every CPU shares (the hypervisor descheduling the whole VM)
// cannot. Reported: each CPU's stalled time, the time every CPU was
// stalled together, and how many gaps > 5 ms were shared by all CPUs.
struct SpinGaps {
  int cpu = 0;
  long involuntary = 0;
  std::vector<std::int64_t> begin_ns, end_ns;
};

void spin_record(SpinGaps* g, std::int64_t t_end) {
  cpu_set_t set;
  CPU_ZERO(&set);
  CPU_SET(g->cpu, &set);
  (void)pthread_setaffinity_np(pthread_self(), sizeof set, &set);
  rusage r0{}, r1{};
  getrusage(RUSAGE_THREAD, &r0);
  std::int64_t prev = hal::monotonic_ns();
  while (prev < t_end) {
    const std::int64_t now = hal::monotonic_ns();
    if (now - prev > 1'000'000 && g->begin_ns.size() < g->begin_ns.capacity()) {
      g->begin_ns.push_back(prev);
      g->end_ns.push_back(now);
    }
    prev = now;
  }
  getrusage(RUSAGE_THREAD, &r1);
  g->involuntary = r1.ru_nivcsw - r0.ru_nivcsw;
}

// The intersection of two sorted lists of disjoint intervals [b, e).
void intersect(const std::vector<std::int64_t>& b0, const std::vector<std::int64_t>& e0,
               const std::vector<std::int64_t>& b1, const std::vector<std::int64_t>& e1, std::vector<std::int64_t>& b,
               std::vector<std::int64_t>& e) {
  b.clear();
  e.clear();
  std::size_t i = 0, j = 0;
  while (i < b0.size() && j < b1.size()) {
    const std::int64_t lo = std::max(b0[i], b1[j]), hi = std::min(e0[i], e1[j]);
    if (hi > lo) {
      b.push_back(lo);
      e.push_back(hi);
    }
    if (e0[i] < e1[j]) ++i; else ++j;
  }
}

std::int64_t total_ns(const std::vector<std::int64_t>& b, const std::vector<std::int64_t>& e) {
  std::int64_t total = 0;
  for (std::size_t k = 0; k < b.size(); ++k) total += e[k] - b[k];
  return total;
}

int bench_vcpu_overlap(tools::bench::Context& ctx) {
  const double seconds = ctx.quick ? 1.0 : std::max(5.0, ctx.frames / 20.0);
  const int cpus = std::max(1, int(sysconf(_SC_NPROCESSORS_ONLN)));
  std::vector<SpinGaps> gaps(static_cast<std::size_t>(cpus));
  for (int c = 0; c < cpus; ++c) {
    gaps[std::size_t(c)].cpu = c;
    gaps[std::size_t(c)].begin_ns.reserve(1 << 16);
    gaps[std::size_t(c)].end_ns.reserve(1 << 16);
  }
  const std::int64_t t_end = hal::monotonic_ns() + std::int64_t(seconds * 1e9);
  std::vector<pthread_t> threads(static_cast<std::size_t>(cpus));
  struct Arg { SpinGaps* g; std::int64_t t_end; };
  std::vector<Arg> args(static_cast<std::size_t>(cpus));
  for (int c = 0; c < cpus; ++c) {
    args[std::size_t(c)] = {&gaps[std::size_t(c)], t_end};
    pthread_create(&threads[std::size_t(c)], nullptr, [](void* a) -> void* {
      auto* arg = static_cast<Arg*>(a);
      spin_record(arg->g, arg->t_end);
      return nullptr;
    }, &args[std::size_t(c)]);
  }
  for (auto& t : threads) pthread_join(t, nullptr);
  // The intervals every CPU was stalled in together (intersection over all).
  std::vector<std::int64_t> all_b = gaps[0].begin_ns, all_e = gaps[0].end_ns;
  std::vector<std::int64_t> b, e;
  for (int c = 1; c < cpus; ++c) {
    intersect(all_b, all_e, gaps[std::size_t(c)].begin_ns, gaps[std::size_t(c)].end_ns, b, e);
    all_b.swap(b);
    all_e.swap(e);
  }
  const std::int64_t together = total_ns(all_b, all_e);
  JsonValue j = JsonValue::new_object();
  JsonValue per = JsonValue::new_array();
  long big = 0, big_shared = 0;
  for (const auto& g : gaps) {
    std::int64_t stalled = 0, longest = 0;
    for (std::size_t k = 0; k < g.begin_ns.size(); ++k) {
      const std::int64_t len = g.end_ns[k] - g.begin_ns[k];
      stalled += len;
      longest = std::max(longest, len);
      if (len <= 5'000'000) continue;
      ++big;
      // Shared: every CPU's stall covers at least half of this gap.
      intersect(all_b, all_e, {g.begin_ns[k]}, {g.end_ns[k]}, b, e);
      const std::int64_t shared = total_ns(b, e);
      if (2 * shared >= len) ++big_shared;
    }
    std::printf("  vcpu-overlap  CPU %d: %zu gaps > 1 ms totalling %.1f ms (%.2f %% of %.0f s), longest %.1f ms, "
                "%ld involuntary switches\n",
                g.cpu, g.begin_ns.size(), double(stalled) * 1e-6, 100.0 * double(stalled) * 1e-9 / seconds, seconds,
                double(longest) * 1e-6, g.involuntary);
    JsonValue c = JsonValue::new_object();
    c.set("cpu", JsonValue(double(g.cpu)));
    c.set("gaps_over_1ms", JsonValue(double(g.begin_ns.size())));
    c.set("stalled_ms", JsonValue(double(stalled) * 1e-6));
    c.set("longest_gap_ms", JsonValue(double(longest) * 1e-6));
    c.set("involuntary_switches", JsonValue(double(g.involuntary)));
    per.push(c);
  }
  std::printf("  vcpu-overlap  every CPU stalled together: %.1f ms; gaps > 5 ms: %ld, of which %ld shared by every CPU "
              "(a second processing thread could not run through those)\n",
              double(together) * 1e-6, big, big_shared);
  j.set("cpus", per);
  j.set("seconds", JsonValue(seconds));
  j.set("all_stalled_ms", JsonValue(double(together) * 1e-6));
  j.set("gaps_over_5ms", JsonValue(double(big)));
  j.set("gaps_over_5ms_shared_by_all", JsonValue(double(big_shared)));
  ctx.json.set("vcpu_overlap", j);
  return 0;
}

}  // namespace

HULLCAP_BENCH_STAGE("vcpu-gaps", "the machine's scheduling gaps (no hullcapd): clock-read gaps and wake-up lateness", 45,
                    bench_vcpu_gaps);
HULLCAP_BENCH_STAGE("vcpu-overlap", "do the machine's stalls hit every CPU at once? (one spinning thread per CPU)", 46,
                    bench_vcpu_overlap);
HULLCAP_BENCH_STAGE("pipeline", "hullcapd pipeline in real time: latency to the CAN write, CPU", 40, bench_pipeline);
