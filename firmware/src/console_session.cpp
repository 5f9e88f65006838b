#include "console_session.hpp"

#include <cerrno>
#include <string>

namespace hullcap::fw {

int ConsoleSession::start() { return port_.write(console_.banner()); }

int ConsoleSession::poll(int timeout_ms) {
  char buf[256];
  const int n = port_.read(buf, sizeof buf, timeout_ms);
  if (n <= 0) return n;
  std::string out;
  console_.feed(std::string_view(buf, static_cast<size_t>(n)), out);
  if (!out.empty()) {
    if (int r = port_.write(out); r < 0) return r;
  }
  return 1;
}

int ConsoleSession::notify(std::string_view message) {
  std::string out;
  console_.notify(message, out);
  return port_.write(out);
}

}  // namespace hullcap::fw
