#pragma once
// Liveness for an unattended box: systemd's notify protocol (READY=1,
// STATUS=..., WATCHDOG=1 through libsystemd's sd_notify when the service
// runs under systemd with WatchdogSec=) and the hardware watchdog
// /dev/watchdog where the board has one (opened only when configured;
// closed with the magic 'V' on a clean shutdown so it does not fire).
//
//   hal::Watchdog wd;
//   wd.init({.hardware_device = "/dev/watchdog", .hardware_timeout_s = 10});
//   wd.notify_ready();
//   loop { ...; wd.kick(); }     // cheap; rate-limited internally
//   wd.notify_stopping(); wd.close();

#include <cstdint>
#include <string>

#include "hullcap/core/result.hpp"

namespace hullcap::hal {

struct WatchdogConfig {
  std::string hardware_device;  // "" = no hardware watchdog
  int hardware_timeout_s = 10;
};

class Watchdog {
 public:
  Watchdog() = default;
  ~Watchdog();
  Watchdog(const Watchdog&) = delete;
  Watchdog& operator=(const Watchdog&) = delete;

  // Opens the hardware watchdog when configured; reads WATCHDOG_USEC for
  // systemd. An error opening the device is returned (the box still runs).
  Status init(const WatchdogConfig& config);
  // True when systemd asked for watchdog pings (WATCHDOG_USEC set for us).
  bool systemd_watchdog_enabled() const { return systemd_interval_ns_ > 0; }
  bool under_systemd() const { return under_systemd_; }
  bool hardware_open() const { return hw_fd_ >= 0; }

  void notify_ready();
  // STATUS= line shown by `systemctl status` (no allocation for short text).
  void notify_status(const char* text);
  void notify_stopping();
  // Pets both watchdogs at most every half interval (call it every loop).
  void kick(std::int64_t now_ns);
  // Closes the hardware watchdog with the magic close.
  void close();

  std::uint64_t kicks() const { return kicks_; }

 private:
  int hw_fd_ = -1;
  bool under_systemd_ = false;
  std::int64_t systemd_interval_ns_ = 0;
  std::int64_t hw_interval_ns_ = 0;
  std::int64_t last_systemd_kick_ns_ = 0;
  std::int64_t last_hw_kick_ns_ = 0;
  std::uint64_t kicks_ = 0;
};

}  // namespace hullcap::hal
