#pragma once
// Monotonic time for the box (CLOCK_MONOTONIC, the clock V4L2 stamps frames
// with), in nanoseconds, plus sleeping until an absolute time (no drift when
// pacing a virtual camera or a loop).
//
//   std::int64_t t = hal::monotonic_ns();
//   hal::sleep_until_ns(t + 40'000'000);   // 40 ms later, absolute
//   double cpu = hal::process_cpu_seconds();  // CPU used by this process

#include <cstdint>

namespace hullcap::hal {

std::int64_t monotonic_ns();
// CLOCK_REALTIME in ns (candump log timestamps).
std::int64_t realtime_ns();
// Sleeps until the monotonic time `deadline_ns`; returns early on a signal
// (the caller re-checks its stop flag).
void sleep_until_ns(std::int64_t deadline_ns);
void sleep_for_ns(std::int64_t duration_ns);
// CPU time of the whole process (all threads) and of the calling thread.
double process_cpu_seconds();
double thread_cpu_seconds();

}  // namespace hullcap::hal
