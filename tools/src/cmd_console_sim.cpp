// `hullcap console-sim`: the box's real serial console (firmware/src/console*)
// and configuration store on a terminal, without the pipeline: a harness to
// try the console and to test it through a pseudo-terminal. The host side
// is a small stand-in that reports its state honestly as "console harness";
// hullcapd wires the same Console to the running box.
#include <cerrno>
#include <cstdio>
#include <memory>
#include <string>

#include "command.hpp"
#include "config_store.hpp"
#include "console.hpp"
#include "console_session.hpp"
#include "hullcap/hal/serial_port.hpp"

namespace hullcap::tools {
namespace {

class HarnessHost final : public fw::ConsoleHost {
 public:
  explicit HarnessHost(const fw::Settings& running) : running_(running) {}
  std::string status_text() override {
    std::string s = "state: console harness (no pipeline running)\n";
    s += std::string("background: ") + (learned_ ? "learned" : "not learned") + "\n";
    s += std::string("recording: ") + (recording_ ? "on (" + running_.get_string("record.path") + ")" : "off") + "\n";
    s += "applied settings: " + std::to_string(applied_) + "\n";
    return s;
  }
  std::string version_text() override { return "hullcap console-sim 0.1.0 (host harness)\n"; }
  std::string calibration_text() override {
    return "calibration file: " + running_.get_string("calibration.path") + " (not loaded by the harness)\n";
  }
  std::string can_text() override { return "bus: none (harness)\n"; }
  Status learn_background() override {
    learned_ = true;
    return {};
  }
  Status record_start() override {
    if (recording_) return make_error("record", "", "already recording");
    recording_ = true;
    return {};
  }
  Status record_stop() override {
    if (!recording_) return make_error("record", "", "not recording");
    recording_ = false;
    return {};
  }
  Status restart() override {
    restart_requested = true;
    return {};
  }
  Status apply_setting(std::string_view, const fw::Settings&) override {
    ++applied_;
    return {};
  }
  bool restart_requested = false;

 private:
  const fw::Settings& running_;
  bool learned_ = false;
  bool recording_ = false;
  int applied_ = 0;
};

int run_console_sim(Args& args) {
  if (args.help_requested()) {
    std::printf(
        "usage: hullcap console-sim [--device -|pty|/dev/ttyX] [--baud N] [--config-dir DIR]\n"
        "Runs the box's serial console and configuration store (two slots in DIR,\n"
        "default ./hullcap-config) on stdin/stdout ('-', default), a new pseudo-terminal\n"
        "('pty': its path is printed; attach with picocom/screen) or a tty. 'restart'\n"
        "reloads the configuration from the store as a reboot would. Ends at end of input.\n");
    return 0;
  }
  const std::string device = args.value_or("device", "-");
  const long baud = args.integer("baud", 9600, 4000000).value_or(115200);
  const std::string dir = args.value_or("config-dir", "hullcap-config");
  if (!args.finish()) return usage_error(args, args.error());

  Result<std::unique_ptr<hal::SerialPort>> port = make_error("console", "", "no device");
  if (device == "pty") {
    std::string slave;
    port = hal::open_pty(&slave);
    if (port) std::fprintf(stderr, "console-sim: console on %s\n", slave.c_str());
  } else {
    port = hal::open_serial(device, static_cast<int>(baud));
  }
  if (!port) return input_error(port.error().text());

  for (;;) {  // one iteration per "boot"
    fw::ConfigStore store(dir);
    fw::Settings running;
    const fw::LoadReport report = store.load(running);
    HarnessHost host(running);
    fw::Console console(host, running, &store);
    console.set_load_report(report.summary());
    fw::ConsoleSession session(**port, console);
    if (session.start() < 0) return 1;
    for (;;) {
      const int r = session.poll(200);
      if (r == -EPIPE) return 0;
      if (r < 0) {
        std::fprintf(stderr, "console-sim: %s: read failed (%d)\n", (*port)->name().c_str(), r);
        return 1;
      }
      if (host.restart_requested) break;
    }
    (*port)->write("\r\n--- restart ---\r\n");
  }
}

}  // namespace

HULLCAP_COMMAND("console-sim", "the box's serial console and config store on a terminal (harness)", run_console_sim);

}  // namespace hullcap::tools
