// The `hullcap bench` stage registry and timing statistics (bench.hpp).
#include "bench.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace hullcap::tools::bench {

namespace {
std::vector<Stage>& registry() {
  static std::vector<Stage> list;
  return list;
}
}  // namespace

const std::vector<Stage>& stages() { return registry(); }

StageRegistrar::StageRegistrar(const char* name, const char* summary, int order, StageFn run) {
  auto& list = registry();
  list.push_back({name, summary, order, run});
  std::stable_sort(list.begin(), list.end(), [](const Stage& a, const Stage& b) { return a.order < b.order; });
}

Summary summarize(std::vector<double> samples_ms) {
  Summary s;
  s.samples = static_cast<int>(samples_ms.size());
  if (samples_ms.empty()) return s;
  std::sort(samples_ms.begin(), samples_ms.end());
  const std::size_t n = samples_ms.size();
  s.median_ms = n % 2 ? samples_ms[n / 2] : 0.5 * (samples_ms[n / 2 - 1] + samples_ms[n / 2]);
  // p99: nearest rank.
  std::size_t rank = static_cast<std::size_t>(std::ceil(0.99 * static_cast<double>(n)));
  s.p99_ms = samples_ms[std::min(n - 1, rank == 0 ? 0 : rank - 1)];
  double sum = 0;
  for (double v : samples_ms) sum += v;
  s.mean_ms = sum / static_cast<double>(n);
  s.min_ms = samples_ms.front();
  s.max_ms = samples_ms.back();
  return s;
}

JsonValue Summary::to_json() const {
  JsonValue o = JsonValue::new_object();
  o.set("median", median_ms);
  o.set("p99", p99_ms);
  o.set("mean", mean_ms);
  o.set("min", min_ms);
  o.set("max", max_ms);
  o.set("samples", samples);
  return o;
}

void Context::print(const std::string& label, const Summary& s) const {
  std::printf("  %-34s median %8.3f ms   p99 %8.3f ms   (%d frames)\n", label.c_str(), s.median_ms, s.p99_ms,
              s.samples);
  std::fflush(stdout);
}

}  // namespace hullcap::tools::bench
