#include "log.hpp"

#include <unistd.h>

#include <atomic>
#include <cstdio>

#include "hullcap/hal/clock.hpp"

namespace hullcap::fw {
namespace {
std::atomic<LogLevel> g_level{LogLevel::kInfo};
std::atomic<int> g_fd{-1};
std::atomic<std::uint64_t> g_warnings{0};
std::int64_t g_t0 = hullcap::hal::monotonic_ns();

const char* category_name(LogCategory c) {
  switch (c) {
    case LogCategory::kPipeline: return "Pipeline";
    case LogCategory::kCamera: return "Camera";
    case LogCategory::kCan: return "Can";
    case LogCategory::kConsole: return "Console";
    case LogCategory::kConfig: return "Config";
    case LogCategory::kSystem: return "System";
  }
  return "?";
}
char level_letter(LogLevel l) {
  switch (l) {
    case LogLevel::kDebug: return 'D';
    case LogLevel::kInfo: return 'I';
    case LogLevel::kWarning: return 'W';
    case LogLevel::kError: return 'E';
  }
  return '?';
}
}  // namespace

void set_log_level(LogLevel level) { g_level = level; }
LogLevel log_level() { return g_level; }
void set_log_fd(int fd) { g_fd = fd; }
std::uint64_t log_warnings() { return g_warnings.load(); }

void log_message(LogCategory category, LogLevel level, const char* format, ...) {
  if (level >= LogLevel::kWarning) g_warnings.fetch_add(1);
  if (level < g_level.load()) return;
  char line[512];
  double t = double(hullcap::hal::monotonic_ns() - g_t0) * 1e-9;
  int n = std::snprintf(line, sizeof line, "[%11.6f] %s %c: ", t, category_name(category), level_letter(level));
  if (n < 0) return;
  va_list ap;
  va_start(ap, format);
  int m = std::vsnprintf(line + n, sizeof line - std::size_t(n) - 1, format, ap);
  va_end(ap);
  if (m < 0) m = 0;
  std::size_t len = std::size_t(n) + std::size_t(m);
  if (len > sizeof line - 2) len = sizeof line - 2;
  line[len++] = '\n';
  int fd = g_fd.load();
  ssize_t w = ::write(fd >= 0 ? fd : 2, line, len);
  (void)w;
}

}  // namespace hullcap::fw
