#include "log.hpp"

#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstring>

#include "hullcap/hal/clock.hpp"

namespace hullcap::fw {
namespace {
std::atomic<LogLevel> g_level{LogLevel::kInfo};
std::atomic<int> g_fd{-1};
std::atomic<std::uint64_t> g_warnings{0};
std::int64_t g_t0 = hullcap::hal::monotonic_ns();
std::atomic<bool> g_console{false};
std::atomic<bool> g_stderr{true};
std::atomic<std::uint64_t> g_console_dropped{0};

// Bounded multi-producer / multi-consumer queue (per-cell sequence
// numbers): producers are any logging thread, the consumer the console's.
struct ConsoleCell {
  std::atomic<std::uint64_t> sequence{0};
  std::uint16_t length = 0;
  char text[kConsoleLogLineBytes];
};
struct ConsoleRing {
  ConsoleCell cells[kConsoleLogLines];
  std::atomic<std::uint64_t> head{0}, tail{0};
  ConsoleRing() {
    for (int i = 0; i < kConsoleLogLines; ++i) cells[i].sequence.store(std::uint64_t(i));
  }
  bool push(const char* text, std::size_t length) {
    std::uint64_t pos = tail.load(std::memory_order_relaxed);
    for (;;) {
      ConsoleCell& c = cells[pos % kConsoleLogLines];
      const std::uint64_t seq = c.sequence.load(std::memory_order_acquire);
      const std::int64_t diff = std::int64_t(seq) - std::int64_t(pos);
      if (diff == 0) {
        if (tail.compare_exchange_weak(pos, pos + 1, std::memory_order_relaxed)) {
          const std::size_t n = length < sizeof c.text ? length : sizeof c.text;
          std::memcpy(c.text, text, n);
          c.length = std::uint16_t(n);
          c.sequence.store(pos + 1, std::memory_order_release);
          return true;
        }
      } else if (diff < 0) {
        return false;  // full
      } else {
        pos = tail.load(std::memory_order_relaxed);
      }
    }
  }
  bool pop(char* out, std::size_t size) {
    std::uint64_t pos = head.load(std::memory_order_relaxed);
    for (;;) {
      ConsoleCell& c = cells[pos % kConsoleLogLines];
      const std::uint64_t seq = c.sequence.load(std::memory_order_acquire);
      const std::int64_t diff = std::int64_t(seq) - std::int64_t(pos + 1);
      if (diff == 0) {
        if (head.compare_exchange_weak(pos, pos + 1, std::memory_order_relaxed)) {
          std::size_t n = c.length < size - 1 ? c.length : size - 1;
          std::memcpy(out, c.text, n);
          out[n] = 0;
          c.sequence.store(pos + kConsoleLogLines, std::memory_order_release);
          return true;
        }
      } else if (diff < 0) {
        return false;  // empty
      } else {
        pos = head.load(std::memory_order_relaxed);
      }
    }
  }
};
ConsoleRing g_ring;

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

void set_console_log(bool on, bool stderr_too) {
  g_stderr = on ? stderr_too : true;
  g_console = on;
  if (!on) {
    char drain[8];
    while (g_ring.pop(drain, sizeof drain)) {
    }
  }
}
bool take_console_log_line(char* out, std::size_t size) { return size > 0 && g_ring.pop(out, size); }
std::uint64_t console_log_dropped() { return g_console_dropped.load(); }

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
  if (g_console.load() && !g_ring.push(line, len)) g_console_dropped.fetch_add(1);
  line[len++] = '\n';
  int fd = g_fd.load();
  if (fd >= 0 || g_stderr.load()) {
    ssize_t w = ::write(fd >= 0 ? fd : 2, line, len);
    (void)w;
  }
}

}  // namespace hullcap::fw
