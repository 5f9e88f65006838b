#pragma once
// The box's real-time pipeline: cameras -> frame sets -> silhouettes ->
// carving -> OBE fitting (warm-started) -> joint angles on CAN. It wires
// core to hal and holds no algorithm (those are core's BackgroundModel,
// Carver and fit::PostureTracker).
//
//   fw::PipelineConfig cfg;               // defaults = the box's default profile
//   cfg.cameras = {"virtual:0", ...};
//   fw::Pipeline box;
//   box.init(cfg, bus.get());             // never fails hard: a bad calibration is
//                                         // state kFault with the reason, not a crash
//   box.start();                          // capture + processing threads
//   ... box.snapshot(status) once a second; box.request_background(); box.record_start(dir) ...
//   box.stop();                           // joins the threads (SIGTERM path)
//
// States (every transition logged and sent as a CAN event frame):
//   kBoot -> kLoadConfiguration -> kLearnBackground -> kTracking <-> kDegraded
//   any -> kFault (no usable calibration, too few cameras, ...); kFault ->
//   kLearnBackground when cameras come back (not after a calibration error).
//   kDegraded: a camera is lost; carving runs with the others and the status
//   frame's cameras-OK mask shows which.
//   kStopped: a clean stop (SIGTERM, --seconds, console `restart`). The CAN
//   tracking state has no "stopped" value (the DBC's VAL_ table is the
//   contract), so a clean stop is sent as tracking state BOOT (0: the
//   pipeline is not running, as before it started) followed by a last
//   heartbeat with the CANopen node state STOPPED (0x04); FAULT is kept for
//   real faults.
//
// Threads: capture (dequeues every camera, groups frames into sets, copies
// them into the fixed FrameSetRing, requeues the driver buffers at once)
// and processing (one set at a time, newest first when it falls behind:
// the ring drops the oldest and counts it). Everything is sized in init();
// the two threads allocate nothing in the steady state (test_pipeline
// counts operator new / malloc over 1000 frame sets).
//
// Privacy: no image is stored or sent anywhere unless record_start() was
// called (console `record start`); snapshot().recording shows it.

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <semaphore>
#include <string>
#include <thread>
#include <vector>

#include "frame_set.hpp"
#include "hullcap/core/body_model.hpp"
#include "hullcap/core/can_protocol.hpp"
#include "hullcap/core/carve.hpp"
#include "hullcap/core/fit.hpp"
#include "hullcap/core/rig.hpp"
#include "hullcap/core/silhouette.hpp"
#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/can_bus.hpp"

namespace hullcap::fw {

enum class BoxState : std::uint8_t {
  kBoot,
  kLoadConfiguration,
  kLearnBackground,
  kTracking,
  kDegraded,
  kFault,
  kStopped,
};
const char* box_state_name(BoxState s);

// The box's default budget of a (re)initialisation, LM iterations per set.
inline constexpr int kDefaultInitIterationsPerFrame = 90;

struct PipelineConfig {
  std::vector<std::string> cameras;       // camera specs, in rig order ("virtual:0", "v4l2:/dev/video0")
  std::string calibration_path;           // rig file; "" = use `rig` given to init()
  int width = 640;
  int height = 480;
  double fps = 25.0;
  int camera_buffers = 4;                 // driver buffer pool per camera
  double voxel_mm = 40.0;
  fit::FitMode fit_mode = fit::FitMode::kObe;
  int obe_iterations = 12;
  // The fit also checks the model against every camera's silhouette (rays
  // of foreground pixels must hit the model: docs/fitting.md); false = the
  // voxels alone (the paper's distance function).
  bool fit_silhouettes = true;
  // Budgeted (re)initialisation (fit::FitConfig::init_iterations_per_frame):
  // at most this many LM iterations of the person search per frame set, the
  // search going on over the next sets (CAN state INITIALIZING, no pose);
  // 0 = the whole search on one set (setting fit.init_iterations_per_frame).
  // Default 30 since the fourth session (docs/firmware.md): the search runs
  // on one frozen frame and its result is carried to the live one.
  int fit_init_iterations_per_frame = kDefaultInitIterationsPerFrame;
  int learn_frames = 50;                  // empty frame sets for the background
  bool learn_at_boot = true;
  // The body the tracker fits (settings performer.*; `performer calibrate`
  // estimates it: Pipeline::request_performer_calibration).
  fit::PerformerBuild performer;
  // A calibration that has not found its sets with the person in view
  // within this many sets fails (it would otherwise wait for ever).
  int performer_calibration_timeout_sets = 500;
  BackgroundConfig background;            // silhouette parameters
  // Cast shadows fall on the floor within this margin of the calibration's
  // active area, and nowhere else (BackgroundModel::set_shadow_region;
  // docs/silhouettes-carving.md); < 0: anywhere in the image.
  double shadow_floor_margin_m = kShadowFloorMarginM;
  int ring_depth = 2;                     // queued frame sets between capture and processing
  // When processing fell behind and several sets are queued: take the
  // newest and skip the older ones (counted as dropped), for latency; false
  // = every queued set in order (tests that must not depend on keeping up).
  bool skip_stale_sets = true;
  // Offline processing of recordings (replay cameras at rate=fast): never
  // drop a frame set; the capture thread waits for room in the ring instead
  // (so the replay runs exactly as fast as the processing), and every set
  // is processed in order. Never for live cameras (they would overflow
  // their driver pools). hullcapd --offline.
  bool lossless = false;
  double group_tolerance_ms = 0;          // 0 = half a frame period
  double group_max_wait_ms = 0;           // 0 = one frame period
  int min_cameras = 2;                    // fewer usable cameras: no carving (fault after a while)
  int reconnect_interval_ms = 500;
  int camera_stall_ms = 1000;             // a streaming camera silent this long counts as lost
  can::ProtocolConfig can;
  // Real time (optional): SCHED_FIFO priority (0 = normal scheduling) and
  // CPU pinning (-1 = any CPU) of the processing and capture threads.
  int rt_priority = 0;
  int processing_cpu = -1;
  int capture_cpu = -1;
  // Benchmark: keep every latency sample (capacity reserved at init).
  int latency_log_capacity = 0;
  // Benchmark: per-set timing trace (SetTrace, capacity reserved at init; 0 = off).
  int trace_capacity = 0;
  int fault_after_sets_without_cameras = 50;  // kFault when < min_cameras this long
};

// The tracker's configuration the box runs (Pipeline::init; tests replay
// the box's stages offline with the same): obe mode, the budgeted search,
// the retry after a turned motion (docs/firmware.md).
fit::FitConfig box_fit_config(const PipelineConfig& config, int max_voxels);
// Frame periods between two sets' timestamps (>= 1): the tracker predicts
// by elapsed time when sets were skipped.
double frame_step(std::int64_t previous_ns, std::int64_t now_ns, std::int64_t period_ns);

struct CameraStatus {
  hal::CameraState state = hal::CameraState::kIdle;
  std::uint64_t frames = 0;
  std::uint64_t missing = 0;      // expected in a set, not there
  std::uint64_t lost_events = 0;
  std::uint64_t reconnects = 0;
  std::uint64_t sequence_gaps = 0;
  bool background_ready = false;
  int silhouette_pixels = 0;
};

struct LatencySummary {
  double median_ms = 0, p99_ms = 0, max_ms = 0;
  int samples = 0;
};

// One processed frame set's timeline (benchmark, `hullcapd --trace FILE`):
// monotonic ns of each step, plus what the processing thread's scheduler
// did meanwhile (its own CPU clock, run-queue wait from
// /proc/thread-self/schedstat, context switches and page faults from
// getrusage(RUSAGE_THREAD)), measured from acquire to the CAN write.
struct SetTrace {
  std::uint64_t index = 0;
  std::int64_t reference_ns = 0;        // driver timestamp of the set
  std::int64_t first_arrival_ns = 0;    // capture thread: first frame copied (set opened)
  std::int64_t last_arrival_ns = 0;     // last frame copied (latency origin)
  std::int64_t closed_ns = 0;           // set closed and queued
  std::int64_t acquired_ns = 0;         // processing thread took it
  std::int64_t silhouettes_ns = 0;      // silhouettes of every camera done
  std::int64_t carve_ns = 0;
  std::int64_t fit_ns = 0;
  std::int64_t can_ns = 0;              // CAN write returned (latency end)
  std::int64_t previous_done_ns = 0;    // the processing loop's previous turn ended
  std::int64_t wait_started_ns = 0;     // the turn that took this set began waiting (0: no wait)
  std::int64_t woke_ns = 0;             // ... and its wait returned
  std::int64_t cpu_ns = 0;              // processing thread CPU time, acquire -> CAN
  std::int64_t run_delay_ns = 0;        // processing thread waiting on a run queue, acquire -> CAN
  std::int32_t involuntary_switches = 0, voluntary_switches = 0;
  std::int32_t minor_faults = 0, major_faults = 0;
  std::int32_t queued = 0;              // sets still queued after this one was taken
  std::uint32_t present_mask = 0;
  std::int32_t voxels = 0;
  std::int32_t fit_iterations = 0;
  std::int32_t cpu = -1;                // the CPU the processing thread ran on
  // Hypervisor steal on that CPU (/proc/stat, 10 ms ticks) from the wait's
  // start (or the acquire) to the CAN write: time the VM's CPU was not running.
  std::int32_t steal_ticks = 0;
  bool reinitialized = false, lost = false, valid = false, searching = false;
};

constexpr int kMaxPerformerCalibrationSets = 50;
// A set is taken for the calibration with at least this many voxels (a
// person at 40 mm voxels: about 2,500) and every camera usable.
constexpr std::size_t kMinCalibrationVoxels = 200;

// Where the performer calibration (`performer calibrate`) stands.
enum class PerformerCalibration : std::uint8_t {
  kIdle,        // none asked since boot
  kCollecting,  // copying the frame sets with the person in view
  kEstimating,  // fit::calibrate_shape() runs on its worker thread
  kDone,        // the estimate is what the tracker fits now
  kFailed,      // calibration_error says why; the build before is kept
};
const char* performer_calibration_name(PerformerCalibration c);

struct PipelineStatus {
  BoxState state = BoxState::kBoot;
  can::TrackingState tracking_state = can::TrackingState::kBoot;
  std::array<char, 160> fault_reason{};     // why kFault ("" otherwise)
  int camera_count = 0;
  std::uint32_t cameras_ok = 0;             // bit k: camera k streaming and learned
  std::array<CameraStatus, kMaxCameras> cameras{};
  std::uint64_t sets_processed = 0;
  std::uint64_t sets_dropped = 0;           // ring overflow (processing too slow)
  std::uint64_t sets_incomplete = 0;
  std::uint64_t late_frames = 0;
  double skew_mean_ms = 0, skew_max_ms = 0, skew_last_ms = 0;
  double fps = 0;                           // processed sets per second (last second)
  LatencySummary latency;                   // last frame of a set -> CAN write (recent window)
  double processing_ms_median = 0;          // silhouettes + carve + fit, recent window
  double cpu_percent = 0;                   // whole process, last second, % of one core
  int voxels = 0;
  double fit_rms_mm = 0;
  double fit_coverage = 0;
  std::uint64_t tracking_losses = 0;
  std::uint64_t can_cycles = 0;
  std::uint64_t can_dropped = 0;
  bool pose_valid = false;
  // A budgeted (re)initialisation is under way (fit::FitReport::searching):
  // the box is looking for the person over several sets; no pose is sent.
  bool searching = false;
  std::uint64_t searching_sets = 0;         // sets processed while searching, since boot
  body::Pose pose = body::Pose::Zero();
  std::int64_t pose_timestamp_ns = 0;
  int background_learned_sets = 0;
  bool recording = false;
  std::uint64_t recorded_sets = 0;
  std::uint64_t recorder_dropped = 0;
  std::array<char, 160> recording_dir{};
  double uptime_s = 0;
  // The build the tracker fits, and the calibration's progress.
  fit::PerformerBuild performer;
  PerformerCalibration calibration = PerformerCalibration::kIdle;
  int calibration_sets = 0;       // sets collected by the calibration under way or last
  int calibration_wanted = 0;     // sets it asked for
  double calibration_seconds = 0; // the estimate's time on its worker thread
  std::array<char, 160> calibration_error{};
};

class Pipeline {
 public:
  Pipeline();
  ~Pipeline();
  Pipeline(const Pipeline&) = delete;
  Pipeline& operator=(const Pipeline&) = delete;

  // Boot -> load configuration and calibration -> (cameras opened). `rig`
  // is the calibration when config.calibration_path is empty. `bus` may be
  // null (no CAN). Returns the error that put the box into kFault (the box
  // object stays usable: heartbeat, status, console) or success.
  Status init(const PipelineConfig& config, hal::CanBus* bus, const Rig* rig = nullptr);
  Status start();
  void stop();
  bool running() const { return running_.load(); }

  // Console / operator actions (thread-safe).
  // Learn again (the scene must be empty), from `frames` sets (0: as before).
  void request_background(int frames = 0);
  Status record_start(const std::string& dir);
  // Stops the recording and returns once the recorder has written (or
  // dropped) every set handed to it (bounded wait); the RecordingStopped
  // event then carries the exact number of sets written.
  Status record_stop();
  // Sets written by the last finished recording (record_stop()).
  std::uint64_t last_recording_sets() const { return last_recording_sets_.load(); }

  // Estimate the performer's build (paper 5.2) from the next `sets` frame
  // sets with the person in view of every camera: the sets' voxels and masks are
  // copied (an operator's action: it allocates, the steady state does not),
  // fit::calibrate_shape() runs on a worker thread at low priority while the
  // box goes on tracking, and the tracker fits the estimate from the next set
  // after it. Refused while one is under way or when the box is in fault.
  Status request_performer_calibration(int sets);
  // The last finished calibration's estimate (false: none succeeded yet).
  bool calibrated_performer(fit::PerformerBuild& out) const;
  // The tracker fits this build from the next set on (settings performer.*).
  Status set_performer(const fit::PerformerBuild& build);

  BoxState state() const { return state_.load(); }
  void snapshot(PipelineStatus& out) const;
  const PipelineConfig& config() const { return config_; }
  const Rig& rig() const { return rig_; }
  // Every latency sample (ms) when latency_log_capacity > 0 (benchmark).
  std::vector<float> latency_log() const;
  // The per-set trace when trace_capacity > 0 (benchmark), in processing order.
  std::vector<SetTrace> trace() const;
  // Processing thread CPU seconds so far (its own clock).
  double processing_cpu_seconds() const { return processing_cpu_s_.load(); }
  double capture_cpu_seconds() const { return capture_cpu_s_.load(); }
  std::uint64_t sets_processed() const { return sets_processed_.load(); }
  // Every camera's input has ended (finite replays) and every set grouped
  // from it has been processed: nothing more will come (hullcapd --offline
  // stops then).
  bool input_finished() const { return input_finished_.load(); }
  // Frame sets the capture thread grouped and queued (processed or dropped).
  std::uint64_t sets_captured() const { return ring_.published(); }
  // Test hook: called by the processing thread after each processed set
  // with its reference timestamp (no allocation expected from it).
  void set_on_processed(void (*fn)(void* user, const FrameSet& set, const body::Pose& pose, bool valid), void* user) {
    on_processed_ = fn;
    on_processed_user_ = user;
  }
  // Test hook: called by the processing thread for each set it learns the
  // background from (a replay of the box's inputs needs them).
  void set_on_learned(void (*fn)(void* user, const FrameSet& set), void* user) {
    on_learned_ = fn;
    on_learned_user_ = user;
  }

 private:
  void capture_loop();
  void processing_loop();
  void recorder_loop();
  void process_set(const FrameSet& set);
  // Performer calibration steps (processing thread).
  void performer_step(bool person_in_view, std::uint32_t usable);
  void estimate_performer();  // the worker thread's body
  void transition(BoxState to, const char* why);
  void fault(const char* why);
  void send_event(can::EventCode code, std::uint8_t arg, std::uint32_t detail);
  // Events asked for by other threads (console), sent by the processing
  // thread (the only one writing to the bus while it runs) or by stop().
  void send_pending_events();
  void send_heartbeat(std::int64_t now_ns);
  void update_second_stats(std::int64_t now_ns);
  void apply_thread_policy(int cpu, int priority, const char* name);
  can::TrackingState tracking_state_for(BoxState s) const;

  PipelineConfig config_;
  Rig rig_;
  hal::CanBus* bus_ = nullptr;
  std::vector<std::unique_ptr<hal::CameraSource>> cameras_;
  int camera_count_ = 0;
  bool calibration_ok_ = false;

  FrameSetRing ring_;
  FrameGrouper grouper_;
  // Capture -> processing wake-up: an eventfd the processing thread poll()s
  // (a kernel wait queue: a SCHED_FIFO waiter runs at once when written).
  int sets_ready_fd_ = -1;
  void signal_sets_ready();

  // Processing stages (sized in init).
  std::vector<BackgroundModel> backgrounds_;
  std::vector<Image<std::uint8_t>> masks_;
  std::array<ConstMaskView, kMaxCameras> mask_views_{};
  Carver carver_;
  VoxelSet voxels_;
  fit::PostureTracker tracker_;
  fit::FitConfig fit_config_;  // the tracker's (the calibration re-fits with it)

  // Performer calibration: asked by the console, collected and applied by
  // the processing thread, estimated by the worker.
  std::atomic<int> calibration_requested_{0};          // sets asked for, 0: none pending
  std::atomic<bool> performer_change_pending_{false};  // set_performer() -> processing thread
  PerformerCalibration calibration_phase_ = PerformerCalibration::kIdle;  // processing thread
  std::atomic<bool> calibration_busy_{false};          // collecting or estimating
  int calibration_wanted_ = 0;
  int calibration_collected_ = 0;  // sets the last estimate was made from
  int calibration_waited_ = 0;     // sets seen while collecting
  std::vector<std::vector<Eigen::Vector3f>> calibration_voxels_;
  std::vector<std::vector<Image<std::uint8_t>>> calibration_masks_;
  std::uint32_t calibration_cameras_ = 0;  // cameras usable in every collected set
  std::thread calibration_thread_;
  std::atomic<bool> calibration_finished_{false};  // worker -> processing thread
  mutable std::mutex performer_mutex_;             // the fields below
  fit::PerformerBuild pending_performer_;          // set_performer()'s
  bool estimate_ok_ = false, have_estimate_ = false;
  fit::ShapeEstimate estimate_;
  std::string estimate_error_;
  double estimate_seconds_ = 0;
  std::int64_t last_fit_reference_ns_ = 0;  // the last set given to the tracker (prediction by elapsed frames)
  std::int64_t period_ns_ = 40'000'000;
  body::Pose pose_ = body::Pose::Zero();
  std::array<can::CanFrame, can::kMaxGroupFrames> frames_{};
  // can.output_divider / can.sync_trigger: which poses go on the bus.
  can::OutputGate output_gate_{can::ProtocolConfig{}};
  std::uint8_t frame_counter_ = 0;
  int learned_sets_ = 0;
  bool tracking_lost_ = false;
  bool have_tracked_ = false;  // a valid pose since the tracker was last reset
  int sets_without_cameras_ = 0;

  // Camera health, shared between threads.
  std::array<std::atomic<hal::CameraState>, kMaxCameras> camera_state_{};
  // Per camera: stalled (streaming, but no frames for camera_stall_ms), as
  // the capture thread sees it, and as last reported on CAN.
  std::array<std::atomic<bool>, kMaxCameras> camera_stalled_{};
  std::array<bool, kMaxCameras> stalled_{};
  hal::BusState last_bus_state_ = hal::BusState::kActive;
  std::array<std::atomic<bool>, kMaxCameras> camera_event_pending_{};
  std::uint32_t reported_ok_mask_ = 0;

  // Threads and control.
  std::thread capture_thread_, processing_thread_, recorder_thread_;
  std::atomic<bool> running_{false};
  std::atomic<bool> stop_{false};
  std::atomic<bool> background_requested_{false};
  std::atomic<int> requested_learn_frames_{0};
  std::atomic<bool> inputs_ended_{false}, input_finished_{false};
  std::atomic<BoxState> state_{BoxState::kBoot};
  std::int64_t boot_ns_ = 0;

  // Recorder (privacy: off unless started).
  FrameSetRing record_ring_;
  std::counting_semaphore<1 << 20> record_ready_{0};
  std::atomic<bool> recording_{false};
  std::atomic<std::uint64_t> recorded_sets_{0}, record_dropped_{0};
  // Sets handed to the recorder (written + dropped = pushed when drained),
  // and the processing thread inside its hand-over (record_stop() waits it out).
  std::atomic<std::uint64_t> record_pushed_{0};
  std::atomic<bool> record_pushing_{false};
  std::uint64_t recorded_at_start_ = 0;
  std::atomic<std::uint64_t> last_recording_sets_{0};
  std::atomic<bool> record_started_pending_{false}, record_stopped_pending_{false};
  std::atomic<std::uint32_t> record_stopped_count_{0};
  std::array<char, 160> record_dir_{};
  std::uint64_t record_frame_ = 0;

  // Statistics.
  static constexpr int kWindow = 256;
  mutable std::mutex status_mutex_;
  PipelineStatus status_;
  std::array<float, kWindow> latency_window_{};
  std::array<float, kWindow> processing_window_{};
  int window_count_ = 0, window_pos_ = 0;
  std::vector<float> latency_log_;
  std::vector<SetTrace> trace_;
  std::int64_t previous_turn_done_ns_ = 0;
  std::int64_t wait_started_ns_ = 0, woke_ns_ = 0;
  std::int64_t turn_steal_ticks_ = 0;  // steal at the start of the turn (trace only)
  int proc_stat_fd_ = -1;
  int schedstat_fd_ = -1;  // processing thread's /proc/thread-self/schedstat (trace only)
  std::atomic<std::uint64_t> sets_processed_{0};
  std::atomic<double> processing_cpu_s_{0}, capture_cpu_s_{0};
  std::int64_t last_second_ns_ = 0;
  std::uint64_t last_second_sets_ = 0;
  double last_second_cpu_ = 0;
  std::int64_t last_heartbeat_ns_ = 0;
  std::uint64_t reported_drops_ = 0;
  std::int64_t last_overrun_event_ns_ = 0;
  std::array<char, 160> fault_reason_{};

  void (*on_processed_)(void*, const FrameSet&, const body::Pose&, bool) = nullptr;
  void* on_processed_user_ = nullptr;
  void (*on_learned_)(void*, const FrameSet&) = nullptr;
  void* on_learned_user_ = nullptr;
};

}  // namespace hullcap::fw
