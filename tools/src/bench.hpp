#pragma once
// `hullcap bench`: a small registry of benchmark stages. Each stage lives in
// its own file (cmd_bench.cpp: silhouettes + carving; bench_fit.cpp: fitting;
// bench_pipeline.cpp: the firmware pipeline) and registers itself:
//
//   static int bench_fit(hullcap::tools::bench::Context& ctx) {
//     std::vector<double> ms;
//     for (int i = 0; i < ctx.frames; ++i) {
//       hullcap::tools::bench::Stopwatch sw;
//       ... one frame ...
//       ms.push_back(sw.elapsed_ms());
//     }
//     auto s = hullcap::tools::bench::summarize(ms);
//     ctx.print("fit obe", s);                       // one line on stdout
//     ctx.json.set("fit_ms", s.to_json());           // {"median":..,"p99":..,...}
//     return 0;                                      // 1 on failure
//   }
//   HULLCAP_BENCH_STAGE("fit", "posture fitting per frame", 30, bench_fit);
//
// Order: stages run by ascending order number (silhouettes 10, carve 20,
// fit 30, pipeline 40). `hullcap bench --stage NAME[,NAME]` runs a subset;
// `--frames N` scales the loops; `--json OUT` writes ctx.json (atomically)
// with the machine and date. Times: median and p99 over frames, one core
// (the bench pins itself to one CPU when it can).
//
// Allocation counting: hullcap/core/alloc_counter.hpp (hooks installed in
// the `hullcap` binary); hullcap::alloc::Scope around a measured loop.

#include <chrono>
#include <string>
#include <vector>

#include "cli.hpp"
#include "command.hpp"
#include "hullcap/core/json.hpp"

namespace hullcap::tools::bench {

struct Summary {
  int samples = 0;
  double median_ms = 0, p99_ms = 0, mean_ms = 0, min_ms = 0, max_ms = 0;
  JsonValue to_json() const;  // {"median": , "p99": , "mean": , "min": , "max": , "samples": }
};
// Sorts a copy; empty input gives zeros.
Summary summarize(std::vector<double> samples_ms);

class Stopwatch {
 public:
  Stopwatch() : start_(std::chrono::steady_clock::now()) {}
  void restart() { start_ = std::chrono::steady_clock::now(); }
  double elapsed_ms() const {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start_).count();
  }

 private:
  std::chrono::steady_clock::time_point start_;
};

struct Context {
  int frames = 200;        // frames per measured loop (--frames)
  bool quick = false;      // --quick: small loops (tests)
  std::string source_dir;  // project tree (data/)
  std::string shared_dir;  // ../shared
  JsonValue json = JsonValue::new_object();  // stages add their keys here
  // "  <label>  median X ms  p99 Y ms  (N frames)" on stdout.
  void print(const std::string& label, const Summary& s) const;
};

using StageFn = int (*)(Context& ctx);

struct Stage {
  const char* name;
  const char* summary;
  int order;
  StageFn run;
};

const std::vector<Stage>& stages();
struct StageRegistrar {
  StageRegistrar(const char* name, const char* summary, int order, StageFn run);
};

}  // namespace hullcap::tools::bench

#define HULLCAP_BENCH_STAGE(name, summary, order, fn) \
  static ::hullcap::tools::bench::StageRegistrar HULLCAP_CONCAT(hullcap_bench_stage_, __LINE__)(name, summary, order, fn)
