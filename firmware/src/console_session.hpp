#pragma once
// Runs a Console on a SerialPort: reads what the user types, feeds the
// console, writes the replies. hullcapd calls poll() from its console
// thread (or its main loop with timeout 0).
//
//   auto port = hal::open_serial("-", 115200);
//   fw::ConsoleSession session(**port, console);
//   session.start();                          // writes the banner
//   while (running) session.poll(100);        // < 0: the line hung up
//   session.notify("tracking lost");          // from the same thread

#include <string_view>

#include "console.hpp"
#include "hullcap/hal/serial_port.hpp"

namespace hullcap::fw {

class ConsoleSession {
 public:
  ConsoleSession(hal::SerialPort& port, Console& console) : port_(port), console_(console) {}
  int start();                 // banner + prompt; 0 or -errno
  // Waits up to timeout_ms for input and handles it: 1 handled, 0 nothing,
  // -EPIPE the terminal went away, other -errno.
  int poll(int timeout_ms);
  int notify(std::string_view message);

 private:
  hal::SerialPort& port_;
  Console& console_;
};

}  // namespace hullcap::fw
