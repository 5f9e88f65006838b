#include "hullcap/hal/watchdog.hpp"

#include <fcntl.h>
#include <linux/watchdog.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#if defined(HULLCAP_HAVE_LIBSYSTEMD)
#include <systemd/sd-daemon.h>
#endif

namespace hullcap::hal {

Watchdog::~Watchdog() { close(); }

Status Watchdog::init(const WatchdogConfig& config) {
#if defined(HULLCAP_HAVE_LIBSYSTEMD)
  under_systemd_ = std::getenv("NOTIFY_SOCKET") != nullptr;
  std::uint64_t usec = 0;
  if (sd_watchdog_enabled(0, &usec) > 0) systemd_interval_ns_ = std::int64_t(usec) * 1000;
#endif
  if (config.hardware_device.empty()) return {};
  hw_fd_ = ::open(config.hardware_device.c_str(), O_WRONLY | O_CLOEXEC);
  if (hw_fd_ < 0)
    return make_error(config.hardware_device, "", std::string("cannot open watchdog: ") + std::strerror(errno));
  int timeout = config.hardware_timeout_s;
  if (::ioctl(hw_fd_, WDIOC_SETTIMEOUT, &timeout) != 0) timeout = config.hardware_timeout_s;  // keep the driver's
  hw_interval_ns_ = std::int64_t(timeout > 0 ? timeout : 10) * 1'000'000'000;
  return {};
}

void Watchdog::notify_ready() {
#if defined(HULLCAP_HAVE_LIBSYSTEMD)
  if (under_systemd_) sd_notify(0, "READY=1");
#endif
}

void Watchdog::notify_status(const char* text) {
#if defined(HULLCAP_HAVE_LIBSYSTEMD)
  if (!under_systemd_) return;
  char line[256];
  std::snprintf(line, sizeof line, "STATUS=%s", text);
  sd_notify(0, line);
#else
  (void)text;
#endif
}

void Watchdog::notify_stopping() {
#if defined(HULLCAP_HAVE_LIBSYSTEMD)
  if (under_systemd_) sd_notify(0, "STOPPING=1");
#endif
}

void Watchdog::kick(std::int64_t now_ns) {
#if defined(HULLCAP_HAVE_LIBSYSTEMD)
  if (systemd_interval_ns_ > 0 && now_ns - last_systemd_kick_ns_ >= systemd_interval_ns_ / 2) {
    sd_notify(0, "WATCHDOG=1");
    last_systemd_kick_ns_ = now_ns;
    ++kicks_;
  }
#endif
  if (hw_fd_ >= 0 && now_ns - last_hw_kick_ns_ >= hw_interval_ns_ / 2) {
    int dummy = 0;
    if (::ioctl(hw_fd_, WDIOC_KEEPALIVE, &dummy) != 0) {
      ssize_t w = ::write(hw_fd_, "k", 1);
      (void)w;
    }
    last_hw_kick_ns_ = now_ns;
    ++kicks_;
  }
}

void Watchdog::close() {
  if (hw_fd_ >= 0) {
    // The magic close: the driver disarms instead of resetting the board.
    ssize_t w = ::write(hw_fd_, "V", 1);
    (void)w;
    ::close(hw_fd_);
    hw_fd_ = -1;
  }
}

}  // namespace hullcap::hal
