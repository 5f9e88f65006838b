#include "hullcap/hal/clock.hpp"

#include <time.h>

#include <cerrno>

namespace hullcap::hal {
namespace {
std::int64_t to_ns(const timespec& ts) { return std::int64_t(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec; }
}  // namespace

std::int64_t monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return to_ns(ts);
}

std::int64_t realtime_ns() {
  timespec ts{};
  clock_gettime(CLOCK_REALTIME, &ts);
  return to_ns(ts);
}

void sleep_until_ns(std::int64_t deadline_ns) {
  if (deadline_ns <= 0) return;
  timespec ts{};
  ts.tv_sec = deadline_ns / 1'000'000'000;
  ts.tv_nsec = deadline_ns % 1'000'000'000;
  clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
}

void sleep_for_ns(std::int64_t duration_ns) {
  if (duration_ns <= 0) return;
  sleep_until_ns(monotonic_ns() + duration_ns);
}

double process_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(to_ns(ts)) * 1e-9;
}

double thread_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(to_ns(ts)) * 1e-9;
}

}  // namespace hullcap::hal
