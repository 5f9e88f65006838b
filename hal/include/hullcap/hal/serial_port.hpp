#pragma once
// The serial line the console runs on: a tty in termios raw mode (8N1, no
// flow control, configurable baud), stdin/stdout for development ("-"), or a
// new pseudo-terminal (open_pty) whose slave name people attach to with
// picocom / screen / socat. The previous termios settings are restored on
// destruction. Non-blocking reads with a timeout, writes that retry on
// EAGAIN. No exceptions: Result / negative errno.
//
//   auto port = hal::open_serial("/dev/ttyS0", 115200);   // or "-"
//   char buf[64]; int n = (*port)->read(buf, sizeof buf, 100);
//   (*port)->write("hullcap> ");

#include <cstddef>
#include <memory>
#include <string>
#include <string_view>

#include "hullcap/core/result.hpp"

namespace hullcap::hal {

class SerialPort {
 public:
  virtual ~SerialPort() = default;
  // Up to `size` bytes: > 0 read, 0 nothing within timeout_ms (-1 = wait
  // forever), -EIO / -errno on error, -EPIPE at end of input (hang-up).
  virtual int read(char* buf, std::size_t size, int timeout_ms) = 0;
  // Writes all bytes (waits for room); returns 0 or -errno.
  virtual int write(std::string_view bytes) = 0;
  virtual std::string name() const = 0;
  virtual int fd() const = 0;  // the read descriptor, for poll()
};

// device: a tty path, or "-" for stdin/stdout (raw mode only when stdin is a
// terminal). baud: 9600..4000000 (a standard rate).
Result<std::unique_ptr<SerialPort>> open_serial(const std::string& device, int baud = 115200);

// A fresh pseudo-terminal: the returned port is the master side; `slave`
// receives the slave's path (/dev/pts/N) to hand to a terminal program.
Result<std::unique_ptr<SerialPort>> open_pty(std::string* slave);

// Is `baud` a rate termios supports.
bool valid_baud(int baud);

}  // namespace hullcap::hal
