// hullcapd: the program of the box. Cameras in, joint angles out on CAN,
// configured over a serial console. `hullcapd --help` lists every option;
// docs/firmware.md explains states, options and what is tested where.
#include <dirent.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "box_config.hpp"
#include "box_console.hpp"
#include "config_store.hpp"
#include "console.hpp"
#include "console_session.hpp"
#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/can_bus.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/serial_port.hpp"
#include "hullcap/hal/watchdog.hpp"
#include "hullcap/sim/virtual_camera.hpp"
#include "log.hpp"
#include "pipeline.hpp"

using namespace hullcap;

namespace {

volatile sig_atomic_t g_stop = 0;
void on_signal(int) { g_stop = 1; }

const char* kHelp =
    "usage: hullcapd [OPTIONS]\n"
    "\n"
    "The motion-capture box: cameras -> silhouettes -> voxels -> body model -> joint angles on CAN.\n"
    "Runs until SIGTERM / Ctrl-C, or --seconds N.\n"
    "\n"
    "Board and devices:\n"
    "  --sim                 the simulated board: virtual studio cameras rendering --sequence from the\n"
    "                        default rig (rendered once at start-up, replayed from memory), no hardware\n"
    "  --sequence NAME       sim: benchmark sequence to perform in a loop (default linear_walk)\n"
    "  --sim-frames N        sim: use only the first N frames of the sequence (default: all)\n"
    "  --sim-speed X         sim: run the virtual cameras X times faster than real time (default 1)\n"
    "  --sim-fault SPEC      sim: unplug a camera for a while: CAM:FROM_S:TO_S (e.g. 2:6:9); repeatable\n"
    "                        by commas (2:6:9,0:12:13)\n"
    "  --sim-fault-from WHEN what the --sim-fault times count from: start (default: hullcapd running)\n"
    "                        or tracking (the first time the box tracks: independent of how long\n"
    "                        start-up and background learning took)\n"
    "  --cameras LIST        camera specs, comma separated, in rig order: v4l2:/dev/video0,/dev/video1,...\n"
    "                        | libcamera:0,... | replay:DIR?camera=0&rate=fast,... | virtual:0,...\n"
    "                        (default: from the settings camera.backend / camera.devices)\n"
    "  --calibration FILE    rig file (camera calibration); default: the sim's rig, else the setting\n"
    "                        calibration.path\n"
    "  --can-iface IFACE     send on this SocketCAN interface (e.g. can0, vcan0)\n"
    "  --can-log FILE        write the CAN traffic as a candump -l log (with --can-iface: both)\n"
    "  --console DEVICE      serial console on this tty; '-' = stdin/stdout (turns the summary off)\n"
    "  --baud N              console baud rate (default: setting console.baud)\n"
    "\n"
    "Configuration:\n"
    "  --config FILE         settings file ('key = value' lines, the console's keys plus rt.priority,\n"
    "                        rt.processing_cpu, rt.capture_cpu, watchdog.device, watchdog.timeout_s,\n"
    "                        pipeline.ring_depth, pipeline.learn_frames, pipeline.group_max_wait_ms,\n"
    "                        fit.silhouettes = 0|1); a bad line is an error\n"
    "                        fit.init_iterations_per_frame = N (0..10000, default 90; also a console\n"
    "                        setting, after a restart): the person search after a loss (or at the\n"
    "                        first set) runs at most N iterations per frame set and goes on over the\n"
    "                        next sets (CAN state initializing, no pose); 0 = the whole search on one set\n"
    "  --state-dir DIR       configuration store (two slots, console `save`); loaded at boot before\n"
    "                        --config and the options below\n"
    "  --set KEY=VALUE       one setting (repeatable, comma-free values), after --config\n"
    "  --voxel-mm N          voxel size (setting voxel_mm, 25..60; default 40)\n"
    "  --mode obe|full       fitting mode (setting mode; default obe)\n"
    "  --learn-frames N      empty frame sets learned at boot (sim default 30, else background.frames);\n"
    "                        the sim renders that many empty frames (a real box learns 200; the\n"
    "                        thresholds are scaled to a 200-frame learning whatever N is)\n"
    "  --record-dir DIR      where console `record start` writes (setting record.path); nothing is\n"
    "                        recorded unless that command is given\n"
    "\n"
    "Running:\n"
    "  --seconds N           run N seconds, then shut down cleanly (0 or absent: until SIGTERM / Ctrl-C)\n"
    "  --offline             process recordings (replay cameras, best with rate=fast): no frame set is\n"
    "                        dropped (the replay waits for the processing), and hullcapd stops cleanly\n"
    "                        once every camera's recording has ended and its last set is processed;\n"
    "                        the person search runs on one set (fit.init_iterations_per_frame 0 unless set)\n"
    "  --quiet               no one-line-per-second summary\n"
    "  --log-level L         error|warning|info|debug (default info)\n"
    "  --rt-priority N       SCHED_FIFO priority of the processing thread (capture N+1); 0 = off\n"
    "  --cpu N               pin the processing thread to CPU N (capture thread: --capture-cpu N)\n"
    "  --watchdog DEVICE     also pet this hardware watchdog (e.g. /dev/watchdog); systemd's watchdog\n"
    "                        (WatchdogSec=, sd_notify) is used automatically under systemd\n"
    "  --bench               benchmark: report end-to-end latency (last frame of a set -> CAN write:\n"
    "                        median, p99, max), frame rate and CPU use at the end (see --json)\n"
    "  --json FILE           write the final figures as JSON (atomically)\n"
    "  --trace FILE          benchmark: one CSV line per processed frame set (arrival, queueing, each\n"
    "                        stage, CAN write; the processing thread's CPU time, run-queue wait,\n"
    "                        context switches and page faults meanwhile), written at the end\n"
    "  --help                this text\n"
    "\n"
    "Exit status: 0 clean shutdown, 1 fault (e.g. bad calibration: the box ran in its fault state),\n"
    "2 bad option or configuration.\n";

struct Fault {
  int camera;
  double from_s, to_s;
};

struct Options {
  bool sim = false;
  std::string sequence = "linear_walk";
  int sim_frames = 0;
  double sim_speed = 1.0;
  std::vector<Fault> faults;
  std::string cameras, calibration, can_iface, can_log, console, config, state_dir, record_dir, json, watchdog, trace;
  std::vector<std::string> sets;
  int baud = 0;
  double seconds = 0;
  bool quiet = false, bench = false, offline = false, faults_from_tracking = false;
  std::string log_level;
  int rt_priority = -1, cpu = -2, capture_cpu = -2;
  double voxel_mm = 0;
  std::string mode;
  int learn_frames = 0;
};

int usage(const std::string& msg) {
  std::fprintf(stderr, "hullcapd: %s (hullcapd --help lists the options)\n", msg.c_str());
  return 2;
}

bool parse_number(const std::string& s, double lo, double hi, double& out) {
  char* end = nullptr;
  errno = 0;
  double v = std::strtod(s.c_str(), &end);
  if (s.empty() || *end || errno || !std::isfinite(v) || v < lo || v > hi) return false;
  out = v;
  return true;
}

int parse_args(int argc, char** argv, Options& o) {
  std::vector<std::string> a(argv + 1, argv + argc);
  for (std::size_t i = 0; i < a.size(); ++i) {
    std::string name = a[i], value;
    bool has_value = false;
    if (auto eq = name.find('='); name.rfind("--", 0) == 0 && eq != std::string::npos) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
      has_value = true;
    }
    auto need = [&](std::string& out) -> bool {
      if (has_value) {
        out = value;
        return true;
      }
      if (i + 1 >= a.size()) return false;
      out = a[++i];
      return true;
    };
    auto number = [&](double lo, double hi, double& out) -> int {
      std::string v;
      if (!need(v)) return usage(name + " needs a value");
      if (!parse_number(v, lo, hi, out)) return usage(name + ": '" + v + "' is not a number in " + std::to_string(lo) + ".." + std::to_string(hi));
      return 0;
    };
    double d = 0;
    int rc = 0;
    if (name == "--help" || name == "-h") {
      std::fputs(kHelp, stdout);
      return -1;
    } else if (name == "--sim") o.sim = true;
    else if (name == "--quiet") o.quiet = true;
    else if (name == "--bench") o.bench = true;
    else if (name == "--offline") o.offline = true;
    else if (name == "--sim-fault-from") {
      std::string v;
      if (!need(v)) return usage("--sim-fault-from needs start or tracking");
      if (v != "start" && v != "tracking") return usage("--sim-fault-from: '" + v + "' is not start or tracking");
      o.faults_from_tracking = v == "tracking";
    }
    else if (name == "--sequence") { if (!need(o.sequence)) return usage("--sequence needs a name"); }
    else if (name == "--sim-frames") { if ((rc = number(2, 100000, d))) return rc; o.sim_frames = int(d); }
    else if (name == "--sim-speed") { if ((rc = number(0.1, 100, d))) return rc; o.sim_speed = d; }
    else if (name == "--sim-fault") {
      std::string v;
      if (!need(v)) return usage("--sim-fault needs CAM:FROM_S:TO_S");
      std::size_t pos = 0;
      while (pos <= v.size()) {
        auto comma = v.find(',', pos);
        if (comma == std::string::npos) comma = v.size();
        std::string item = v.substr(pos, comma - pos);
        Fault f{};
        char extra = 0;
        if (std::sscanf(item.c_str(), "%d:%lf:%lf%c", &f.camera, &f.from_s, &f.to_s, &extra) != 3 || f.camera < 0 ||
            f.from_s < 0 || f.to_s <= f.from_s)
          return usage("--sim-fault: '" + item + "' is not CAM:FROM_S:TO_S with FROM_S < TO_S");
        o.faults.push_back(f);
        pos = comma + 1;
      }
    }
    else if (name == "--cameras") { if (!need(o.cameras)) return usage("--cameras needs a list"); }
    else if (name == "--calibration") { if (!need(o.calibration)) return usage("--calibration needs a file"); }
    else if (name == "--can-iface") { if (!need(o.can_iface)) return usage("--can-iface needs an interface"); }
    else if (name == "--can-log") { if (!need(o.can_log)) return usage("--can-log needs a file"); }
    else if (name == "--console") { if (!need(o.console)) return usage("--console needs a device or -"); }
    else if (name == "--config") { if (!need(o.config)) return usage("--config needs a file"); }
    else if (name == "--state-dir") { if (!need(o.state_dir)) return usage("--state-dir needs a folder"); }
    else if (name == "--record-dir") { if (!need(o.record_dir)) return usage("--record-dir needs a folder"); }
    else if (name == "--json") { if (!need(o.json)) return usage("--json needs a file"); }
    else if (name == "--trace") { if (!need(o.trace)) return usage("--trace needs a file"); }
    else if (name == "--watchdog") { if (!need(o.watchdog)) return usage("--watchdog needs a device"); }
    else if (name == "--set") { std::string v; if (!need(v)) return usage("--set needs KEY=VALUE"); o.sets.push_back(v); }
    else if (name == "--log-level") { if (!need(o.log_level)) return usage("--log-level needs a level"); }
    else if (name == "--mode") { if (!need(o.mode)) return usage("--mode needs obe or full"); }
    else if (name == "--baud") { if ((rc = number(9600, 4000000, d))) return rc; o.baud = int(d); }
    else if (name == "--seconds") { if ((rc = number(0, 1e7, d))) return rc; o.seconds = d; }
    else if (name == "--voxel-mm") { if ((rc = number(25, 60, d))) return rc; o.voxel_mm = d; }
    else if (name == "--learn-frames") { if ((rc = number(1, 10000, d))) return rc; o.learn_frames = int(d); }
    else if (name == "--rt-priority") { if ((rc = number(0, 99, d))) return rc; o.rt_priority = int(d); }
    else if (name == "--cpu") { if ((rc = number(-1, 1023, d))) return rc; o.cpu = int(d); }
    else if (name == "--capture-cpu") { if ((rc = number(-1, 1023, d))) return rc; o.capture_cpu = int(d); }
    else return usage("unknown option '" + a[i] + "'");
  }
  return 0;
}

std::string default_shared_dir() {
  if (const char* s = std::getenv("HULLCAP_SHARED_DIR"); s && *s) return s;
  if (const char* s = std::getenv("HULLCAP_SOURCE_DIR"); s && *s) return std::string(s) + "/../shared";
  return std::string(HULLCAP_FIRMWARE_SOURCE_DIR) + "/../shared";
}

std::string json_escape(const std::string& s) {
  std::string o;
  for (char c : s) {
    if (c == '"' || c == '\\') o += '\\';
    if (static_cast<unsigned char>(c) < 0x20) continue;
    o += c;
  }
  return o;
}

// Are two descriptors the same terminal (character device)?
bool same_terminal(int a, int b) {
  struct stat sa {}, sb {};
  if (::fstat(a, &sa) != 0 || ::fstat(b, &sb) != 0) return false;
  return S_ISCHR(sa.st_mode) && S_ISCHR(sb.st_mode) && sa.st_rdev == sb.st_rdev;
}

// The trace as CSV: times in ms relative to the set's last frame arrival
// (the latency origin), so each column reads as "when, after the last frame".
std::string trace_csv(const std::vector<fw::SetTrace>& trace) {
  std::string out =
      "index,reference_ms,wait_for_frames_ms,close_after_last_ms,acquired_ms,silhouettes_ms,carve_ms,fit_ms,"
      "can_ms,latency_ms,previous_done_ms,wait_started_ms,woke_ms,queued,cameras,voxels,fit_iterations,reinitialized,lost,valid,cpu_ms,"
      "run_delay_ms,involuntary_switches,voluntary_switches,minor_faults,major_faults,cpu,steal_ticks,searching\n";
  char line[512];
  for (const auto& t : trace) {
    auto rel = [&](std::int64_t ns) { return ns ? double(ns - t.last_arrival_ns) * 1e-6 : 0.0; };
    auto dur = [&](std::int64_t a, std::int64_t b) { return a && b ? double(b - a) * 1e-6 : 0.0; };
    std::snprintf(line, sizeof line,
                  "%llu,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%d,%d,%d,%d,%d,%d,%d,%.3f,%.3f,%d,%d,%d,%d,%d,%d,%d\n",
                  static_cast<unsigned long long>(t.index), double(t.reference_ns) * 1e-6,
                  dur(t.first_arrival_ns, t.last_arrival_ns), rel(t.closed_ns), rel(t.acquired_ns),
                  dur(t.acquired_ns, t.silhouettes_ns), dur(t.silhouettes_ns, t.carve_ns), dur(t.carve_ns, t.fit_ns),
                  dur(t.fit_ns ? t.fit_ns : t.silhouettes_ns, t.can_ns), rel(t.can_ns), rel(t.previous_done_ns),
                  rel(t.wait_started_ns), rel(t.woke_ns),
                  t.queued, __builtin_popcount(t.present_mask), t.voxels, t.fit_iterations, t.reinitialized ? 1 : 0,
                  t.lost ? 1 : 0, t.valid ? 1 : 0, double(t.cpu_ns) * 1e-6, double(t.run_delay_ns) * 1e-6,
                  t.involuntary_switches, t.voluntary_switches, t.minor_faults, t.major_faults, t.cpu, t.steal_ticks,
                  t.searching ? 1 : 0);
    out += line;
  }
  return out;
}

// Every thread of the process: CPU time, time spent waiting on a run queue
// (runnable but not running) and context switches, from /proc (benchmark).
std::string thread_scheduling_report() {
  std::string out;
  std::vector<std::string> tids;
  if (DIR* dir = ::opendir("/proc/self/task")) {
    while (const dirent* e = ::readdir(dir))
      if (e->d_name[0] != '.') tids.emplace_back(e->d_name);
    ::closedir(dir);
  }
  std::sort(tids.begin(), tids.end());
  for (const auto& tid : tids) {
    const std::string base = "/proc/self/task/" + tid;
    auto comm = hal::read_file(base + "/comm");
    auto sched = hal::read_file(base + "/schedstat");
    auto status = hal::read_file(base + "/status");
    if (!comm.ok() || !sched.ok() || !status.ok()) continue;
    std::string name = *comm;
    while (!name.empty() && (name.back() == '\n' || name.back() == ' ')) name.pop_back();
    unsigned long long on_cpu = 0, waiting = 0, slices = 0;
    std::sscanf(sched->c_str(), "%llu %llu %llu", &on_cpu, &waiting, &slices);
    auto field = [&](const char* key) -> long {
      auto pos = status->find(key);
      return pos == std::string::npos ? -1 : std::atol(status->c_str() + pos + std::strlen(key));
    };
    char line[256];
    std::snprintf(line, sizeof line,
                  "bench: thread %-16s cpu %7.2f s, waited on a run queue %6.3f s, switches %ld voluntary, %ld "
                  "involuntary\n",
                  name.c_str(), double(on_cpu) * 1e-9, double(waiting) * 1e-9, field("voluntary_ctxt_switches:"),
                  field("nonvoluntary_ctxt_switches:"));
    out += line;
  }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  if (int rc = parse_args(argc, argv, o); rc != 0) return rc < 0 ? 0 : rc;

  struct sigaction sa {};
  sa.sa_handler = on_signal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
  signal(SIGPIPE, SIG_IGN);

  // Settings: defaults, then the store, then --config, then options.
  fw::Settings running;
  fw::BoxExtras extras;
  std::unique_ptr<fw::ConfigStore> store;
  std::string load_report;
  if (!o.state_dir.empty()) {
    if (auto st = hal::make_directories(o.state_dir); !st.ok()) return usage(st.error().text());
    store = std::make_unique<fw::ConfigStore>(o.state_dir);
    fw::LoadReport report = store->load(running);
    load_report = report.summary();
    HLOG(Config, Info, "%s", load_report.c_str());
  }
  if (!o.config.empty())
    if (auto st = fw::load_config_file(o.config, running, extras); !st.ok()) return usage(st.error().text());
  for (const auto& kv : o.sets) {
    auto eq = kv.find('=');
    if (eq == std::string::npos) return usage("--set: '" + kv + "' is not KEY=VALUE");
    if (auto st = fw::apply_config_text(kv.substr(0, eq) + " = " + kv.substr(eq + 1), "--set", running, extras); !st.ok())
      return usage(st.error().text());
  }
  auto set_or_fail = [&](const char* key, const std::string& value) -> bool {
    if (auto st = running.set(key, value); !st.ok()) {
      usage(st.error().text());
      return false;
    }
    return true;
  };
  if (o.voxel_mm > 0 && !set_or_fail("voxel_mm", std::to_string(int(std::lround(o.voxel_mm))))) return 2;
  if (!o.mode.empty() && !set_or_fail("mode", o.mode)) return 2;
  if (!o.log_level.empty() && !set_or_fail("log.level", o.log_level)) return 2;
  if (!o.record_dir.empty() && !set_or_fail("record.path", o.record_dir)) return 2;
  if (o.baud > 0 && !set_or_fail("console.baud", std::to_string(o.baud))) return 2;
  {
    std::string lv = running.get_string("log.level");
    fw::set_log_level(lv == "debug" ? fw::LogLevel::kDebug : lv == "warning" ? fw::LogLevel::kWarning
                                                         : lv == "error"   ? fw::LogLevel::kError
                                                                           : fw::LogLevel::kInfo);
  }
  if (o.rt_priority >= 0) extras.rt_priority = o.rt_priority;
  if (o.cpu >= -1) extras.processing_cpu = o.cpu;
  if (o.capture_cpu >= -1) extras.capture_cpu = o.capture_cpu;
  if (o.learn_frames > 0) extras.learn_frames = o.learn_frames;
  if (!o.watchdog.empty()) extras.watchdog_device = o.watchdog;

  fw::PipelineConfig cfg = fw::pipeline_config_from(running, extras);
  // Real-time scheduling asked for: keep every page in RAM too (no page
  // fault, no swap-in in the processing loop). A refusal is logged.
  if (cfg.rt_priority > 0) {
    if (::mlockall(MCL_CURRENT | MCL_FUTURE) != 0)
      HLOG(System, Warning, "mlockall refused: %s (pages may be faulted in during processing)", std::strerror(errno));
    else
      HLOG(System, Info, "memory locked (mlockall)");
  }

  // The board: simulated (virtual studio) or real devices.
  std::shared_ptr<sim::VirtualFeed> feed;
  Rig sim_rig;
  const Rig* rig = nullptr;
  if (o.sim) {
    sim::VirtualFeedOptions vo;
    vo.sequence = o.sequence;
    vo.shared_dir = default_shared_dir();
    vo.rig_path = o.calibration;
    vo.max_motion_frames = o.sim_frames;
    vo.speed = o.sim_speed;
    // The empty room the background is learned from: as many distinct
    // frames as are learned (30 by default; a real box learns
    // background.frames = 200; the box scales the thresholds of a shorter
    // learning to 200 frames: docs/firmware.md, "Fifth session").
    // Plus a margin: sets dropped while the box learns (start-up load) make
    // it learn from later frames, and a walk frame learned as background
    // hides the performer wherever the walk passes that pose again (seen
    // with 200 frames: an empty volume once per pass).
    const int learn = std::max(30, extras.learn_frames);
    vo.empty_frames = learn + std::max(10, learn / 8);
    feed = std::make_shared<sim::VirtualFeed>();
    std::fprintf(stderr, "hullcapd: rendering the virtual studio (%s, once, into memory)...\n", o.sequence.c_str());
    if (auto st = feed->init(vo); !st.ok()) {
      std::fprintf(stderr, "hullcapd: %s\n", st.error().text().c_str());
      return 2;
    }
    std::fprintf(stderr, "hullcapd: %d cameras x %zu frames rendered in %.1f s (%.0f MB)\n", feed->camera_count(),
                 std::size_t(vo.empty_frames) + feed->motion().poses.size(), feed->render_seconds(),
                 double(feed->memory_bytes()) / 1e6);
    sim::register_virtual_camera_backend(feed);
    sim_rig = feed->rig();
    rig = &sim_rig;
    cfg.calibration_path.clear();
    cfg.fps = feed->fps();
    if (extras.learn_frames <= 0) cfg.learn_frames = 30;
    cfg.cameras.clear();
    for (int k = 0; k < feed->camera_count(); ++k) cfg.cameras.push_back("virtual:" + std::to_string(k));
  } else if (!o.calibration.empty()) {
    cfg.calibration_path = o.calibration;
  }
  hal::register_builtin_camera_backends();
  if (!o.cameras.empty()) {
    auto specs = hal::split_camera_specs(o.cameras);
    if (!specs.ok()) return usage(specs.error().text());
    cfg.cameras = *specs;
  } else if (!o.sim) {
    auto specs = fw::camera_specs_from(running);
    if (!specs.ok()) return usage(specs.error().text());
    cfg.cameras = *specs;
  }

  // CAN: SocketCAN and/or a candump log.
  // --can-iface decides; without it (and off the sim board, whose CAN goes
  // to a log) the settings can.enable and can.iface do. A box whose
  // interface does not open still boots, so that its console can fix the
  // setting; the warning names the interface and the reason.
  std::unique_ptr<hal::CanBus> bus;
  std::string can_iface = o.can_iface;
  if (can_iface.empty() && !o.sim && running.get_bool("can.enable")) can_iface = running.get_string("can.iface");
  if (!can_iface.empty()) {
    auto b = hal::open_socketcan(can_iface, {});
    if (b.ok()) {
      bus = std::move(b.value());
    } else if (!o.can_iface.empty()) {
      std::fprintf(stderr, "hullcapd: %s\n", b.error().text().c_str());
      return 2;
    } else {
      HLOG(Can, Warning, "%s (settings can.enable, can.iface): no CAN output", b.error().text().c_str());
      can_iface.clear();
    }
  }
  std::string can_log = o.can_log.empty() ? running.get_string("can.log_path") : o.can_log;
  if (!can_log.empty()) {
    auto l = hal::open_candump_log(can_log, can_iface.empty() ? "can0" : can_iface, true);
    if (!l.ok()) {
      std::fprintf(stderr, "hullcapd: %s\n", l.error().text().c_str());
      return 2;
    }
    bus = bus ? hal::open_tee(std::move(bus), std::move(l.value())) : std::move(l.value());
  }
  if (o.bench || !o.json.empty()) cfg.latency_log_capacity = 1 << 20;
  cfg.lossless = o.offline;
  // Offline there is no frame period to keep: the one-frame person search
  // (no set without a pose while a budgeted search runs), unless the
  // budget was set.
  if (o.offline && running.is_default("fit.init_iterations_per_frame")) cfg.fit_init_iterations_per_frame = 0;
  if (!o.trace.empty()) cfg.trace_capacity = std::max(1000, int((o.seconds > 0 ? o.seconds : 600) * cfg.fps * 1.2) + 100);

  hal::Watchdog watchdog;
  if (auto st = watchdog.init({extras.watchdog_device, extras.watchdog_timeout_s}); !st.ok())
    HLOG(System, Warning, "%s", st.error().text().c_str());

  // Console.
  std::unique_ptr<hal::SerialPort> port;
  if (!o.console.empty()) {
    auto p = hal::open_serial(o.console, int(running.get_int("console.baud")));
    if (!p.ok()) {
      std::fprintf(stderr, "hullcapd: %s\n", p.error().text().c_str());
      return 2;
    }
    port = std::move(p.value());
    if (o.console == "-") o.quiet = true;  // the terminal is the console
    // Log lines go to the console (CRLF, above the typed line); the stderr
    // copy stays unless stderr is the console's own terminal.
    fw::set_console_log(true, !same_terminal(2, port->fd()));
  }
  // Queued log lines -> the console, in one notify (one redraw of the typed line).
  auto drain_console_log = [](fw::ConsoleSession* session) {
    if (!session) return;
    std::string text;
    char line[fw::kConsoleLogLineBytes + 1];
    while (fw::take_console_log_line(line, sizeof line)) {
      if (!text.empty()) text += '\n';
      text += line;
    }
    if (!text.empty()) session->notify(text);
  };

  int exit_code = 0;
  bool restart = true, restarted = false;
  while (restart && !g_stop) {
    restart = false;
    if (restarted) {
      // Console `restart`: settings marked "takes effect after restart"
      // (voxel_mm, fit.init_iterations_per_frame, ...) apply now. What the
      // command line and the sim board decided stays.
      fw::PipelineConfig fresh = fw::pipeline_config_from(running, extras);
      fresh.cameras = cfg.cameras;
      if (!o.sim && o.cameras.empty()) {
        if (auto specs = fw::camera_specs_from(running); specs.ok()) fresh.cameras = *specs;
        else HLOG(Config, Warning, "%s (cameras kept)", specs.error().text().c_str());
      }
      if (o.sim || !o.calibration.empty()) fresh.calibration_path = cfg.calibration_path;
      if (o.sim) {
        fresh.fps = cfg.fps;
        fresh.learn_frames = cfg.learn_frames;
      }
      fresh.latency_log_capacity = cfg.latency_log_capacity;
      fresh.lossless = cfg.lossless;
      fresh.trace_capacity = cfg.trace_capacity;
      cfg = fresh;
    }
    restarted = true;
    if (feed && feed->clock_started()) {
      // A restart learns the background again: the sim's performer leaves.
      std::uint64_t frame = std::uint64_t(std::max<std::int64_t>(0, feed->frame_at(hal::monotonic_ns()))) + 2;
      feed->show_empty(frame, cfg.learn_frames + 10);
    }
    fw::Pipeline box;
    Status init = box.init(cfg, bus.get(), rig);
    if (!init.ok()) {
      if (!port) std::fprintf(stderr, "hullcapd: fault: %s\n", init.error().text().c_str());
      exit_code = 1;
    }
    if (auto st = box.start(); !st.ok()) {
      std::fprintf(stderr, "hullcapd: %s\n", st.error().text().c_str());
      return 1;
    }
    fw::BoxConsoleHost host(box, bus.get(), running);
    if (feed) {
      auto f = feed;
      host.on_learn_background = [f](int frames) {
        // The sim's performer leaves the room while the background is learned.
        std::int64_t now = hal::monotonic_ns();
        std::uint64_t frame = std::uint64_t(std::max<std::int64_t>(0, f->frame_at(now))) + 2;
        f->show_empty(frame, frames + 10);
      };
    }
    std::unique_ptr<fw::Console> console;
    std::unique_ptr<fw::ConsoleSession> session;
    if (port) {
      console = std::make_unique<fw::Console>(host, running, store.get());
      if (!load_report.empty()) console->set_load_report(load_report);
      session = std::make_unique<fw::ConsoleSession>(*port, *console);
      session->start();
      drain_console_log(session.get());
    }
    watchdog.notify_ready();
    const std::int64_t t0 = hal::monotonic_ns();
    std::int64_t next_summary = t0 + 1'000'000'000;
    fw::BoxState last_state = box.state();
    std::int64_t tracking_since_ns = 0;  // --sim-fault-from tracking
    while (!g_stop) {
      std::int64_t now = hal::monotonic_ns();
      double elapsed = double(now - t0) * 1e-9;
      if (o.seconds > 0 && elapsed >= o.seconds) break;
      if (o.offline && box.input_finished()) {
        HLOG(System, Info, "offline: every recording has ended and is processed; stopping");
        break;
      }
      if (tracking_since_ns == 0 && box.state() == fw::BoxState::kTracking) tracking_since_ns = now;
      const double fault_clock =
          !o.faults_from_tracking ? elapsed : tracking_since_ns ? double(now - tracking_since_ns) * 1e-9 : -1.0;
      if (feed && fault_clock >= 0)
        for (const auto& f : o.faults) {
          bool unplug = fault_clock >= f.from_s && fault_clock < f.to_s;
          if (unplug != feed->unplugged(f.camera)) {
            HLOG(System, Info, "sim: camera %d %s", f.camera, unplug ? "unplugged" : "plugged back");
            feed->set_unplugged(f.camera, unplug);
          }
        }
      if (session) {
        int rc = session->poll(50);
        if (rc == -EPIPE) {
          fw::set_console_log(false, true);
          session.reset();
          HLOG(Console, Info, "console hung up");
        }
        drain_console_log(session.get());
        fw::BoxState st = box.state();
        // State changes are log lines at info level; below that level, say them anyway.
        if (session && st != last_state && fw::log_level() > fw::LogLevel::kInfo)
          session->notify(std::string("state: ") + fw::box_state_name(st));
        last_state = st;
      } else {
        hal::sleep_for_ns(50'000'000);
      }
      watchdog.kick(hal::monotonic_ns());
      if (host.restart_requested()) {
        restart = true;
        break;
      }
      if (now >= next_summary) {
        next_summary += 1'000'000'000;
        fw::PipelineStatus s;
        box.snapshot(s);
        std::string line = fw::summary_line(s);
        watchdog.notify_status(line.c_str());
        if (!o.quiet) std::printf("%s\n", line.c_str());
        std::fflush(stdout);
      }
    }
    watchdog.notify_stopping();
    drain_console_log(session.get());
    const std::string thread_report = (o.bench || !o.trace.empty()) ? thread_scheduling_report() : std::string();
    box.stop();
    drain_console_log(session.get());
    fw::PipelineStatus s;
    box.snapshot(s);
    double wall = double(hal::monotonic_ns() - t0) * 1e-9;
    if (o.bench || !o.json.empty()) {
      std::vector<float> lat = box.latency_log();
      std::vector<float> sorted = lat;
      std::sort(sorted.begin(), sorted.end());
      auto q = [&](double p) -> double {
        if (sorted.empty()) return 0;
        std::size_t i = std::size_t(std::clamp(std::ceil(p * double(sorted.size())) - 1, 0.0, double(sorted.size() - 1)));
        return sorted[i];
      };
      double proc_cpu = box.processing_cpu_seconds(), cap_cpu = box.capture_cpu_seconds();
      double proc_cpu_pct = 100.0 * proc_cpu / wall, cap_cpu_pct = 100.0 * cap_cpu / wall;
      double total_cpu_pct = 100.0 * hal::process_cpu_seconds() / wall;
      double fps = double(s.sets_processed) / wall;
      char json[2048];
      std::snprintf(json, sizeof json,
                    "{\n  \"cameras\": %d,\n  \"voxel_mm\": %.0f,\n  \"mode\": \"%s\",\n  \"seconds\": %.2f,\n"
                    "  \"sets_processed\": %llu,\n  \"sets_dropped\": %llu,\n  \"fps\": %.2f,\n"
                    "  \"latency_ms\": {\"median\": %.3f, \"p99\": %.3f, \"max\": %.3f, \"samples\": %zu},\n"
                    "  \"cpu_percent_of_one_core\": {\"processing_thread\": %.1f, \"capture_thread\": %.1f, "
                    "\"process_total_incl_startup\": %.1f},\n  \"final_state\": \"%s\",\n  \"fault\": \"%s\"\n}\n",
                    s.camera_count, cfg.voxel_mm, cfg.fit_mode == fit::FitMode::kObe ? "obe" : "full", wall,
                    static_cast<unsigned long long>(s.sets_processed), static_cast<unsigned long long>(s.sets_dropped),
                    fps, q(0.5), q(0.99), sorted.empty() ? 0.0 : double(sorted.back()), sorted.size(), proc_cpu_pct,
                    cap_cpu_pct, total_cpu_pct, fw::box_state_name(s.state), json_escape(s.fault_reason.data()).c_str());
      if (o.bench) {
        std::printf("bench: %d cameras, %.0f mm voxels, %s, %.1f s: %llu sets (%.2f fps), %llu dropped\n",
                    s.camera_count, cfg.voxel_mm, cfg.fit_mode == fit::FitMode::kObe ? "obe" : "full", wall,
                    static_cast<unsigned long long>(s.sets_processed), fps,
                    static_cast<unsigned long long>(s.sets_dropped));
        std::printf("bench: latency last frame -> CAN write: median %.2f ms, p99 %.2f ms, max %.2f ms (%zu sets)\n",
                    q(0.5), q(0.99), sorted.empty() ? 0.0 : double(sorted.back()), sorted.size());
        std::printf("bench: CPU (%% of one core over the run): processing thread %.1f %%, capture thread %.1f %%\n",
                    proc_cpu_pct, cap_cpu_pct);
      }
      if (o.bench) std::fputs(thread_report.c_str(), stdout);
      if (!o.json.empty())
        if (auto st = hal::write_file_atomic(o.json, json); !st.ok())
          std::fprintf(stderr, "hullcapd: %s\n", st.error().text().c_str());
    }
    if (!o.trace.empty())
      if (auto st = hal::write_file_atomic(o.trace, trace_csv(box.trace())); !st.ok())
        std::fprintf(stderr, "hullcapd: %s\n", st.error().text().c_str());
    if (s.state == fw::BoxState::kFault) exit_code = 1;
  }
  return exit_code;
}
