#pragma once
// Firmware logging through named categories (libcamera's LOG(Camera, Warning)
// in printf form): one line per message, "[   12.345678] Camera W: text",
// written with a single write(2) to stderr (or a file), from a stack
// buffer: no allocation, safe from the real-time threads.
//
//   HLOG(Pipeline, Info, "state %s -> %s", from, to);
//   fw::set_log_level(fw::LogLevel::kDebug);

#include <cstdarg>
#include <cstdint>

namespace hullcap::fw {

enum class LogLevel : std::uint8_t { kDebug, kInfo, kWarning, kError };
enum class LogCategory : std::uint8_t { kPipeline, kCamera, kCan, kConsole, kConfig, kSystem };

void set_log_level(LogLevel level);
LogLevel log_level();
// -1 = stderr (default).
void set_log_fd(int fd);
// Counts of messages at warning and above (tests, status).
std::uint64_t log_warnings();
// The serial console as a log destination. While a console session is
// attached (hullcapd --console), every log line is also queued in a fixed
// ring (kConsoleLogLines lines, lock-free, safe from any thread, nothing
// allocated; when full the line is dropped for the console and counted);
// the console's thread takes them with take_console_log_line() and prints
// them with ConsoleSession::notify(): CRLF line ends, above the line the
// technician is typing, which is then redrawn. `stderr_too` = false stops
// the stderr copy (when stderr is the console's own terminal, a bare-LF
// copy would break the typed line).
constexpr int kConsoleLogLines = 64;
constexpr int kConsoleLogLineBytes = 240;
void set_console_log(bool on, bool stderr_too);
// Copies the oldest queued line (no line end) into `out` (NUL-terminated,
// truncated to size - 1); false when none is queued.
bool take_console_log_line(char* out, std::size_t size);
std::uint64_t console_log_dropped();

void log_message(LogCategory category, LogLevel level, const char* format, ...) __attribute__((format(printf, 3, 4)));

}  // namespace hullcap::fw

#define HLOG(category, level, ...) \
  ::hullcap::fw::log_message(::hullcap::fw::LogCategory::k##category, ::hullcap::fw::LogLevel::k##level, __VA_ARGS__)
