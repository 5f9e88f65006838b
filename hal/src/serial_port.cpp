#include "hullcap/hal/serial_port.hpp"

#include <fcntl.h>
#include <poll.h>
#include <stdlib.h>
#include <termios.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <utility>

namespace hullcap::hal {
namespace {

bool baud_constant(int baud, speed_t* out) {
  struct Entry {
    int baud;
    speed_t constant;
  };
  static const Entry kRates[] = {
      {9600, B9600},       {19200, B19200},     {38400, B38400},     {57600, B57600},     {115200, B115200},
      {230400, B230400},   {460800, B460800},   {500000, B500000},   {576000, B576000},   {921600, B921600},
      {1000000, B1000000}, {1152000, B1152000}, {1500000, B1500000}, {2000000, B2000000}, {2500000, B2500000},
      {3000000, B3000000}, {3500000, B3500000}, {4000000, B4000000},
  };
  for (const Entry& e : kRates) {
    if (e.baud == baud) {
      if (out) *out = e.constant;
      return true;
    }
  }
  return false;
}

Error errno_error(const std::string& source, const char* what, int err) {
  return make_error(source, "", std::string(what) + ": " + std::strerror(err));
}

class FdSerialPort final : public SerialPort {
 public:
  FdSerialPort(std::string name, int read_fd, int write_fd, bool owns, int extra_fd = -1)
      : name_(std::move(name)), read_fd_(read_fd), write_fd_(write_fd), owns_(owns), extra_fd_(extra_fd) {}
  ~FdSerialPort() override {
    if (restore_) ::tcsetattr(restore_fd_, TCSAFLUSH, &saved_);
    if (owns_) {
      ::close(read_fd_);
      if (write_fd_ != read_fd_) ::close(write_fd_);
    }
    if (extra_fd_ >= 0) ::close(extra_fd_);
  }

  // Raw mode (8N1, no echo, no signals, no flow control), saving the old
  // settings to restore them on exit.
  Status make_raw(int fd, int baud, bool set_speed) {
    termios t{};
    if (::tcgetattr(fd, &t) != 0) return errno_error(name_, "not a terminal", errno);
    saved_ = t;
    restore_ = true;
    restore_fd_ = fd;
    ::cfmakeraw(&t);
    t.c_cflag |= CLOCAL | CREAD;
    t.c_cflag &= ~static_cast<tcflag_t>(CRTSCTS | CSTOPB | PARENB);
    t.c_cc[VMIN] = 0;
    t.c_cc[VTIME] = 0;
    if (set_speed) {
      speed_t sp;
      if (!baud_constant(baud, &sp)) return make_error(name_, "", "unsupported baud rate " + std::to_string(baud));
      ::cfsetispeed(&t, sp);
      ::cfsetospeed(&t, sp);
    }
    if (::tcsetattr(fd, TCSANOW, &t) != 0) return errno_error(name_, "cannot set raw mode", errno);
    return {};
  }

  int read(char* buf, std::size_t size, int timeout_ms) override {
    pollfd p{read_fd_, POLLIN, 0};
    int r;
    do {
      r = ::poll(&p, 1, timeout_ms);
    } while (r < 0 && errno == EINTR);
    if (r < 0) return -errno;
    if (r == 0) return 0;
    if (p.revents & (POLLIN)) {
      ssize_t n;
      do {
        n = ::read(read_fd_, buf, size);
      } while (n < 0 && errno == EINTR);
      if (n > 0) return static_cast<int>(n);
      if (n == 0) return -EPIPE;
      if (errno == EAGAIN) return 0;
      if (errno == EIO) return -EPIPE;  // pty whose other side closed
      return -errno;
    }
    if (p.revents & (POLLHUP | POLLERR | POLLNVAL)) return -EPIPE;
    return 0;
  }

  int write(std::string_view bytes) override {
    const char* p = bytes.data();
    size_t left = bytes.size();
    while (left > 0) {
      const ssize_t n = ::write(write_fd_, p, left);
      if (n < 0) {
        if (errno == EINTR) continue;
        if (errno == EAGAIN) {
          pollfd pf{write_fd_, POLLOUT, 0};
          if (::poll(&pf, 1, 1000) <= 0) return -EAGAIN;
          continue;
        }
        return -errno;
      }
      p += n;
      left -= static_cast<size_t>(n);
    }
    return 0;
  }

  std::string name() const override { return name_; }
  int fd() const override { return read_fd_; }

 private:
  std::string name_;
  int read_fd_, write_fd_;
  bool owns_;
  int extra_fd_;
  termios saved_{};
  bool restore_ = false;
  int restore_fd_ = -1;
};

}  // namespace

bool valid_baud(int baud) { return baud_constant(baud, nullptr); }

Result<std::unique_ptr<SerialPort>> open_serial(const std::string& device, int baud) {
  if (!valid_baud(baud)) return make_error(device, "", "unsupported baud rate " + std::to_string(baud));
  if (device == "-") {
    auto port = std::make_unique<FdSerialPort>("stdio", STDIN_FILENO, STDOUT_FILENO, false);
    if (::isatty(STDIN_FILENO)) {
      if (Status st = port->make_raw(STDIN_FILENO, baud, false); !st) return st.error();
    }
    return std::unique_ptr<SerialPort>(std::move(port));
  }
  const int fd = ::open(device.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) return errno_error(device, "cannot open", errno);
  auto port = std::make_unique<FdSerialPort>(device, fd, fd, true);
  if (!::isatty(fd)) return make_error(device, "", "not a terminal device");
  if (Status st = port->make_raw(fd, baud, true); !st) return st.error();
  return std::unique_ptr<SerialPort>(std::move(port));
}

Result<std::unique_ptr<SerialPort>> open_pty(std::string* slave) {
  const int master = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (master < 0) return errno_error("pty", "cannot open a pseudo-terminal", errno);
  if (::grantpt(master) != 0 || ::unlockpt(master) != 0) {
    const int e = errno;
    ::close(master);
    return errno_error("pty", "cannot unlock the pseudo-terminal", e);
  }
  const char* name = ::ptsname(master);
  if (!name) {
    const int e = errno;
    ::close(master);
    return errno_error("pty", "no slave name", e);
  }
  std::string slave_name = name;
  // Keep the slave open ourselves, in raw mode, so that reads on the master
  // do not fail with EIO while no terminal program is attached.
  const int s = ::open(slave_name.c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (s < 0) {
    const int e = errno;
    ::close(master);
    return errno_error(slave_name, "cannot open the pty slave", e);
  }
  termios t{};
  if (::tcgetattr(s, &t) == 0) {
    ::cfmakeraw(&t);
    ::tcsetattr(s, TCSANOW, &t);
  }
  ::fcntl(master, F_SETFL, ::fcntl(master, F_GETFL) | O_NONBLOCK);
  if (slave) *slave = slave_name;
  return std::unique_ptr<SerialPort>(std::make_unique<FdSerialPort>("pty:" + slave_name, master, master, true, s));
}

}  // namespace hullcap::hal
