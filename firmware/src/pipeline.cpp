#include "pipeline.hpp"

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <sys/eventfd.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "log.hpp"

namespace hullcap::fw {

namespace {

template <std::size_t N>
void copy_text(std::array<char, N>& dst, const char* src) {
  std::snprintf(dst.data(), N, "%s", src ? src : "");
}

int popcount(std::uint32_t m) { return __builtin_popcount(m); }

// The calling thread's scheduler counters (trace only): CPU clock, run-queue
// wait (schedstat's second field), context switches and page faults.
struct ThreadSample {
  std::int64_t cpu_ns = 0, run_delay_ns = 0;
  long nivcsw = 0, nvcsw = 0, minflt = 0, majflt = 0;
};
ThreadSample sample_thread(int schedstat_fd) {
  ThreadSample t;
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  t.cpu_ns = std::int64_t(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
  if (schedstat_fd >= 0) {
    char buf[96];
    ssize_t n = ::pread(schedstat_fd, buf, sizeof buf - 1, 0);
    if (n > 0) {
      buf[n] = 0;
      unsigned long long on_cpu = 0, waiting = 0;
      if (std::sscanf(buf, "%llu %llu", &on_cpu, &waiting) == 2) t.run_delay_ns = std::int64_t(waiting);
    }
  }
  rusage ru{};
  if (getrusage(RUSAGE_THREAD, &ru) == 0) {
    t.nivcsw = ru.ru_nivcsw;
    t.nvcsw = ru.ru_nvcsw;
    t.minflt = ru.ru_minflt;
    t.majflt = ru.ru_majflt;
  }
  return t;
}

// Steal ticks of CPU `cpu` from /proc/stat ("cpuN user nice system idle
// iowait irq softirq steal ..."), or -1 (trace only).
std::int64_t read_steal_ticks(int fd, int cpu) {
  if (fd < 0 || cpu < 0) return -1;
  char buf[4096];
  ssize_t n = ::pread(fd, buf, sizeof buf - 1, 0);
  if (n <= 0) return -1;
  buf[n] = 0;
  char key[16];
  std::snprintf(key, sizeof key, "\ncpu%d ", cpu);
  const char* p = std::strstr(buf, key);
  if (!p) return -1;
  unsigned long long v[8] = {};
  if (std::sscanf(p + std::strlen(key), "%llu %llu %llu %llu %llu %llu %llu %llu", &v[0], &v[1], &v[2], &v[3], &v[4],
                  &v[5], &v[6], &v[7]) != 8)
    return -1;
  return std::int64_t(v[7]);
}

LatencySummary summarize(const float* values, int count, float* scratch) {
  LatencySummary s;
  s.samples = count;
  if (count <= 0) return s;
  std::copy(values, values + count, scratch);
  std::sort(scratch, scratch + count);
  s.median_ms = scratch[count / 2];
  int p99 = int(std::ceil(0.99 * count)) - 1;
  s.p99_ms = scratch[std::clamp(p99, 0, count - 1)];
  s.max_ms = scratch[count - 1];
  return s;
}

}  // namespace

const char* performer_calibration_name(PerformerCalibration c) {
  switch (c) {
    case PerformerCalibration::kIdle: return "idle";
    case PerformerCalibration::kCollecting: return "collecting";
    case PerformerCalibration::kEstimating: return "estimating";
    case PerformerCalibration::kDone: return "done";
    case PerformerCalibration::kFailed: return "failed";
  }
  return "?";
}

const char* box_state_name(BoxState s) {
  switch (s) {
    case BoxState::kBoot: return "boot";
    case BoxState::kLoadConfiguration: return "load-configuration";
    case BoxState::kLearnBackground: return "learn-background";
    case BoxState::kTracking: return "tracking";
    case BoxState::kDegraded: return "degraded";
    case BoxState::kFault: return "fault";
    case BoxState::kStopped: return "stopped";
  }
  return "?";
}

Pipeline::Pipeline() {
  for (auto& s : camera_state_) s = hal::CameraState::kIdle;
  for (auto& e : camera_event_pending_) e = false;
}

Pipeline::~Pipeline() {
  stop();
  if (sets_ready_fd_ >= 0) ::close(sets_ready_fd_);
}

void Pipeline::signal_sets_ready() {
  if (sets_ready_fd_ < 0) return;
  const std::uint64_t one = 1;
  ssize_t n = ::write(sets_ready_fd_, &one, sizeof one);
  (void)n;  // EAGAIN only when the counter is near 2^64: already signalled
}

can::TrackingState Pipeline::tracking_state_for(BoxState s) const {
  switch (s) {
    case BoxState::kBoot:
    case BoxState::kLoadConfiguration: return can::TrackingState::kBoot;
    case BoxState::kLearnBackground: return can::TrackingState::kLearningBackground;
    case BoxState::kTracking: return tracking_lost_ ? can::TrackingState::kLost : can::TrackingState::kTracking;
    case BoxState::kDegraded: return can::TrackingState::kDegraded;
    case BoxState::kFault: return can::TrackingState::kFault;
    // A clean stop is not a fault: no "stopped" value exists in the DBC's
    // tracking states, so BOOT (the pipeline not running); the last
    // heartbeat's node state STOPPED (CANopen 0x04) tells it from a boot.
    case BoxState::kStopped: return can::TrackingState::kBoot;
  }
  return can::TrackingState::kFault;
}

void Pipeline::send_event(can::EventCode code, std::uint8_t arg, std::uint32_t detail) {
  if (!bus_) return;
  can::Event ev;
  ev.code = code;
  ev.arg = arg;
  ev.frame_counter = frame_counter_;
  ev.detail = detail;
  can::CanFrame f;
  can::encode_event(config_.can, ev, f);
  bus_->send(f);
}

void Pipeline::send_pending_events() {
  if (record_started_pending_.exchange(false)) send_event(can::EventCode::kRecordingStarted, 0, 0);
  if (record_stopped_pending_.exchange(false))
    send_event(can::EventCode::kRecordingStopped, 0, record_stopped_count_.load());
}

void Pipeline::transition(BoxState to, const char* why) {
  BoxState from = state_.exchange(to);
  if (from == to) return;
  HLOG(Pipeline, Info, "state %s -> %s (%s)", box_state_name(from), box_state_name(to), why);
  send_event(can::EventCode::kStateChange, std::uint8_t(tracking_state_for(to)), std::uint32_t(from));
  std::lock_guard<std::mutex> lock(status_mutex_);
  status_.state = to;
  status_.tracking_state = tracking_state_for(to);
}

void Pipeline::fault(const char* why) {
  copy_text(fault_reason_, why);
  {
    std::lock_guard<std::mutex> lock(status_mutex_);
    status_.fault_reason = fault_reason_;
  }
  HLOG(Pipeline, Error, "fault: %s", why);
  transition(BoxState::kFault, why);
}

fit::FitConfig box_fit_config(const PipelineConfig& config, int max_voxels) {
  fit::FitConfig fc;
  fc.mode = config.fit_mode;
  fc.obe_iterations = config.obe_iterations;
  fc.max_voxels = max_voxels;
  fc.init_iterations_per_frame = config.fit_init_iterations_per_frame;
  // A second start from the unpredicted previous pose when the fit pulled
  // the root back against the prediction (the sim's walk reverses at its
  // loop point; a person turns round): without it the box lost the person
  // once per pass of the walk (docs/firmware.md, fourth session).
  fc.retry_overshoot = 0.5;
  // Full mode fits the carver's sub-voxel surface points (Pipeline::init).
  if (fc.mode == fit::FitMode::kFull) fit::use_surface_points(fc);
  return fc;
}

double frame_step(std::int64_t previous_ns, std::int64_t now_ns, std::int64_t period_ns) {
  if (period_ns <= 0 || now_ns <= previous_ns) return 1.0;
  return std::clamp(std::round(double(now_ns - previous_ns) / double(period_ns)), 1.0, 1000.0);
}

Status Pipeline::init(const PipelineConfig& config, hal::CanBus* bus, const Rig* rig) {
  config_ = config;
  bus_ = bus;
  if (sets_ready_fd_ < 0) sets_ready_fd_ = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
  output_gate_ = can::OutputGate(config.can);
  boot_ns_ = hal::monotonic_ns();
  last_second_ns_ = last_heartbeat_ns_ = boot_ns_;
  state_ = BoxState::kBoot;
  status_ = {};
  HLOG(Pipeline, Info, "boot: %zu camera(s), %.0f mm voxels, %s fitting", config.cameras.size(), config.voxel_mm,
       config.fit_mode == fit::FitMode::kObe ? "obe" : "full");
  transition(BoxState::kLoadConfiguration, "boot done");

  auto fail = [&](Error e) -> Status {
    std::string text = e.text();
    fault(text.c_str());
    return e;
  };

  // Configuration checks first: they need no hardware.
  camera_count_ = int(config.cameras.size());
  if (camera_count_ < 1 || camera_count_ > kMaxCameras)
    return fail(make_error("configuration", "cameras", "expected 1.." + std::to_string(kMaxCameras) + " cameras"));
  if (!(config.fps > 0 && config.fps <= 240)) return fail(make_error("configuration", "fps", "expected 0 < fps <= 240"));
  if (config.learn_frames < 1) return fail(make_error("configuration", "learn_frames", "expected >= 1"));
  if (auto st = can::validate(config.can); !st.ok()) return fail(st.error());

  // Calibration.
  if (!config.calibration_path.empty()) {
    auto loaded = hal::load_rig_file(config.calibration_path);
    if (!loaded.ok()) return fail(loaded.error());
    rig_ = std::move(loaded.value());
  } else if (rig) {
    rig_ = *rig;
  } else {
    return fail(make_error("calibration", "", "no calibration (rig file) given"));
  }
  if (int(rig_.cameras.size()) != camera_count_)
    return fail(make_error(config.calibration_path.empty() ? "calibration" : config.calibration_path, "cameras",
                           "calibration has " + std::to_string(rig_.cameras.size()) + " cameras, configuration " +
                               std::to_string(camera_count_)));
  std::vector<std::pair<int, int>> sizes;
  for (int k = 0; k < camera_count_; ++k) {
    const auto& in = rig_.cameras[std::size_t(k)].intrinsics;
    if (in.width <= 0 || in.height <= 0 || in.width % 2 || in.fx <= 0 || in.fy <= 0)
      return fail(make_error("calibration", "camera " + std::to_string(k), "missing or invalid intrinsics"));
    sizes.emplace_back(in.width, in.height);
  }

  // Stages, sized once.
  CarveConfig cc;
  cc.voxel_size_m = config.voxel_mm / 1000.0;
  // Sub-voxel surface points in full mode only: there they lower the error
  // (docs/fitting.md, sixth session); carving costs about 1 ms more at 40 mm.
  cc.surface_steps = config.fit_mode == fit::FitMode::kFull ? kFullModeSurfaceSteps : 0;
  if (auto st = carver_.init(rig_, cc); !st.ok()) return fail(st.error());
  if (auto st = voxels_.init(carver_.recommended_capacity()); !st.ok()) return fail(st.error());
  const fit::FitConfig fc = box_fit_config(config, int(std::min<std::size_t>(carver_.recommended_capacity(), 65536)));
  if (config.fit_init_iterations_per_frame < 0)
    return fail(make_error("configuration", "fit.init_iterations_per_frame", "expected >= 0"));
  if (auto st = fit::check_performer_build(config.performer); !st.ok()) return fail(st.error());
  fit_config_ = fc;
  if (auto st = tracker_.init(fit::performer_shape(config.performer), fc); !st.ok()) return fail(st.error());
  {
    std::lock_guard<std::mutex> lock(status_mutex_);
    status_.performer = config.performer;
  }
  if (config.fit_silhouettes) {
    if (auto st = tracker_.set_cameras(rig_.cameras); !st.ok()) return fail(st.error());
  }
  backgrounds_ = std::vector<BackgroundModel>(std::size_t(camera_count_));
  masks_ = std::vector<Image<std::uint8_t>>(std::size_t(camera_count_));
  for (int k = 0; k < camera_count_; ++k) {
    auto [w, h] = sizes[std::size_t(k)];
    if (auto st = backgrounds_[std::size_t(k)].init(w, h, config.background); !st.ok()) return fail(st.error());
    masks_[std::size_t(k)].reset(w, h, 0);
    if (auto st = use_floor_shadow_region(backgrounds_[std::size_t(k)], rig_.cameras[std::size_t(k)], rig_.active_volume,
                                          config.shadow_floor_margin_m);
        !st.ok())
      return fail(st.error());
    mask_views_[std::size_t(k)] = ConstMaskView{masks_[std::size_t(k)].data(), w, h, w};
  }
  // Lossless: the capture thread keeps two sets of room (a pass may close
  // two sets), so the ring needs a few.
  const int ring_depth = config.lossless ? std::max(config.ring_depth, 4) : config.ring_depth;
  if (auto st = ring_.init(ring_depth, camera_count_, sizes); !st.ok()) return fail(st.error());
  inputs_ended_ = input_finished_ = false;
  if (auto st = record_ring_.init(4, camera_count_, sizes); !st.ok()) return fail(st.error());
  latency_log_.clear();
  if (config.latency_log_capacity > 0) latency_log_.reserve(std::size_t(config.latency_log_capacity));
  trace_.clear();
  if (config.trace_capacity > 0) trace_.reserve(std::size_t(config.trace_capacity));

  // Cameras: a camera that cannot be opened now is retried by the capture
  // thread (unplugged at boot is not a fault while enough others work).
  hal::register_builtin_camera_backends();
  cameras_.clear();
  std::uint32_t expected = 0;
  double effective_fps = 0;
  for (int k = 0; k < camera_count_; ++k) {
    auto cam = hal::open_camera(config.cameras[std::size_t(k)]);
    if (!cam.ok()) return fail(cam.error());
    hal::CameraConfig cc2;
    cc2.width = sizes[std::size_t(k)].first;
    cc2.height = sizes[std::size_t(k)].second;
    cc2.fps = config.fps;
    cc2.buffer_count = config.camera_buffers;
    hal::CameraConfig asked = cc2;
    hal::ConfigStatus vs = (*cam)->validate(cc2);
    if (vs == hal::ConfigStatus::kAdjusted && (cc2.width != asked.width || cc2.height != asked.height)) {
      return fail(make_error(config.cameras[std::size_t(k)], "",
                             "delivers " + std::to_string(cc2.width) + "x" + std::to_string(cc2.height) +
                                 " but the calibration is for " + std::to_string(asked.width) + "x" +
                                 std::to_string(asked.height)));
    }
    if (vs != hal::ConfigStatus::kInvalid && effective_fps == 0) effective_fps = cc2.fps;
    if (vs == hal::ConfigStatus::kAdjusted)
      HLOG(Camera, Info, "%s: configuration adjusted to %dx%d %s %.2f fps", (*cam)->name().c_str(), cc2.width,
           cc2.height, hal::pixel_format_name(cc2.format), cc2.fps);
    Status st = vs == hal::ConfigStatus::kInvalid ? Status(make_error((*cam)->name(), "", (*cam)->last_error()))
                                                  : (*cam)->init(cc2);
    if (!st.ok()) {
      HLOG(Camera, Warning, "%s: not available at boot (%s); retrying", (*cam)->name().c_str(), st.error().text().c_str());
      camera_state_[std::size_t(k)] = hal::CameraState::kIdle;
    } else {
      camera_state_[std::size_t(k)] = hal::CameraState::kConfigured;
      expected |= 1u << k;
    }
    cameras_.push_back(std::move(cam.value()));
  }
  // The frame period the cameras actually run at (validate() may adjust it).
  const std::int64_t period_ns = std::int64_t(1e9 / (effective_fps > 0 ? effective_fps : config.fps));
  period_ns_ = std::max<std::int64_t>(1, period_ns);
  if (auto st = grouper_.init(&ring_, camera_count_, period_ns, std::int64_t(config.group_tolerance_ms * 1e6),
                              std::int64_t(config.group_max_wait_ms * 1e6));
      !st.ok())
    return fail(st.error());
  grouper_.set_expected(expected);
  {
    std::lock_guard<std::mutex> lock(status_mutex_);
    status_.camera_count = camera_count_;
  }
  learned_sets_ = 0;
  for (auto& bg : backgrounds_) bg.begin_learning();
  calibration_ok_ = true;  // everything sized, every camera object exists
  transition(BoxState::kLearnBackground, config.learn_at_boot ? "configuration and calibration loaded" :
                                                                "waiting for `background learn`");
  return {};
}

void Pipeline::apply_thread_policy(int cpu, int priority, const char* name) {
  pthread_setname_np(pthread_self(), name);
  if (cpu >= 0) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    int rc = pthread_setaffinity_np(pthread_self(), sizeof set, &set);
    if (rc != 0) HLOG(System, Warning, "%s: cannot pin to CPU %d: %s", name, cpu, std::strerror(rc));
    else HLOG(System, Info, "%s: pinned to CPU %d", name, cpu);
  }
  if (priority > 0) {
    sched_param p{};
    p.sched_priority = std::clamp(priority, 1, 99);
    int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &p);
    if (rc != 0) HLOG(System, Warning, "%s: SCHED_FIFO %d refused: %s", name, p.sched_priority, std::strerror(rc));
    else HLOG(System, Info, "%s: SCHED_FIFO priority %d", name, p.sched_priority);
  }
}

Status Pipeline::start() {
  if (running_) return {};
  if (!calibration_ok_) {
    // Fault without calibration: no capture, but the box stays up (status,
    // heartbeat, console) so a technician can see why.
    stop_ = false;
    running_ = true;
    processing_thread_ = std::thread([this] { processing_loop(); });
    return {};
  }
  for (int k = 0; k < camera_count_; ++k) {
    auto& cam = cameras_[std::size_t(k)];
    if (cam->state() == hal::CameraState::kConfigured) {
      if (auto st = cam->start(); !st.ok()) {
        HLOG(Camera, Warning, "%s: start failed: %s", cam->name().c_str(), st.error().text().c_str());
        grouper_.set_expected(grouper_.expected() & ~(1u << k));
      }
    }
    camera_state_[std::size_t(k)] = cam->state();
  }
  stop_ = false;
  running_ = true;
  processing_thread_ = std::thread([this] { processing_loop(); });
  capture_thread_ = std::thread([this] { capture_loop(); });
  recorder_thread_ = std::thread([this] { recorder_loop(); });
  return {};
}

void Pipeline::stop() {
  if (!running_.load()) return;
  // A recording in progress is finished first (every queued set written,
  // the exact count in the RecordingStopped event), while the threads run.
  if (recording_.load()) (void)record_stop();
  if (!running_.exchange(false)) return;
  stop_ = true;
  signal_sets_ready();
  record_ready_.release();
  if (capture_thread_.joinable()) capture_thread_.join();
  if (processing_thread_.joinable()) processing_thread_.join();
  if (calibration_thread_.joinable()) calibration_thread_.join();  // a few seconds at most
  if (recorder_thread_.joinable()) recorder_thread_.join();
  for (auto& cam : cameras_) cam->stop();
  send_pending_events();  // the processing thread has ended: this thread owns the bus now
  if (state_ != BoxState::kFault) transition(BoxState::kStopped, "shutdown");
  if (bus_ && config_.can.heartbeat_ms > 0) {  // can.heartbeat_ms 0: no heartbeat at all
    can::Heartbeat hb;
    hb.node_state = can::NodeState::kStopped;
    hb.tracking_state = tracking_state_for(state_);
    hb.uptime_s = std::uint32_t((hal::monotonic_ns() - boot_ns_) / 1'000'000'000);
    can::CanFrame f;
    can::encode_heartbeat(config_.can, hb, f);
    bus_->send(f);
  }
  HLOG(Pipeline, Info, "stopped after %llu frame sets", static_cast<unsigned long long>(sets_processed_.load()));
}

Status Pipeline::request_performer_calibration(int sets) {
  if (!calibration_ok_) return make_error("performer calibrate", "", "the box has no working configuration");
  if (sets < 1 || sets > kMaxPerformerCalibrationSets)
    return make_error("performer calibrate", "sets",
                      "expected 1.." + std::to_string(kMaxPerformerCalibrationSets) + ", got " + std::to_string(sets));
  if (calibration_busy_.exchange(true)) return make_error("performer calibrate", "", "a calibration is under way");
  calibration_requested_ = sets;
  return {};
}

bool Pipeline::calibrated_performer(fit::PerformerBuild& out) const {
  std::lock_guard<std::mutex> lock(performer_mutex_);
  if (!have_estimate_) return false;
  out = estimate_.build;
  return true;
}

Status Pipeline::set_performer(const fit::PerformerBuild& build) {
  if (auto st = fit::check_performer_build(build); !st.ok()) return st;
  {
    std::lock_guard<std::mutex> lock(performer_mutex_);
    pending_performer_ = build;
  }
  performer_change_pending_ = true;
  return {};
}

void Pipeline::performer_step(bool person_in_view, std::uint32_t usable) {
  using PC = PerformerCalibration;
  const auto publish = [&] {
    std::lock_guard<std::mutex> lock(status_mutex_);
    status_.calibration = calibration_phase_;
    status_.calibration_sets =
        calibration_phase_ == PC::kCollecting ? int(calibration_voxels_.size()) : calibration_collected_;
    status_.calibration_wanted = calibration_wanted_;
  };
  // The end of a calibration, done or failed: the copies freed, a new one
  // accepted, the outcome in the status and the log.
  const auto finish = [&](bool ok, const std::string& why, double seconds) {
    calibration_voxels_ = {};
    calibration_masks_ = {};
    calibration_phase_ = ok ? PC::kDone : PC::kFailed;
    calibration_busy_ = false;
    {
      std::lock_guard<std::mutex> lock(status_mutex_);
      status_.calibration_seconds = seconds;
      std::snprintf(status_.calibration_error.data(), status_.calibration_error.size(), "%s", ok ? "" : why.c_str());
    }
    if (!ok) HLOG(Pipeline, Warning, "performer calibration failed: %s (the build before is kept)", why.c_str());
    publish();
  };
  // A finished estimate: the tracker fits it from the next set on.
  if (calibration_phase_ == PC::kEstimating && calibration_finished_.load()) {
    calibration_thread_.join();
    calibration_finished_ = false;
    fit::ShapeEstimate e;
    bool ok;
    std::string why;
    double seconds;
    {
      std::lock_guard<std::mutex> lock(performer_mutex_);
      ok = estimate_ok_;
      e = estimate_;
      why = estimate_error_;
      seconds = estimate_seconds_;
    }
    if (ok) {
      if (auto st = tracker_.set_shape(e.shape); !st.ok()) {
        ok = false;
        why = st.error().text();
      }
    }
    if (ok) {
      {
        std::lock_guard<std::mutex> lock(performer_mutex_);
        have_estimate_ = true;
      }
      std::lock_guard<std::mutex> lock(status_mutex_);
      status_.performer = e.build;
    }
    if (ok)
      HLOG(Pipeline, Info,
           "performer calibrated from %d sets in %.1f s: stature %.3f m, arms %.3f, legs %.3f, girth %.3f",
           calibration_collected_, seconds, e.build.stature_m, e.build.arm_scale, e.build.leg_scale,
           e.build.girth_scale);
    finish(ok, why, seconds);
  }
  // settings performer.*: the tracker fits the new build.
  if (performer_change_pending_.exchange(false)) {
    fit::PerformerBuild b;
    {
      std::lock_guard<std::mutex> lock(performer_mutex_);
      b = pending_performer_;
    }
    if (auto st = tracker_.set_shape(fit::performer_shape(b)); st.ok()) {
      std::lock_guard<std::mutex> lock(status_mutex_);
      status_.performer = b;
    } else {
      HLOG(Pipeline, Warning, "performer build refused: %s", st.error().text().c_str());
    }
  }
  if (const int want = calibration_requested_.exchange(0); want > 0) {
    calibration_phase_ = PC::kCollecting;
    calibration_wanted_ = want;
    calibration_waited_ = 0;
    calibration_voxels_.clear();
    calibration_masks_.clear();
    calibration_cameras_ = (1u << camera_count_) - 1u;
    {
      std::lock_guard<std::mutex> lock(status_mutex_);
      status_.calibration_error[0] = 0;
    }
    HLOG(Pipeline, Info, "performer calibration: collecting %d sets with the person in view", want);
    publish();
  }
  if (calibration_phase_ == PC::kCollecting && !person_in_view &&
      ++calibration_waited_ > config_.performer_calibration_timeout_sets) {
    calibration_collected_ = int(calibration_voxels_.size());
    finish(false,
           "the person was in view of every camera in only " + std::to_string(calibration_collected_) + " of " +
               std::to_string(calibration_waited_) + " sets",
           0.0);
  }
  if (calibration_phase_ == PC::kCollecting && person_in_view) {
    ++calibration_waited_;
    // The OBE stage fits the voxel centres (in full mode points() are the
    // surface points).
    const auto centres = voxels_.centers();
    calibration_voxels_.emplace_back(centres.begin(), centres.end());
    calibration_masks_.emplace_back(masks_.begin(), masks_.end());
    calibration_cameras_ &= usable;
    if (int(calibration_voxels_.size()) >= calibration_wanted_) {
      calibration_phase_ = PC::kEstimating;
      calibration_collected_ = int(calibration_voxels_.size());
      calibration_finished_ = false;
      calibration_thread_ = std::thread(&Pipeline::estimate_performer, this);
    }
    publish();
  }
}

void Pipeline::estimate_performer() {
  // Normal scheduling at a low priority on any CPU: the worker must not
  // take the processing thread's real time (it inherits its policy).
  sched_param normal{};
  (void)pthread_setschedparam(pthread_self(), SCHED_OTHER, &normal);
  cpu_set_t any;
  CPU_ZERO(&any);
  for (int c = 0; c < CPU_SETSIZE; ++c) CPU_SET(c, &any);
  (void)pthread_setaffinity_np(pthread_self(), sizeof any, &any);
  (void)setpriority(PRIO_PROCESS, static_cast<id_t>(gettid()), 10);
  pthread_setname_np(pthread_self(), "hullcap-calib");
  const std::int64_t t0 = hal::monotonic_ns();
  const int n = int(calibration_voxels_.size());
  std::vector<std::span<const Eigen::Vector3f>> voxel_spans;
  std::vector<std::vector<ConstMaskView>> views(static_cast<std::size_t>(n));
  std::vector<std::span<const ConstMaskView>> mask_spans;
  for (int i = 0; i < n; ++i) {
    voxel_spans.emplace_back(calibration_voxels_[std::size_t(i)]);
    for (const auto& m : calibration_masks_[std::size_t(i)]) views[std::size_t(i)].push_back(m.view());
    mask_spans.emplace_back(views[std::size_t(i)]);
  }
  fit::CalibrationFrames frames;
  frames.frames = voxel_spans;
  frames.cameras = rig_.cameras;
  frames.masks = mask_spans;
  frames.cameras_enabled = calibration_cameras_;
  auto r = fit::calibrate_shape(frames, fit_config_, body::default_body_shape().height);
  const double seconds = double(hal::monotonic_ns() - t0) * 1e-9;
  {
    std::lock_guard<std::mutex> lock(performer_mutex_);
    estimate_ok_ = r.ok();
    if (r.ok())
      estimate_ = *r;
    else
      estimate_error_ = r.error().text();
    estimate_seconds_ = seconds;
  }
  calibration_finished_ = true;
}

void Pipeline::request_background(int frames) {
  if (frames > 0) requested_learn_frames_ = frames;
  background_requested_ = true;
}

Status Pipeline::record_start(const std::string& dir) {
  if (!calibration_ok_) return make_error("record", "", "the box has no working configuration");
  if (recording_) return make_error("record", "", "already recording to " + std::string(record_dir_.data()));
  if (recorded_sets_.load() + record_dropped_.load() < record_pushed_.load())
    return make_error("record", "", "still writing the previous recording; try again");
  for (int k = 0; k < camera_count_; ++k)
    if (auto st = hal::make_directories(dir + "/cam" + std::to_string(k)); !st.ok()) return st;
  char info[128];
  std::snprintf(info, sizeof info, "width %d\nheight %d\nfps %g\ncameras %d\n", rig_.cameras[0].intrinsics.width,
                rig_.cameras[0].intrinsics.height, config_.fps, camera_count_);
  if (auto st = hal::write_file_atomic(dir + "/recording.txt", info); !st.ok()) return st;
  copy_text(record_dir_, dir.c_str());
  record_frame_ = 0;
  recorded_at_start_ = recorded_sets_.load();
  recording_ = true;
  HLOG(Pipeline, Info, "recording started: %s", dir.c_str());
  if (running_.load()) record_started_pending_ = true;  // sent by the processing thread
  else send_event(can::EventCode::kRecordingStarted, 0, 0);
  return {};
}

Status Pipeline::record_stop() {
  if (!recording_.exchange(false)) return make_error("record", "", "not recording");
  // The processing thread may be handing a set over right now (it saw
  // recording_ still on): wait until it is out (seq_cst flags, Dekker
  // style: either it sees recording_ off or we see it inside). A copy of
  // one set: well under a millisecond, bounded anyway.
  std::int64_t deadline = hal::monotonic_ns() + 2'000'000'000;
  while (record_pushing_.load() && hal::monotonic_ns() < deadline) hal::sleep_for_ns(100'000);
  // Then the recorder writes what it was given; each set is written or
  // was dropped (its ring full). The count is final when both add up.
  const std::uint64_t pushed = record_pushed_.load();
  deadline = hal::monotonic_ns() + 10'000'000'000;
  bool drained = false;
  while (!(drained = recorded_sets_.load() + record_dropped_.load() >= pushed) && hal::monotonic_ns() < deadline &&
         recorder_thread_.joinable())
    hal::sleep_for_ns(2'000'000);
  const std::uint64_t written = recorded_sets_.load() - recorded_at_start_;
  last_recording_sets_ = written;
  if (drained)
    HLOG(Pipeline, Info, "recording stopped: %llu frame sets in %s", static_cast<unsigned long long>(written),
         record_dir_.data());
  else
    HLOG(Pipeline, Warning, "recording stopped: %llu frame sets in %s so far, the recorder is still writing",
         static_cast<unsigned long long>(written), record_dir_.data());
  record_stopped_count_ = std::uint32_t(std::min<std::uint64_t>(written, 0xffffffffu));
  if (running_.load()) record_stopped_pending_ = true;  // sent by the processing thread (or stop())
  else send_event(can::EventCode::kRecordingStopped, 0, record_stopped_count_.load());
  return {};
}

void Pipeline::snapshot(PipelineStatus& out) const {
  std::lock_guard<std::mutex> lock(status_mutex_);
  out = status_;
  out.state = state_.load();
  out.recording = recording_.load();
  out.recorded_sets = recorded_sets_.load();
  out.recorder_dropped = record_dropped_.load();
  out.recording_dir = record_dir_;
  out.uptime_s = double(hal::monotonic_ns() - boot_ns_) * 1e-9;
}

std::vector<float> Pipeline::latency_log() const {
  std::lock_guard<std::mutex> lock(status_mutex_);
  return latency_log_;
}

std::vector<SetTrace> Pipeline::trace() const {
  std::lock_guard<std::mutex> lock(status_mutex_);
  return trace_;
}

// ---------------------------------------------------------------- capture

void Pipeline::capture_loop() {
  apply_thread_policy(config_.capture_cpu, config_.rt_priority > 0 ? config_.rt_priority + 1 : 0, "hullcap-capture");
  std::array<std::int64_t, kMaxCameras> next_retry{};
  std::array<pollfd, kMaxCameras> fds{};
  std::uint64_t notified = ring_.published();
  std::int64_t last_status_ns = 0;
  // Newest frame arrival per camera: a camera the driver calls streaming
  // but that delivers nothing for camera_stall_ms is flagged stalled.
  std::array<std::int64_t, kMaxCameras> last_frame_ns{};
  last_frame_ns.fill(hal::monotonic_ns());
  const std::int64_t stall_ns = std::int64_t(config_.camera_stall_ms) * 1'000'000;
  while (!stop_.load(std::memory_order_relaxed)) {
    std::int64_t now = hal::monotonic_ns();
    if (config_.lossless && ring_.queued() > ring_.depth() - 2) {
      // Offline: wait for the processing instead of dropping a set. The
      // cameras are not read meanwhile, which is not a stall; no set is
      // closed by its wait either (its frames are there, just not read).
      last_frame_ns.fill(now);
      signal_sets_ready();
      hal::sleep_for_ns(200'000);
      continue;
    }
    bool any = false;
    bool camera_changed = false;  // publish the status now (below), not up to 100 ms later
    int pollable = 0, streaming = 0, ended = 0;
    for (int k = 0; k < camera_count_; ++k) {
      auto& cam = *cameras_[std::size_t(k)];
      const std::size_t ki = std::size_t(k);
      hal::CameraState st = cam.state();
      if (st == hal::CameraState::kStreaming) {
        hal::CameraFrame f;
        int rc = 0;
        // One frame per camera per pass (the loop comes straight back while
        // any camera delivered): when the thread runs late and each camera
        // has a backlog, cameras stay interleaved in time. Draining one
        // camera's backlog first closed the open set on its second frame
        // (sets of 1-2 cameras, seen on the emulated board).
        for (int drained = 0; drained < 1; ++drained) {
          rc = cam.dequeue(f, 0);
          if (rc != 0) break;
          last_frame_ns[ki] = hal::monotonic_ns();
          grouper_.add(k, f, last_frame_ns[ki]);
          cam.requeue(f);
          any = true;
        }
        const bool stalled = now - last_frame_ns[ki] > stall_ns;
        if (stalled != camera_stalled_[ki].load()) {
          if (stalled)
            HLOG(Camera, Warning, "%s: streaming but no frames for %lld ms (stalled); carving with the others",
                 cam.name().c_str(), static_cast<long long>((now - last_frame_ns[ki]) / 1'000'000));
          else
            HLOG(Camera, Info, "%s: frames again after a stall", cam.name().c_str());
          camera_stalled_[ki] = stalled;
        }
        // Lost in dequeue (-ENODEV) or in requeue: a device removed between
        // DQBUF and QBUF fails the QBUF only, after a good frame (seen on
        // the emulated board, where that window is wide).
        if (cam.state() == hal::CameraState::kLost) {
          HLOG(Camera, Warning, "%s: lost (%s); carving with the others", cam.name().c_str(), cam.last_error().c_str());
          grouper_.set_expected(grouper_.expected() & ~(1u << k));
          next_retry[ki] = now + std::int64_t(config_.reconnect_interval_ms) * 1'000'000;
        } else if (rc == -EPIPE) {
          HLOG(Camera, Info, "%s: recording ended", cam.name().c_str());
          grouper_.set_expected(grouper_.expected() & ~(1u << k));
        }
      } else if ((st == hal::CameraState::kLost || st == hal::CameraState::kIdle) && now >= next_retry[ki]) {
        next_retry[ki] = now + std::int64_t(config_.reconnect_interval_ms) * 1'000'000;
        int rc = -ENODEV;
        if (st == hal::CameraState::kLost) {
          rc = cam.reconnect();
        } else {
          hal::CameraConfig cc = cam.config();
          cc.width = rig_.cameras[ki].intrinsics.width;
          cc.height = rig_.cameras[ki].intrinsics.height;
          cc.fps = config_.fps;
          cc.buffer_count = config_.camera_buffers;
          if (cam.init(cc).ok() && cam.start().ok()) rc = 0;
        }
        if (rc == 0) {
          last_frame_ns[ki] = hal::monotonic_ns();
          HLOG(Camera, Info, "%s: streaming again", cam.name().c_str());
          grouper_.set_expected(grouper_.expected() | (1u << k));
        }
      }
      hal::CameraState now_state = cam.state();
      if (now_state == hal::CameraState::kEnded) ++ended;
      if (now_state != camera_state_[ki].load()) {
        camera_state_[ki] = now_state;
        camera_event_pending_[ki] = true;
        camera_changed = true;
      }
      if (now_state == hal::CameraState::kStreaming) {
        ++streaming;
        int fd = cam.fd();
        if (fd >= 0) fds[std::size_t(pollable++)] = pollfd{fd, POLLIN, 0};
      }
    }
    now = hal::monotonic_ns();
    grouper_.poll(now);
    std::uint64_t published = ring_.published();
    if (ended == camera_count_ && !inputs_ended_.load()) {
      grouper_.flush();  // nothing will join the open set any more
      inputs_ended_ = true;  // after the last publish: the processing thread checks the ring after this
      HLOG(Pipeline, Info, "every camera's input has ended (%llu frame sets grouped)",
           static_cast<unsigned long long>(ring_.published()));
      published = ring_.published();
      notified = ~published;
    }
    if (published != notified) {
      signal_sets_ready();
      notified = published;
    }
    // A camera's state change is published at once: a technician who reads
    // "streaming again" in the log and asks for the status must see the
    // reconnect counted (the periodic copy lagged it by up to 100 ms).
    if (camera_changed || now - last_status_ns > 100'000'000) {
      last_status_ns = now;
      const GrouperStats& gs = grouper_.stats();
      std::lock_guard<std::mutex> lock(status_mutex_);
      for (int k = 0; k < camera_count_; ++k) {
        const auto& c = cameras_[std::size_t(k)]->counters();
        auto& cs = status_.cameras[std::size_t(k)];
        cs.state = cameras_[std::size_t(k)]->state();
        cs.frames = c.frames;
        cs.lost_events = c.lost_events;
        cs.reconnects = c.reconnects;
        cs.sequence_gaps = c.sequence_gaps;
        cs.missing = gs.missing[std::size_t(k)];
      }
      status_.sets_incomplete = gs.incomplete_sets;
      status_.late_frames = gs.late_frames;
      status_.skew_mean_ms = gs.mean_skew_ns * 1e-6;
      status_.skew_max_ms = double(gs.max_skew_ns) * 1e-6;
      status_.skew_last_ms = double(gs.last_skew_ns) * 1e-6;
      status_.sets_dropped = ring_.dropped() + ring_.skipped();
      capture_cpu_s_ = hal::thread_cpu_seconds();
    }
    if (any) continue;
    if (streaming > 0 && pollable == streaming) {
      ::poll(fds.data(), nfds_t(pollable), 2);
    } else {
      // Virtual / replay cameras pace themselves by the clock: sleep until
      // the first is due or the open set's deadline (at most 10 ms, for lost
      // cameras' retries and the status). Waking every 0.5 ms instead cost
      // the processing thread ~260 preemptions a second (docs/firmware.md).
      std::int64_t wake = now + 10'000'000;
      if (const std::int64_t d = grouper_.deadline_ns(); d >= 0) wake = std::min(wake, d);
      bool known = true;
      for (int k = 0; k < camera_count_; ++k) {
        const auto& cam = *cameras_[std::size_t(k)];
        if (cam.state() != hal::CameraState::kStreaming || cam.fd() >= 0) continue;
        const std::int64_t due = cam.next_frame_ns();
        if (due < 0) known = false;
        else wake = std::min(wake, due);
      }
      if (!known) {
        hal::sleep_for_ns(500'000);
      } else if (pollable > 0) {
        const std::int64_t wait_ns = std::max<std::int64_t>(0, wake - now);
        const timespec timeout{time_t(wait_ns / 1'000'000'000), long(wait_ns % 1'000'000'000)};
        ::ppoll(fds.data(), nfds_t(pollable), &timeout, nullptr);
      } else {
        hal::sleep_until_ns(wake);
      }
    }
  }
  grouper_.flush();
  signal_sets_ready();
}

// ---------------------------------------------------------------- processing

void Pipeline::send_heartbeat(std::int64_t now_ns) {
  last_heartbeat_ns_ = now_ns;
  if (!bus_) return;
  can::Heartbeat hb;
  BoxState s = state_.load();
  hb.node_state = (s == BoxState::kTracking || s == BoxState::kDegraded) ? can::NodeState::kOperational
                                                                          : can::NodeState::kPreOperational;
  hb.tracking_state = tracking_state_for(s);
  std::uint64_t dropped = bus_->counters().tx_dropped_cycles;
  hb.tx_dropped_cycles = std::uint16_t(std::min<std::uint64_t>(dropped, 0xffff));
  hb.uptime_s = std::uint32_t((now_ns - boot_ns_) / 1'000'000'000);
  can::CanFrame f;
  can::encode_heartbeat(config_.can, hb, f);
  bus_->send(f);
  bus_->poll_events();
  // Bus state changes (interface down, bus-off, back to active) go to the log.
  const hal::BusState bs = bus_->state();
  if (bs != last_bus_state_) {
    if (bs == hal::BusState::kActive)
      HLOG(Pipeline, Info, "CAN bus %s -> %s", hal::bus_state_name(last_bus_state_), hal::bus_state_name(bs));
    else
      HLOG(Pipeline, Warning, "CAN bus %s -> %s", hal::bus_state_name(last_bus_state_), hal::bus_state_name(bs));
    last_bus_state_ = bs;
  }
}

void Pipeline::update_second_stats(std::int64_t now_ns) {
  double dt = double(now_ns - last_second_ns_) * 1e-9;
  if (dt < 1.0) return;
  std::uint64_t sets = sets_processed_.load();
  double cpu = hal::process_cpu_seconds();
  std::array<float, kWindow> scratch;
  LatencySummary lat = summarize(latency_window_.data(), window_count_, scratch.data());
  LatencySummary proc = summarize(processing_window_.data(), window_count_, scratch.data());
  {
    std::lock_guard<std::mutex> lock(status_mutex_);
    status_.fps = double(sets - last_second_sets_) / dt;
    status_.cpu_percent = 100.0 * (cpu - last_second_cpu_) / dt;
    status_.latency = lat;
    status_.processing_ms_median = proc.median_ms;
    status_.sets_dropped = ring_.dropped() + ring_.skipped();
    if (bus_) {
      status_.can_cycles = bus_->counters().tx_cycles;
      status_.can_dropped = bus_->counters().tx_dropped_cycles;
    }
  }
  last_second_ns_ = now_ns;
  last_second_sets_ = sets;
  last_second_cpu_ = cpu;
  // Overrun: the ring dropped sets since the last report (at most 1 event/s).
  std::uint64_t drops = ring_.dropped() + ring_.skipped();
  if (drops != reported_drops_) {
    HLOG(Pipeline, Warning, "overrun: %llu frame sets dropped so far (processing slower than the cameras)",
         static_cast<unsigned long long>(drops));
    send_event(can::EventCode::kOverrun, 0, std::uint32_t(drops));
    reported_drops_ = drops;
  }
}

void Pipeline::processing_loop() {
  apply_thread_policy(config_.processing_cpu, config_.rt_priority, "hullcap-process");
  if (config_.trace_capacity > 0) {
    schedstat_fd_ = ::open("/proc/thread-self/schedstat", O_RDONLY | O_CLOEXEC);
    proc_stat_fd_ = ::open("/proc/stat", O_RDONLY | O_CLOEXEC);
  }
  previous_turn_done_ns_ = hal::monotonic_ns();
  while (!stop_.load(std::memory_order_relaxed)) {
    // One set per turn, so that camera events, commands, the heartbeat and
    // the statistics are handled even when sets keep coming faster than
    // they are processed (the ring then drops the oldest).
    wait_started_ns_ = woke_ns_ = 0;
    if (proc_stat_fd_ >= 0) turn_steal_ticks_ = read_steal_ticks(proc_stat_fd_, sched_getcpu());
    if (!calibration_ok_ || ring_.queued() == 0) {
      wait_started_ns_ = hal::monotonic_ns();
      pollfd p{sets_ready_fd_, POLLIN, 0};
      const timespec timeout{0, 20'000'000};
      if (sets_ready_fd_ >= 0) (void)::ppoll(&p, 1, &timeout, nullptr);
      else hal::sleep_for_ns(1'000'000);
      woke_ns_ = hal::monotonic_ns();
    }
    if (sets_ready_fd_ >= 0) {
      std::uint64_t count = 0;
      ssize_t n = ::read(sets_ready_fd_, &count, sizeof count);  // clears it (non-blocking)
      (void)n;
    }
    std::int64_t now = hal::monotonic_ns();
    send_pending_events();
    // Camera state changes seen by the capture thread -> events, state.
    for (int k = 0; k < camera_count_; ++k) {
      if (!camera_event_pending_[std::size_t(k)].exchange(false)) continue;
      hal::CameraState cs = camera_state_[std::size_t(k)].load();
      if (cs == hal::CameraState::kLost) {
        send_event(can::EventCode::kCameraFault, std::uint8_t(k), 0);
      } else if (cs == hal::CameraState::kStreaming && cameras_[std::size_t(k)]->counters().reconnects > 0) {
        send_event(can::EventCode::kCameraRestored, std::uint8_t(k), 0);
      }
    }
    if (background_requested_.exchange(false) && calibration_ok_) {
      if (const int frames = requested_learn_frames_.exchange(0); frames > 0) config_.learn_frames = frames;
      for (auto& bg : backgrounds_) bg.begin_learning();
      learned_sets_ = 0;
      config_.learn_at_boot = true;  // the command starts learning now
      transition(BoxState::kLearnBackground, "background learning requested");
    }
    if (calibration_ok_) {
      const bool ended = inputs_ended_.load();
      const FrameSet* set = config_.skip_stale_sets && !config_.lossless ? ring_.acquire_newest() : ring_.acquire();
      if (set) process_set(*set);
      ring_.release();
      if (ended && ring_.queued() == 0 && !input_finished_.load()) {
        input_finished_ = true;
        HLOG(Pipeline, Info, "the last frame set of the input is processed (%llu in all)",
             static_cast<unsigned long long>(sets_processed_.load()));
      }
    }
    now = hal::monotonic_ns();
    if (config_.can.heartbeat_ms > 0 && now - last_heartbeat_ns_ >= std::int64_t(config_.can.heartbeat_ms) * 1'000'000)
      send_heartbeat(now);
    update_second_stats(now);
    processing_cpu_s_ = hal::thread_cpu_seconds();
    previous_turn_done_ns_ = hal::monotonic_ns();
  }
  if (schedstat_fd_ >= 0) ::close(schedstat_fd_);
  if (proc_stat_fd_ >= 0) ::close(proc_stat_fd_);
  schedstat_fd_ = proc_stat_fd_ = -1;
}

void Pipeline::process_set(const FrameSet& set) {
  const std::int64_t t_start = hal::monotonic_ns();
  const bool tracing = config_.trace_capacity > 0;
  const ThreadSample before = tracing ? sample_thread(schedstat_fd_) : ThreadSample{};
  std::int64_t t_silhouettes = 0, t_carve = 0, t_fit = 0;
  std::uint32_t streaming = 0;
  for (int k = 0; k < camera_count_; ++k)
    if (camera_state_[std::size_t(k)].load() == hal::CameraState::kStreaming) streaming |= 1u << k;
  const std::uint32_t all = (1u << camera_count_) - 1u;
  // A camera the driver calls streaming but that delivers nothing (a driver
  // dropping every buffer, a link carrying no frames; flagged by the capture
  // thread) is as good as lost: reported on CAN, carving goes on without it.
  for (int k = 0; k < camera_count_; ++k) {
    const auto i = std::size_t(k);
    const bool stalled = camera_stalled_[i].load();
    if (stalled != stalled_[i]) {
      stalled_[i] = stalled;
      send_event(stalled ? can::EventCode::kCameraFault : can::EventCode::kCameraRestored, std::uint8_t(k),
                 stalled ? 1u : 0u);
    }
    if (stalled) streaming &= ~(1u << k);
  }
  // A finite recording that has ended still delivered the frames of the
  // sets queued before its end: those frames count (offline replay).
  for (int k = 0; k < camera_count_; ++k)
    if (set.has(k) && camera_state_[std::size_t(k)].load() == hal::CameraState::kEnded) streaming |= 1u << k;
  BoxState s = state_.load();

  if (s == BoxState::kFault) {
    if (popcount(streaming) >= config_.min_cameras) {
      for (auto& bg : backgrounds_) bg.begin_learning();
      learned_sets_ = 0;
      sets_without_cameras_ = 0;
      transition(BoxState::kLearnBackground, "cameras back: learning the background again");
    }
    return;
  }
  if (s == BoxState::kLearnBackground) {
    if (!config_.learn_at_boot) return;  // waiting for the command
    for (int k = 0; k < camera_count_; ++k)
      if (set.has(k)) (void)backgrounds_[std::size_t(k)].learn(set.image(k));
    if (on_learned_) on_learned_(on_learned_user_, set);
    ++learned_sets_;
    if (learned_sets_ >= config_.learn_frames) {
      std::uint32_t ready = 0;
      for (int k = 0; k < camera_count_; ++k) {
        auto& bg = backgrounds_[std::size_t(k)];
        if (bg.learned_frames() > 0 && bg.finish_learning().ok()) ready |= 1u << k;
      }
      HLOG(Pipeline, Info, "background learned from %d frame sets (cameras 0x%02x)", learned_sets_, ready);
      send_event(can::EventCode::kBackgroundLearned, std::uint8_t(ready), std::uint32_t(learned_sets_));
      tracker_.reset();
      tracking_lost_ = false;
      have_tracked_ = false;
      transition((ready & streaming) == all ? BoxState::kTracking : BoxState::kDegraded, "background learned");
    }
    std::lock_guard<std::mutex> lock(status_mutex_);
    status_.background_learned_sets = learned_sets_;
    return;
  }

  // Tracking / degraded.
  std::uint32_t usable = 0;
  int silhouette_pixels[kMaxCameras] = {};
  for (int k = 0; k < camera_count_; ++k) {
    auto& bg = backgrounds_[std::size_t(k)];
    if (!set.has(k) || !bg.ready() || !((streaming >> k) & 1u)) continue;
    SilhouetteStats st;
    if (bg.classify(set.image(k), masks_[std::size_t(k)].view(), &st).ok()) {
      usable |= 1u << k;
      silhouette_pixels[k] = st.foreground_pixels;
    }
  }
  t_silhouettes = hal::monotonic_ns();
  bool ready_all = true;
  for (int k = 0; k < camera_count_; ++k) ready_all = ready_all && backgrounds_[std::size_t(k)].ready();
  BoxState want = ((streaming & all) == all && ready_all) ? BoxState::kTracking : BoxState::kDegraded;
  if (want != s) transition(want, want == BoxState::kDegraded ? "a camera is missing" : "all cameras back");

  fit::FitReport report;
  bool valid = false, searching = false;
  bool carved_set = false, person_in_view = false;  // for the performer calibration, after the CAN write
  if (popcount(usable) >= std::max(2, config_.min_cameras)) {
    sets_without_cameras_ = 0;
    CarveStats cs;
    Status carved = carver_.carve(std::span<const ConstMaskView>(mask_views_.data(), std::size_t(camera_count_)),
                                  usable, voxels_, &cs);
    t_carve = hal::monotonic_ns();
    if (carved.ok() && voxels_.size() > 0) {
      fit::FitInput input;
      input.voxels = voxels_.points();  // the centres, or the surface points (full mode)
      if (config_.fit_silhouettes) {
        input.masks = std::span<const ConstMaskView>(mask_views_.data(), std::size_t(camera_count_));
        input.cameras = usable;
      }
      // Sets skipped since the last fit (ring drops, stalls): the tracker
      // predicts by elapsed frames, not by calls.
      if (last_fit_reference_ns_ != 0)
        tracker_.set_frame_step(frame_step(last_fit_reference_ns_, set.reference_ns, period_ns_));
      last_fit_reference_ns_ = set.reference_ns;
      Status tracked = tracker_.track(input, pose_, report);
      searching = tracked.ok() && report.searching;
      valid = tracked.ok() && !report.lost && !report.searching;
    }
    t_fit = hal::monotonic_ns();
    // The calibration takes sets with the person in view of every camera
    // (its own search finds the pose: the tracker may be lost with a build
    // far from the performer's).
    carved_set = true;
    person_in_view = carved.ok() && usable == all && voxels_.size() >= kMinCalibrationVoxels;
    // A budgeted search for the person (report.searching) sends its sets
    // as INITIALIZING without a pose. It is a loss only when the box had
    // been tracking (the search after a loss); the first search after the
    // background was learned is not.
    if (valid) have_tracked_ = true;
    if (!valid && !tracking_lost_ && (!searching || have_tracked_)) {
      tracking_lost_ = true;
      HLOG(Pipeline, Warning, "tracking lost (voxels %zu, rms %.1f mm, coverage %.2f, silhouette rays missed %.3f of %d)",
           voxels_.size(), report.rms_m * 1000, report.coverage, report.silhouette_missed, report.silhouette_rays);
      send_event(can::EventCode::kTrackingLost, 0, std::uint32_t(voxels_.size()));
      std::lock_guard<std::mutex> lock(status_mutex_);
      ++status_.tracking_losses;
    } else if (valid && tracking_lost_) {
      tracking_lost_ = false;
      HLOG(Pipeline, Info, "tracking recovered");
      send_event(can::EventCode::kTrackingRecovered, 0, 0);
    }
  } else if (++sets_without_cameras_ >= config_.fault_after_sets_without_cameras) {
    fault("fewer usable cameras than min_cameras");
    return;
  }

  can::PoseSample sample;
  sample.frame_counter = frame_counter_;
  sample.timestamp_us = std::uint64_t(set.reference_ns / 1000);
  // A camera fault outranks the person search on CAN: DEGRADED while a
  // camera is missing even when a budgeted search runs (its sets carry no
  // pose either way; a search spans many sets).
  const BoxState box_state = state_.load();
  sample.state = (searching && box_state != BoxState::kDegraded) || (report.initialized && valid)
                     ? can::TrackingState::kInitializing
                     : tracking_state_for(box_state);
  sample.fit_quality = valid ? std::clamp(report.coverage, 0.0, 1.0) : 0.0;
  sample.cameras_ok = std::uint8_t(usable & 0xff);
  sample.pose = pose_;
  sample.pose_valid = valid;
  if (bus_) {
    // Free-running: every output_divider-th pose. SYNC-triggered: the
    // newest pose once per output_divider-th SYNC received since the last
    // set (so all frames of a cycle are one snapshot, as CANopen TPDOs).
    bool send = output_gate_.on_frame();
    if (config_.can.sync_trigger) {
      can::CanFrame rx;
      while (bus_->receive(rx, 0) > 0)
        if (rx.id == config_.can.sync_id && (rx.flags & (can::kFlagExtended | can::kFlagRtr)) == 0 &&
            output_gate_.on_sync())
          send = true;
    }
    if (send) {
      int n = can::encode_pose_group(config_.can, sample, frames_);
      if (n > 0) bus_->send_cycle(std::span<const can::CanFrame>(frames_.data(), std::size_t(n)));
    }
  }
  ++frame_counter_;
  const std::int64_t t_can = hal::monotonic_ns();
  // Outside the latency: a calibration's copies of the set (about 1.5 MB)
  // and a new body for the tracker.
  if (carved_set) performer_step(person_in_view, usable);
  const float latency_ms = float(double(t_can - set.last_arrival_ns) * 1e-6);
  const float processing_ms = float(double(t_can - t_start) * 1e-6);
  latency_window_[std::size_t(window_pos_)] = latency_ms;
  processing_window_[std::size_t(window_pos_)] = processing_ms;
  window_pos_ = (window_pos_ + 1) % kWindow;
  window_count_ = std::min(window_count_ + 1, kWindow);
  sets_processed_.fetch_add(1, std::memory_order_relaxed);

  // Hand-over to the recorder; record_pushing_ lets record_stop() know
  // when no hand-over is in flight (both flags seq_cst).
  record_pushing_.store(true);
  if (recording_.load()) {
    FrameSet& r = record_ring_.producer_set();
    r.index = set.index;
    r.reference_ns = set.reference_ns;
    r.present_mask = set.present_mask;
    for (int k = 0; k < camera_count_; ++k)
      if (set.has(k)) std::memcpy(r.pixels[std::size_t(k)].data(), set.pixels[std::size_t(k)].data(), set.pixels[std::size_t(k)].size());
    std::uint64_t before = record_ring_.dropped();
    record_ring_.publish();
    if (record_ring_.dropped() != before) record_dropped_.fetch_add(1);
    record_pushed_.fetch_add(1);
    record_ready_.release();
  }
  record_pushing_.store(false);
  if (on_processed_) on_processed_(on_processed_user_, set, pose_, valid);

  SetTrace tr;
  if (tracing) {
    const ThreadSample after = sample_thread(schedstat_fd_);
    tr.index = set.index;
    tr.reference_ns = set.reference_ns;
    tr.first_arrival_ns = set.first_arrival_ns;
    tr.last_arrival_ns = set.last_arrival_ns;
    tr.closed_ns = set.closed_ns;
    tr.acquired_ns = t_start;
    tr.silhouettes_ns = t_silhouettes;
    tr.carve_ns = t_carve;
    tr.fit_ns = t_fit;
    tr.can_ns = t_can;
    tr.previous_done_ns = previous_turn_done_ns_;
    tr.wait_started_ns = wait_started_ns_;
    tr.woke_ns = woke_ns_;
    tr.cpu_ns = after.cpu_ns - before.cpu_ns;
    tr.run_delay_ns = after.run_delay_ns - before.run_delay_ns;
    tr.involuntary_switches = std::int32_t(after.nivcsw - before.nivcsw);
    tr.voluntary_switches = std::int32_t(after.nvcsw - before.nvcsw);
    tr.minor_faults = std::int32_t(after.minflt - before.minflt);
    tr.major_faults = std::int32_t(after.majflt - before.majflt);
    tr.queued = std::int32_t(ring_.queued());
    tr.present_mask = set.present_mask;
    tr.voxels = std::int32_t(voxels_.size());
    tr.fit_iterations = report.iterations;
    tr.cpu = sched_getcpu();
    const std::int64_t steal = read_steal_ticks(proc_stat_fd_, tr.cpu);
    tr.steal_ticks = steal >= 0 && turn_steal_ticks_ >= 0 ? std::int32_t(steal - turn_steal_ticks_) : -1;
    tr.reinitialized = report.initialized;
    tr.lost = report.lost;
    tr.valid = valid;
    tr.searching = searching;
  }
  std::lock_guard<std::mutex> lock(status_mutex_);
  if (int(latency_log_.size()) < config_.latency_log_capacity) latency_log_.push_back(latency_ms);
  if (tracing && int(trace_.size()) < config_.trace_capacity) trace_.push_back(tr);
  status_.sets_processed = sets_processed_.load();
  status_.voxels = int(voxels_.size());
  status_.fit_rms_mm = report.rms_m * 1000.0;
  status_.fit_coverage = report.coverage;
  status_.pose_valid = valid;
  status_.searching = searching;
  if (searching) ++status_.searching_sets;
  status_.pose = pose_;
  status_.pose_timestamp_ns = set.reference_ns;
  status_.cameras_ok = usable;
  status_.tracking_state = sample.state;
  for (int k = 0; k < camera_count_; ++k) {
    status_.cameras[std::size_t(k)].background_ready = backgrounds_[std::size_t(k)].ready();
    status_.cameras[std::size_t(k)].silhouette_pixels = silhouette_pixels[k];
  }
}

// ---------------------------------------------------------------- recorder

void Pipeline::recorder_loop() {
  pthread_setname_np(pthread_self(), "hullcap-record");
  char path[256];
  while (!stop_.load(std::memory_order_relaxed)) {
    record_ready_.try_acquire_for(std::chrono::milliseconds(100));
    while (const FrameSet* set = record_ring_.acquire()) {
      for (int k = 0; k < camera_count_; ++k) {
        if (!set->has(k)) continue;
        std::snprintf(path, sizeof path, "%s/cam%d/%06llu.yuyv", record_dir_.data(), k,
                      static_cast<unsigned long long>(record_frame_));
        int fd = ::open(path, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
        if (fd < 0) {
          HLOG(Pipeline, Error, "recording: cannot create %s: %s", path, std::strerror(errno));
          continue;
        }
        const auto& px = set->pixels[std::size_t(k)];
        std::size_t done = 0;
        while (done < px.size()) {
          ssize_t n = ::write(fd, px.data() + done, px.size() - done);
          if (n < 0 && errno == EINTR) continue;
          if (n <= 0) break;
          done += std::size_t(n);
        }
        ::close(fd);
      }
      ++record_frame_;
      recorded_sets_.fetch_add(1);
    }
    record_ring_.release();
  }
}

}  // namespace hullcap::fw
