// Fuzzes the console: the bytes go through the line editor (escape
// sequences, history, Tab, overlong lines) and, as one line, straight into
// the interpreter. Properties: no crash / sanitizer report; every reply to
// a non-empty line ends with "OK\r\n" or an "ERR <code> ..." line; a line
// that is refused leaves the settings as they were.
#include <cstdint>
#include <cstdlib>
#include <string>
#include <string_view>

#include "console.hpp"

namespace {
struct Host : hullcap::fw::ConsoleHost {
  std::string status_text() override { return "state: fuzz\n"; }
  std::string version_text() override { return "fuzz\n"; }
  std::string calibration_text() override { return "none\n"; }
  std::string can_text() override { return "none\n"; }
  hullcap::Status learn_background() override { return {}; }
  hullcap::Status record_start() override { return {}; }
  hullcap::Status record_stop() override { return {}; }
  hullcap::Status restart() override { return {}; }
};
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  Host host;
  hullcap::fw::Settings running;
  hullcap::fw::Console console(host, running, nullptr);
  const std::string_view bytes(reinterpret_cast<const char*>(data), size);
  std::string out;
  console.feed(bytes, out);
  const hullcap::fw::Settings before = running;
  const std::string reply = console.execute(bytes);
  if (!reply.empty()) {
    const bool ok = reply.size() >= 4 && reply.compare(reply.size() - 4, 4, "OK\r\n") == 0;
    const size_t last = reply.rfind("\r\n", reply.size() - 3);
    const std::string last_line = reply.substr(last == std::string::npos ? 0 : last + 2);
    const bool err = last_line.rfind("ERR ", 0) == 0;
    if (!ok && !err) std::abort();
    if (err && !(running == before)) std::abort();
  }
  for (const std::string& c : console.completions(bytes.substr(0, 300))) (void)c;
  return 0;
}
