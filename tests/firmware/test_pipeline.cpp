// The firmware pipeline on the simulated board, end to end: virtual studio
// cameras -> Pipeline (capture + processing threads) -> candump log ->
// decoded with the protocol's GroupDecoder -> compared with ground truth.
// Plus: a camera lost and restored mid-run, a frame set with a missing
// camera, missing/corrupt calibration, and the allocation count.
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "hullcap/core/body_model.hpp"
#include "hullcap/core/can_protocol.hpp"
#include "hullcap/hal/can_bus.hpp"
#include "hullcap/hal/clock.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/virtual_camera.hpp"
#include "box_console.hpp"
#include "log.hpp"
#include "pipeline.hpp"

using namespace hullcap;

namespace {

// One rendering for the whole file (rendering is start-up work, not the box's).
std::shared_ptr<sim::VirtualFeed> shared_feed(double speed) {
  static std::shared_ptr<sim::VirtualFeed> feeds[2];
  int slot = speed > 1 ? 1 : 0;
  if (!feeds[slot]) {
    sim::VirtualFeedOptions o;
    o.shared_dir = HULLCAP_SHARED_DIR;
    o.rig_path = std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig";
    o.empty_frames = 20;
    o.max_motion_frames = 24;  // about half the walk, forth and back: less rendering per test process
    // Measurement aid (docs/firmware.md): HULLCAP_E2E_MOTION_FRAMES=72 the whole walk.
    if (const char* m = std::getenv("HULLCAP_E2E_MOTION_FRAMES")) o.max_motion_frames = std::max(2, std::atoi(m));
    o.speed = speed;
    auto feed = std::make_shared<sim::VirtualFeed>();
    auto st = feed->init(o);
    if (!st.ok()) FAIL(st.error().text());
    feeds[slot] = feed;
  }
  // The feed's clock runs from the first test on: a later test's box would
  // learn walk frames as background (the performer partly invisible, the
  // volume a fragment). The room is emptied for its boot and learning as
  // the feed's first frames are for the first test's.
  if (feeds[slot]->clock_started())
    feeds[slot]->show_empty(std::uint64_t(feeds[slot]->frame_at(hal::monotonic_ns()) + 1), 30);
  else
    feeds[slot]->show_empty(0, 0);
  feeds[slot]->set_unplugged(0, false);
  for (int k = 0; k < feeds[slot]->camera_count(); ++k) {
    feeds[slot]->set_unplugged(k, false);
    feeds[slot]->skip_frames(k, 0, 0);
  }
  sim::register_virtual_camera_backend(feeds[slot]);
  return feeds[slot];
}

fw::PipelineConfig sim_config(const sim::VirtualFeed& feed) {
  fw::PipelineConfig c;
  for (int k = 0; k < feed.camera_count(); ++k) c.cameras.push_back("virtual:" + std::to_string(k));
  c.fps = feed.fps();
  c.learn_frames = 15;  // of the 20 empty frames: a margin for a late first set
  c.voxel_mm = 40;
  c.fit_mode = fit::FitMode::kObe;
  // Deep queues: this shared 2-core machine runs many jobs at once; a test
  // must not depend on processing keeping up (the benchmark measures that).
  c.ring_depth = 40;
  c.skip_stale_sets = false;  // and every queued set processed, in order
  c.camera_buffers = 16;
  // Measurement aid (docs/firmware.md): HULLCAP_E2E_INIT_ITERATIONS=0 the one-frame search.
  if (const char* m = std::getenv("HULLCAP_E2E_INIT_ITERATIONS")) c.fit_init_iterations_per_frame = std::max(0, std::atoi(m));
  return c;
}

std::string tmp(const std::string& name) { return std::string(HULLCAP_TEST_TMP) + "/" + name; }

// Mean distance between corresponding mesh vertices (the paper's posture error), mm.
struct PostureError {
  body::BodyShape shape = body::default_body_shape();
  std::unique_ptr<body::BodyMesh> mesh = std::make_unique<body::BodyMesh>();
  std::vector<Eigen::Vector3d> a, b;
  PostureError() {
    body::build_mesh(shape, *mesh);
    a.resize(std::size_t(mesh->vertex_count));
    b.resize(std::size_t(mesh->vertex_count));
  }
  double operator()(const body::Pose& truth, const body::Pose& got) {
    body::Skeleton sa, sb;
    body::forward_kinematics(shape, truth, sa);
    body::forward_kinematics(shape, got, sb);
    body::pose_mesh(*mesh, sa, a);
    body::pose_mesh(*mesh, sb, b);
    double sum = 0;
    for (std::size_t i = 0; i < a.size(); ++i) sum += (a[i] - b[i]).norm();
    return 1000.0 * sum / double(a.size());
  }
};

struct DecodedRun {
  std::vector<can::DecodedGroup> groups;
  std::vector<can::Event> events;
  std::vector<can::Heartbeat> heartbeat_frames;
  long events_camera_fault = 0, events_camera_restored = 0, events_state = 0, heartbeats = 0;
  std::vector<can::TrackingState> states;
};

DecodedRun decode_log(const std::string& path) {
  DecodedRun r;
  auto frames = hal::read_candump_log(path);
  REQUIRE(frames.ok());
  can::ProtocolConfig pc;
  can::GroupDecoder dec(pc);
  for (const auto& f : *frames) {
    if (can::classify(pc, f) == can::MessageKind::kEvent) {
      auto ev = can::decode_event(f);
      REQUIRE(ev.ok());
      r.events.push_back(*ev);
      if (ev->code == can::EventCode::kCameraFault) ++r.events_camera_fault;
      if (ev->code == can::EventCode::kCameraRestored) ++r.events_camera_restored;
      if (ev->code == can::EventCode::kStateChange) ++r.events_state;
    }
    if (can::classify(pc, f) == can::MessageKind::kHeartbeat) {
      ++r.heartbeats;
      auto hb = can::decode_heartbeat(f);
      REQUIRE(hb.ok());
      r.heartbeat_frames.push_back(*hb);
    }
    if (dec.feed(f)) {
      r.groups.push_back(dec.group());
      r.states.push_back(dec.group().status.state);
    }
  }
  return r;
}

// Frame number of a status timestamp (u32, 100 us ticks of the set's capture time).
std::int64_t frame_of(const sim::VirtualFeed& feed, std::uint32_t ticks) {
  std::uint32_t start_ticks = std::uint32_t(std::uint64_t(feed.start_ns() / 100000));
  std::uint32_t d = ticks - start_ticks;
  return std::llround(double(d) * 1e5 / double(feed.period_ns()));
}

}  // namespace

namespace {
// What the pipeline computed, recorded by its processing thread (fixed arrays):
// the pose of every processed set, and which camera frames (sequence numbers =
// the virtual feed's frame numbers) each learned and each processed set held.
struct Computed {
  static constexpr int kMax = 1024;
  std::array<std::int64_t, kMax> reference_ns{};
  std::array<body::Pose, kMax> pose;
  std::array<bool, kMax> valid{};
  std::array<std::array<std::uint32_t, fw::kMaxCameras>, kMax> sequence{};
  std::array<std::uint32_t, kMax> present{};
  std::atomic<int> count{0};
  std::array<std::array<std::uint32_t, fw::kMaxCameras>, 256> learned_sequence{};
  std::array<std::uint32_t, 256> learned_present{};
  std::atomic<int> learned{0};
};
void record_computed(void* user, const fw::FrameSet& set, const body::Pose& pose, bool valid) {
  auto* c = static_cast<Computed*>(user);
  int i = c->count.load();
  if (i >= Computed::kMax) return;
  c->reference_ns[std::size_t(i)] = set.reference_ns;
  c->pose[std::size_t(i)] = pose;
  c->valid[std::size_t(i)] = valid;
  c->sequence[std::size_t(i)] = set.sequence;
  c->present[std::size_t(i)] = set.present_mask;
  c->count.store(i + 1);
}
void record_learned(void* user, const fw::FrameSet& set) {
  auto* c = static_cast<Computed*>(user);
  int i = c->learned.load();
  if (i >= int(c->learned_sequence.size())) return;
  c->learned_sequence[std::size_t(i)] = set.sequence;
  c->learned_present[std::size_t(i)] = set.present_mask;
  c->learned.store(i + 1);
}

// The box's stages run offline, outside the firmware (no threads, no ring,
// no CAN): core's BackgroundModel, Carver and PostureTracker configured as
// Pipeline::init() configures them, fed with the virtual feed's frames by
// number. Used (1) to replay exactly the frames the box learned and
// processed (the result must be the box's, bit for bit: the firmware adds
// nothing), and (2) on the frames in eval's order (straight through, every
// frame), to separate the frame order / drops from everything else.
struct OfflineChain {
  const sim::VirtualFeed& feed;
  const fw::PipelineConfig& cfg;
  int cams;
  std::vector<BackgroundModel> bg;
  std::vector<Image<std::uint8_t>> masks;
  std::vector<ConstMaskView> views;
  Carver carver;
  VoxelSet voxels;
  fit::PostureTracker tracker;
  body::Pose pose = body::Pose::Zero();

  OfflineChain(const sim::VirtualFeed& f, const fw::PipelineConfig& c) : feed(f), cfg(c), cams(f.camera_count()) {
    CarveConfig cc;
    cc.voxel_size_m = cfg.voxel_mm / 1000.0;
    cc.surface_steps = cfg.fit_mode == fit::FitMode::kFull ? kFullModeSurfaceSteps : 0;
    REQUIRE(carver.init(feed.rig(), cc).ok());
    REQUIRE(voxels.init(carver.recommended_capacity()).ok());
    const fit::FitConfig fc = fw::box_fit_config(cfg, int(std::min<std::size_t>(carver.recommended_capacity(), 65536)));
    REQUIRE(tracker.init(body::default_body_shape(), fc).ok());
    if (cfg.fit_silhouettes) REQUIRE(tracker.set_cameras(feed.rig().cameras).ok());
    bg = std::vector<BackgroundModel>(std::size_t(cams));
    masks = std::vector<Image<std::uint8_t>>(std::size_t(cams));
    views.resize(std::size_t(cams));
    for (int k = 0; k < cams; ++k) {
      REQUIRE(bg[std::size_t(k)].init(feed.width(k), feed.height(k), cfg.background).ok());
      REQUIRE(use_floor_shadow_region(bg[std::size_t(k)], feed.rig().cameras[std::size_t(k)], feed.rig().active_volume,
                                      cfg.shadow_floor_margin_m)
                  .ok());
      bg[std::size_t(k)].begin_learning();
      masks[std::size_t(k)].reset(feed.width(k), feed.height(k), 0);
      views[std::size_t(k)] = ConstMaskView{masks[std::size_t(k)].data(), feed.width(k), feed.height(k), feed.width(k)};
    }
  }
  YuyvView frame(int k, std::uint64_t n) const {
    return {feed.pixels(k, n), feed.width(k), feed.height(k), std::ptrdiff_t(feed.width(k)) * 2};
  }
  void learn(int k, std::uint64_t n) { REQUIRE(bg[std::size_t(k)].learn(frame(k, n)).ok()); }
  void finish() {
    for (auto& b : bg)
      if (b.learned_frames() > 0) REQUIRE(b.finish_learning().ok());
    tracker.reset();
  }
  std::int64_t last_fit_frame = -1;
  // One set: camera k shows frame sequence[k] when bit k of present is set.
  bool process(const std::array<std::uint32_t, fw::kMaxCameras>& sequence, std::uint32_t present) {
    std::uint32_t usable = 0;
    for (int k = 0; k < cams; ++k) {
      if (!((present >> k) & 1u) || !bg[std::size_t(k)].ready()) continue;
      SilhouetteStats st;
      if (bg[std::size_t(k)].classify(frame(k, sequence[std::size_t(k)]), masks[std::size_t(k)].view(), &st).ok())
        usable |= 1u << k;
    }
    if (__builtin_popcount(usable) < std::max(2, cfg.min_cameras)) return false;
    CarveStats cs;
    if (!carver.carve(std::span<const ConstMaskView>(views.data(), views.size()), usable, voxels, &cs).ok() ||
        voxels.size() == 0)
      return false;
    fit::FitReport report;
    fit::FitInput input;
    input.voxels = voxels.points();
    if (cfg.fit_silhouettes) {
      input.masks = std::span<const ConstMaskView>(views.data(), views.size());
      input.cameras = usable;
    }
    // As the box: the prediction by elapsed frames (the set's frame number
    // is its timestamp in frame periods: the sim's cameras are synchronous).
    int first = 0;
    while (first < cams && !((present >> first) & 1u)) ++first;
    const std::int64_t n = std::int64_t(sequence[std::size_t(first)]);
    if (last_fit_frame >= 0) tracker.set_frame_step(fw::frame_step(last_fit_frame, n, 1));
    last_fit_frame = n;
    return tracker.track(input, pose, report).ok() && !report.lost && !report.searching;
  }
};

}  // namespace

TEST_CASE("sim board end to end: studio cameras -> pipeline -> CAN log -> decoded, the same poses, near the truth") {
  auto feed = shared_feed(1.0);
  const std::string log = tmp("fw_e2e.log");
  auto bus = hal::open_candump_log(log, "can0", true);
  REQUIRE(bus.ok());
  auto computed = std::make_unique<Computed>();
  fw::Pipeline box;
  REQUIRE(box.init(sim_config(*feed), bus->get(), &feed->rig()).ok());
  box.set_on_processed(&record_computed, computed.get());
  box.set_on_learned(&record_learned, computed.get());
  REQUIRE(box.start().ok());
  // 15 empty sets for the background, then about 3 s of walking.
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
  std::uint64_t want_sets = 100;
  if (const char* m = std::getenv("HULLCAP_E2E_SETS")) want_sets = std::uint64_t(std::max(40, std::atoi(m)));
  const std::int64_t until_long = until + std::int64_t(double(want_sets) * 0.08e9);
  while (hal::monotonic_ns() < until_long && box.sets_processed() < want_sets) hal::sleep_for_ns(20'000'000);
  CHECK(box.state() == fw::BoxState::kTracking);
  box.stop();
  CHECK(box.state() == fw::BoxState::kStopped);

  DecodedRun run = decode_log(log);
  REQUIRE(run.groups.size() >= 40);
  CHECK(run.heartbeats >= 2);
  CHECK(run.events_state >= 3);  // load-configuration, learn-background, tracking, stopped
  // Every transition on CAN, in order: arg = the new CAN tracking state,
  // detail = the box state it left.
  {
    std::vector<std::pair<int, std::uint32_t>> changes;
    for (const auto& ev : run.events)
      if (ev.code == can::EventCode::kStateChange) changes.emplace_back(int(ev.arg), ev.detail);
    REQUIRE(changes.size() == 4);
    CHECK(changes[0] == std::make_pair(int(can::TrackingState::kBoot), std::uint32_t(fw::BoxState::kBoot)));
    CHECK(changes[1] ==
          std::make_pair(int(can::TrackingState::kLearningBackground), std::uint32_t(fw::BoxState::kLoadConfiguration)));
    CHECK(changes[2] == std::make_pair(int(can::TrackingState::kTracking), std::uint32_t(fw::BoxState::kLearnBackground)));
    CHECK(changes[3] == std::make_pair(int(can::TrackingState::kBoot), std::uint32_t(fw::BoxState::kTracking)));  // -> stopped
  }
  // 1. The CAN log carries exactly what the pipeline computed (within the
  //    bus quantization: 0.01 deg, 1 mm), matched by the status timestamp.
  int matched = 0, same = 0, misaligned = 0;
  for (const auto& g : run.groups) {
    for (int i = 0; i < computed->count.load(); ++i) {
      if (std::uint32_t(std::uint64_t(computed->reference_ns[std::size_t(i)] / 1000) / 100) != g.status.timestamp_ticks)
        continue;
      ++matched;
      // The ground-truth frame found from the CAN timestamp is the frame the
      // cameras delivered in that set (frame / truth alignment).
      if (frame_of(*feed, g.status.timestamp_ticks) != std::int64_t(computed->sequence[std::size_t(i)][0])) ++misaligned;
      bool ok = true;
      for (int d = 0; d < body::kDofs; ++d) {
        double got = g.pose[d], want = computed->pose[std::size_t(i)][d];
        if (!computed->valid[std::size_t(i)]) {
          ok = ok && std::isnan(got);
          continue;
        }
        double tol = body::kDofTable[std::size_t(d)].unit == body::DofUnit::kMetre ? 0.0006 : 0.0001;
        ok = ok && std::abs(got - want) <= tol;
      }
      if (ok) ++same;
      break;
    }
  }
  CHECK(matched >= int(run.groups.size()) - 2);
  CHECK(same == matched);
  CHECK(misaligned == 0);
  // 2. Against the studio's ground truth.
  PostureError error;
  std::vector<double> errors, root_errors, first_pass, forward, backward;
  const std::int64_t motion_frames = std::min<std::int64_t>(std::int64_t(feed->motion().poses.size()),
                                                            feed->options().max_motion_frames);
  for (const auto& g : run.groups) {
    std::int64_t n = frame_of(*feed, g.status.timestamp_ticks);
    int p = feed->pose_index(std::uint64_t(std::max<std::int64_t>(n, 0)));
    if (p < 0) continue;  // the last empty-room frames after learning: no truth to compare
    if (!std::isfinite(g.pose[0])) continue;
    const body::Pose& truth = feed->motion().poses[std::size_t(p)];
    errors.push_back(error(truth, g.pose));
    // Which pass of the forth-and-back loop: the first forward pass shows
    // the frames in eval's order; the backward passes play the walk reversed.
    const std::int64_t k = n - feed->options().empty_frames, period = 2 * motion_frames - 2;
    if (k < motion_frames) first_pass.push_back(errors.back());
    ((k % period) < motion_frames ? forward : backward).push_back(errors.back());
    root_errors.push_back(1000.0 * (g.pose.head<3>() - truth.head<3>()).norm());
  }
  REQUIRE(errors.size() >= 20);
  double mean = 0, root = 0;
  for (double e : errors) mean += e;
  for (double e : root_errors) root += e;
  mean /= double(errors.size());
  root /= double(root_errors.size());
  std::printf("e2e: %zu groups decoded, %zu with a pose: mean posture error %.1f mm, root position error %.1f mm "
              "(obe, 40 mm voxels; goal 20 mm)\n",
              run.groups.size(), errors.size(), mean, root);
  auto mean_of = [](const std::vector<double>& v) {
    double m = 0;
    for (double e : v) m += e;
    return v.empty() ? 0.0 : m / double(v.size());
  };
  std::printf("e2e: by pass: first forward pass %.1f mm (%zu poses), all forward passes %.1f mm (%zu), backward "
              "passes %.1f mm (%zu)\n",
              mean_of(first_pass), first_pass.size(), mean_of(forward), forward.size(), mean_of(backward),
              backward.size());
  // 3. The firmware adds no error of its own: the box's stages run offline
  //    on exactly the frames the box learned and processed, in its order,
  //    give the box's poses bit for bit.
  const fw::PipelineConfig cfg = sim_config(*feed);
  OfflineChain replay(*feed, cfg);
  for (int i = 0; i < computed->learned.load(); ++i)
    for (int k = 0; k < feed->camera_count(); ++k)
      if ((computed->learned_present[std::size_t(i)] >> k) & 1u) replay.learn(k, computed->learned_sequence[std::size_t(i)][std::size_t(k)]);
  replay.finish();
  double worst_difference = 0;
  int replay_valid_mismatch = 0;
  for (int i = 0; i < computed->count.load(); ++i) {
    const bool valid = replay.process(computed->sequence[std::size_t(i)], computed->present[std::size_t(i)]);
    if (valid != computed->valid[std::size_t(i)]) ++replay_valid_mismatch;
    worst_difference = std::max(worst_difference, (replay.pose - computed->pose[std::size_t(i)]).cwiseAbs().maxCoeff());
  }
  std::printf("e2e: offline replay of the %d learned and %d processed sets: largest DOF difference from the box %.3g, "
              "%d validity mismatches\n",
              computed->learned.load(), computed->count.load(), worst_difference, replay_valid_mismatch);
  CHECK(replay_valid_mismatch == 0);
  CHECK(worst_difference == 0.0);
  // 4. The same stages on the same rendered frames in eval's order (each
  //    motion frame once, straight through, nothing dropped), background
  //    from the same number of empty frames: what the fitting alone gives
  //    on these frames. The difference to (2) is the frame order and drops.
  fw::PipelineConfig straight_cfg = cfg;
  straight_cfg.fit_init_iterations_per_frame = 0;  // and eval's one-frame search
  OfflineChain straight(*feed, straight_cfg);
  for (int n = 0; n < cfg.learn_frames; ++n)
    for (int k = 0; k < feed->camera_count(); ++k) straight.learn(k, std::uint64_t(n));
  straight.finish();
  std::vector<double> straight_errors;
  const std::uint64_t first_motion = std::uint64_t(feed->options().empty_frames);
  for (int p = 0; p < int(motion_frames); ++p) {
    std::array<std::uint32_t, fw::kMaxCameras> seq{};
    seq.fill(std::uint32_t(first_motion + std::uint64_t(p)));
    REQUIRE(feed->pose_index(first_motion + std::uint64_t(p)) == p);
    straight.process(seq, (1u << feed->camera_count()) - 1u);
    straight_errors.push_back(error(feed->motion().poses[std::size_t(p)], straight.pose));
  }
  double straight_mean = 0;
  for (double e : straight_errors) straight_mean += e;
  straight_mean /= double(std::max<std::size_t>(1, straight_errors.size()));
  std::printf("e2e: the same stages offline on motion frames 0..%zu straight through (eval's order): mean posture "
              "error %.1f mm (the box, forth and back with its drops: %.1f mm)\n",
              straight_errors.size() - 1, straight_mean, mean);
  // The box finds and follows the person, within the obe accuracy goal
  // (issue 5: 20 mm mean posture error; 15.0 mm measured 2026-12-12 with the
  // fit's silhouette term).
  CHECK(root <= 150.0);
  CHECK(mean <= 20.0);
}

TEST_CASE("a clean stop is a clean shutdown on CAN (tracking state boot, node stopped), never a fault") {
  auto feed = shared_feed(1.0);
  const std::string log = tmp("fw_clean_stop.log");
  auto bus = hal::open_candump_log(log, "can0", true);
  REQUIRE(bus.ok());
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.ring_depth = 2;
  cfg.skip_stale_sets = true;
  fw::Pipeline box;
  REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  // Until it tracks and has sent a few poses (progress, not the clock).
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(60e9);
  while (hal::monotonic_ns() < until && box.state() != fw::BoxState::kTracking) hal::sleep_for_ns(10'000'000);
  REQUIRE(box.state() == fw::BoxState::kTracking);
  const std::uint64_t at = box.sets_processed();
  while (hal::monotonic_ns() < until && box.sets_processed() < at + 3) hal::sleep_for_ns(10'000'000);
  box.stop();  // what SIGTERM, --seconds and the console's restart do
  CHECK(box.state() == fw::BoxState::kStopped);
  fw::PipelineStatus s;
  box.snapshot(s);
  CHECK(s.tracking_state == can::TrackingState::kBoot);

  DecodedRun run = decode_log(log);
  std::vector<can::Event> changes;
  for (const auto& ev : run.events)
    if (ev.code == can::EventCode::kStateChange) changes.push_back(ev);
  REQUIRE(!changes.empty());
  for (const auto& ev : changes) CHECK(ev.arg != std::uint8_t(can::TrackingState::kFault));
  CHECK(changes.back().arg == std::uint8_t(can::TrackingState::kBoot));
  CHECK(changes.back().detail == std::uint32_t(fw::BoxState::kTracking));
  REQUIRE(!run.heartbeat_frames.empty());
  CHECK(run.heartbeat_frames.back().node_state == can::NodeState::kStopped);
  CHECK(run.heartbeat_frames.back().tracking_state == can::TrackingState::kBoot);
  // Only the last heartbeat says stopped.
  for (std::size_t i = 0; i + 1 < run.heartbeat_frames.size(); ++i)
    CHECK(run.heartbeat_frames[i].node_state != can::NodeState::kStopped);
}

TEST_CASE("budgeted person search (fit.init_iterations_per_frame): INITIALIZING without a pose over several sets, then tracking") {
  auto feed = shared_feed(1.0);
  const std::string log = tmp("fw_budgeted_init.log");
  auto bus = hal::open_candump_log(log, "can0", true);
  REQUIRE(bus.ok());
  fw::PipelineConfig cfg = sim_config(*feed);  // deep ring, every set in order
  cfg.fit_init_iterations_per_frame = 100;     // the whole search takes ~1000 iterations here (about 11 sets)
  fw::Pipeline box;
  REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  bool saw_searching = false;
  fw::PipelineStatus s;
  std::string text;
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(90e9);
  while (hal::monotonic_ns() < until && box.sets_processed() < 80) {  // the empty room's sets first
    box.snapshot(s);
    if (s.searching && !saw_searching) {
      saw_searching = true;
      text = fw::status_text(s, box) + fw::summary_line(s);
    }
    hal::sleep_for_ns(2'000'000);
  }
  box.snapshot(s);
  box.stop();
  DecodedRun run = decode_log(log);
  // Before the first pose: the search under way, state INITIALIZING, no
  // pose (after the empty-room sets the test feed shows first: LOST).
  std::size_t searching_groups = 0, first_pose = 0;
  while (first_pose < run.groups.size() && !std::isfinite(run.groups[first_pose].pose[0])) {
    if (run.groups[first_pose].status.state == can::TrackingState::kInitializing) ++searching_groups;
    ++first_pose;
  }
  std::size_t with_pose = 0, tracking = 0;
  for (const auto& g : run.groups) {
    if (std::isfinite(g.pose[0])) ++with_pose;
    if (g.status.state == can::TrackingState::kTracking) ++tracking;
  }
  // TrackingLost with voxels in the volume (detail = voxels; the empty
  // room's sets are reported with 0) before the person was first found.
  int lost_events = 0;
  for (const auto& ev : run.events)
    if (ev.code == can::EventCode::kTrackingLost && ev.detail > 0 && ev.frame_counter < first_pose) ++lost_events;
  std::printf("budgeted search: %zu groups while searching first (%llu searching sets in all), then %zu with a pose, "
              "%zu tracking; %d TrackingLost events\n",
              searching_groups, static_cast<unsigned long long>(s.searching_sets), with_pose, tracking, lost_events);
  CHECK(searching_groups >= 2);  // spread over several sets
  CHECK(s.searching_sets >= searching_groups);
  CHECK(saw_searching);
  CHECK(text.find("searching the person") != std::string::npos);
  CHECK(with_pose >= 30);        // and then the person is found and tracked
  CHECK(tracking >= 30);
  CHECK(lost_events == 0);       // the first search is not a loss
  CHECK(first_pose < run.groups.size());
}

TEST_CASE("a camera lost and restored mid-run: degraded on CAN, carving goes on, then tracking again") {
  auto feed = shared_feed(1.0);
  const std::string log = tmp("fw_lost.log");
  auto bus = hal::open_candump_log(log, "can0", true);
  REQUIRE(bus.ok());
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.reconnect_interval_ms = 100;
  cfg.ring_depth = 2;  // the default: processed sets are recent ones, so states follow the cameras
  fw::Pipeline box;
  REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  auto wait_sets = [&](std::uint64_t n) {
    const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
    while (hal::monotonic_ns() < until && box.sets_processed() < n) hal::sleep_for_ns(10'000'000);
  };
  wait_sets(30);
  CHECK(box.state() == fw::BoxState::kTracking);
  {  // the person found (the budgeted search takes a few dozen sets), then the fault
    const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
    fw::PipelineStatus st;
    do {
      hal::sleep_for_ns(10'000'000);
      box.snapshot(st);
    } while (hal::monotonic_ns() < until && !st.pose_valid);
  }
  feed->set_unplugged(3, true);
  std::uint64_t at_unplug = box.sets_processed();
  wait_sets(at_unplug + 20);
  CHECK(box.state() == fw::BoxState::kDegraded);
  fw::PipelineStatus mid;
  box.snapshot(mid);
  CHECK((mid.cameras_ok & (1u << 3)) == 0);
  feed->set_unplugged(3, false);
  std::uint64_t at_plug = box.sets_processed();
  wait_sets(at_plug + 25);
  fw::PipelineStatus end;
  box.snapshot(end);
  box.stop();
  CHECK(end.state == fw::BoxState::kTracking);
  CHECK((end.cameras_ok & 0b1000) != 0);  // camera 3 is used again
  CHECK(end.cameras[3].state == hal::CameraState::kStreaming);
  CHECK(end.cameras[3].lost_events == 1);
  CHECK(end.cameras[3].reconnects == 1);

  DecodedRun run = decode_log(log);
  CHECK(run.events_camera_fault == 1);
  CHECK(run.events_camera_restored == 1);
  bool saw_degraded = false, tracking_after = false;
  int degraded_poses = 0;
  for (std::size_t i = 0; i < run.groups.size(); ++i) {
    if (run.groups[i].status.state == can::TrackingState::kDegraded) {
      saw_degraded = true;
      if (std::isfinite(run.groups[i].pose[0])) ++degraded_poses;  // carved and fitted with four cameras
      CHECK((run.groups[i].status.cameras_ok & 0b1000) == 0);  // camera 3 is not in the mask
    }
    if (saw_degraded && run.groups[i].status.state != can::TrackingState::kDegraded) tracking_after = true;
  }
  CHECK(saw_degraded);
  CHECK(degraded_poses > 0);
  CHECK(tracking_after);
}

TEST_CASE("a camera lost at requeue (removed between DQBUF and QBUF) is logged lost, left out, and reconnected") {
  auto feed = shared_feed(1.0);
  const std::string log_path = tmp("fw_lost_at_requeue.log");
  const int log_fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  REQUIRE(log_fd >= 0);
  fw::set_log_fd(log_fd);
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.reconnect_interval_ms = 100;
  fw::Pipeline box;
  REQUIRE(box.init(cfg, nullptr, &feed->rig()).ok());
  REQUIRE(box.start().ok());
  auto wait_until = [&](auto done) {
    const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
    fw::PipelineStatus st;
    do {
      hal::sleep_for_ns(10'000'000);
      box.snapshot(st);
    } while (hal::monotonic_ns() < until && !done(st));
    return st;
  };
  wait_until([](const fw::PipelineStatus& st) { return st.cameras[3].frames > 20; });
  feed->unplug_after_next_frame(3);
  fw::PipelineStatus lost =
      wait_until([](const fw::PipelineStatus& st) { return st.cameras[3].state == hal::CameraState::kLost; });
  CHECK(lost.cameras[3].state == hal::CameraState::kLost);
  CHECK(lost.cameras[3].lost_events == 1);
  // Left out of the sets (not waited for): sets keep closing complete.
  const std::uint64_t incomplete_at_loss = lost.sets_incomplete;
  hal::sleep_for_ns(1'000'000'000);
  fw::PipelineStatus later;
  box.snapshot(later);
  CHECK(later.sets_incomplete - incomplete_at_loss <= 2);
  feed->set_unplugged(3, false);
  fw::PipelineStatus back =
      wait_until([](const fw::PipelineStatus& st) { return st.cameras[3].state == hal::CameraState::kStreaming; });
  box.stop();
  fw::set_log_fd(-1);
  ::close(log_fd);
  CHECK(back.cameras[3].reconnects == 1);
  auto read = hal::read_file(log_path);
  REQUIRE(read.ok());
  const std::string& text = *read;
  CHECK(text.find("virtual:3: lost (device lost: unplugged (simulated, at requeue))") != std::string::npos);
  CHECK(text.find("virtual:3: streaming again") != std::string::npos);
}

TEST_CASE("a frame set with a missing camera is closed after the wait, counted, and carved with the rest") {
  auto feed = shared_feed(1.0);
  fw::Pipeline box;
  REQUIRE(box.init(sim_config(*feed), nullptr, &feed->rig()).ok());
  REQUIRE(box.start().ok());
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
  while (hal::monotonic_ns() < until && box.sets_processed() < 25) hal::sleep_for_ns(10'000'000);
  // Camera 1 skips 3 frames 0.4 s ahead (far enough that a capture thread
  // running late on a loaded machine has not passed them yet).
  std::int64_t n = feed->frame_at(hal::monotonic_ns()) + 10;
  feed->skip_frames(1, std::uint64_t(n), 3);
  std::uint64_t before = box.sets_processed();
  while (hal::monotonic_ns() < until && box.sets_processed() < before + 25) hal::sleep_for_ns(10'000'000);
  fw::PipelineStatus s;
  box.snapshot(s);
  box.stop();
  feed->skip_frames(1, 0, 0);
  CHECK(s.cameras[1].missing >= 3);
  CHECK(s.sets_incomplete >= 3);
  // The skipped frames are camera 1's: on a loaded machine another camera
  // may miss a set of its own (a capture thread late), but not these three.
  INFO("camera 0 missing " << s.cameras[0].missing << ", camera 1 missing " << s.cameras[1].missing);
  CHECK(s.cameras[1].missing >= s.cameras[0].missing + 3);
  CHECK(s.state == fw::BoxState::kTracking);  // a missing frame is not a lost camera
}

TEST_CASE("missing or corrupt calibration: a clear fault state, not a crash") {
  auto feed = shared_feed(1.0);
  fw::PipelineConfig cfg = sim_config(*feed);
  SECTION("missing file") {
    cfg.calibration_path = tmp("no-such-rig.rig");
    fw::Pipeline box;
    Status st = box.init(cfg, nullptr, nullptr);
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().text().find("no-such-rig.rig") != std::string::npos);
    CHECK(box.state() == fw::BoxState::kFault);
    REQUIRE(box.start().ok());  // the box stays up in its fault state
    hal::sleep_for_ns(100'000'000);
    fw::PipelineStatus s;
    box.snapshot(s);
    box.stop();
    CHECK(s.state == fw::BoxState::kFault);
    CHECK(std::string(s.fault_reason.data()).find("no-such-rig.rig") != std::string::npos);
  }
  SECTION("corrupt file") {
    const std::string path = tmp("corrupt.rig");
    auto text = hal::read_file(std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig");
    REQUIRE(text.ok());
    std::string bad = text->substr(0, text->size() / 2) + "\nfx = banana\n";
    REQUIRE(hal::write_file_atomic(path, bad).ok());
    cfg.calibration_path = path;
    fw::Pipeline box;
    Status st = box.init(cfg, nullptr, nullptr);
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().text().find("corrupt.rig") != std::string::npos);
    CHECK(box.state() == fw::BoxState::kFault);
  }
  SECTION("calibration for another number of cameras") {
    Rig rig = feed->rig();
    rig.cameras.pop_back();
    fw::Pipeline box;
    Status st = box.init(cfg, nullptr, &rig);
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().reason.find("4 cameras") != std::string::npos);
    CHECK(box.state() == fw::BoxState::kFault);
  }
}

namespace {
struct AllocProbe {
  std::atomic<std::uint64_t> tracked{0};
  std::atomic<std::uint64_t> start_total{0};
  std::atomic<bool> started{false};
  std::uint64_t from = 0;
};
void on_set(void* user, const fw::FrameSet&, const body::Pose&, bool) {
  auto* p = static_cast<AllocProbe*>(user);
  std::uint64_t n = p->tracked.fetch_add(1) + 1;
  if (n == p->from) {
    p->start_total = alloc::total();
    p->started = true;
  }
}
}  // namespace

TEST_CASE("zero heap allocations in the steady state over 1000 frame sets (all threads of the process)") {
  REQUIRE(alloc::hooks_installed());
  auto feed = shared_feed(2.0);  // 50 fps: 1000 sets captured in about 20 s
  auto bus = hal::open_candump_log(tmp("fw_alloc.log"), "can0", true);
  REQUIRE(bus.ok());
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.ring_depth = 2;  // the default: under load the ring drops, and that path must not allocate either
  fw::Pipeline box;
  REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
  AllocProbe probe;
  probe.from = 20;  // after learning and the first tracked frames (initialisation)
  box.set_on_processed(&on_set, &probe);
  REQUIRE(box.start().ok());
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(90e9);
  while (hal::monotonic_ns() < until && !probe.started.load()) hal::sleep_for_ns(20'000'000);
  REQUIRE(probe.started.load());
  const std::uint64_t captured0 = box.sets_captured(), processed0 = box.sets_processed();
  // 1000 frame sets through capture, grouping and the ring, and at least 300
  // of them through silhouettes, carving, fitting and CAN (this machine is
  // shared: processing may drop sets; that path is counted too).
  while (hal::monotonic_ns() < until &&
         (box.sets_captured() < captured0 + 1000 || box.sets_processed() < processed0 + 300))
    hal::sleep_for_ns(20'000'000);
  const std::uint64_t end_total = alloc::total();
  const std::uint64_t captured = box.sets_captured() - captured0, processed = box.sets_processed() - processed0;
  box.stop();
  REQUIRE(captured >= 1000);
  REQUIRE(processed >= 300);
  std::uint64_t allocations = end_total - probe.start_total.load();
  std::printf("allocations over %llu captured / %llu processed frame sets (capture + processing + recorder threads): %llu\n",
              static_cast<unsigned long long>(captured), static_cast<unsigned long long>(processed),
              static_cast<unsigned long long>(allocations));
  CHECK(allocations == 0);
}

namespace {
// Reads what the box put on a socketpair bus: complete pose groups.
struct BusReader {
  can::ProtocolConfig pc;
  can::GroupDecoder decoder{pc};
  int groups = 0;
  void drain(hal::CanBus& bus, int timeout_ms) {
    can::CanFrame f;
    while (bus.receive(f, timeout_ms) > 0) {
      if (decoder.feed(f)) ++groups;
      timeout_ms = 0;
    }
  }
};
}  // namespace

TEST_CASE("CAN output rate: can.output_divider sends every n-th pose") {
  auto feed = shared_feed(1.0);
  auto pair = hal::open_socketpair({}, 1 << 20);
  REQUIRE(pair.ok());
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.can.output_divider = 3;
  fw::Pipeline box;
  REQUIRE(box.init(cfg, pair->a.get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  BusReader reader;
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
  while (hal::monotonic_ns() < until && box.sets_processed() < 60) reader.drain(*pair->b, 10);
  box.stop();
  reader.drain(*pair->b, 50);
  const auto processed = long(box.sets_processed());
  std::printf("divider 3: %ld sets processed, %d groups on the bus\n", processed, reader.groups);
  REQUIRE(processed >= 30);
  CHECK(reader.groups <= (processed + 2) / 3);
  CHECK(reader.groups >= processed / 3 - 2);
}

TEST_CASE("CAN output on SYNC: with can.sync_trigger a group goes out per SYNC frame, none without") {
  auto feed = shared_feed(1.0);
  auto pair = hal::open_socketpair({}, 1 << 20);
  REQUIRE(pair.ok());
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.can.sync_trigger = true;
  fw::Pipeline box;
  REQUIRE(box.init(cfg, pair->a.get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  BusReader reader;
  // Let it learn and track for a while with no SYNC on the bus.
  std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
  while (hal::monotonic_ns() < until && box.sets_processed() < 25) reader.drain(*pair->b, 10);
  const int without_sync = reader.groups;
  // Then ten SYNCs, each given time to be answered.
  can::CanFrame sync;
  sync.id = can::kDefaultSyncId;
  sync.len = 0;
  int sent = 0;
  for (int i = 0; i < 10; ++i) {
    if (pair->b->send(sync) == 1) ++sent;
    const std::uint64_t at = box.sets_processed();
    until = hal::monotonic_ns() + std::int64_t(10e9);
    while (hal::monotonic_ns() < until && box.sets_processed() < at + 3) reader.drain(*pair->b, 10);
  }
  box.stop();
  reader.drain(*pair->b, 50);
  std::printf("sync trigger: %d groups before any SYNC, %d SYNC sent, %d groups in all\n", without_sync, sent,
              reader.groups);
  CHECK(without_sync == 0);
  CHECK(sent == 10);
  CHECK(reader.groups == sent);
}

TEST_CASE("a camera that streams but delivers nothing (stalled) is treated as lost, then recovers") {
  auto feed = shared_feed(1.0);
  const std::string log = tmp("fw_stall.log");
  auto bus = hal::open_candump_log(log, "can0", true);
  REQUIRE(bus.ok());
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.ring_depth = 2;  // the default: processed sets are recent ones
  fw::Pipeline box;
  REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(60e9);
  while (hal::monotonic_ns() < until && box.sets_processed() < 25) hal::sleep_for_ns(10'000'000);
  REQUIRE(box.state() == fw::BoxState::kTracking);
  // Camera 2 keeps "streaming" but its next 50 frames (2 s) never arrive.
  std::int64_t n = feed->frame_at(hal::monotonic_ns()) + 2;
  feed->skip_frames(2, std::uint64_t(n), 50);
  bool saw_degraded = false;
  while (hal::monotonic_ns() < until && feed->frame_at(hal::monotonic_ns()) < n + 45) {
    if (box.state() == fw::BoxState::kDegraded) saw_degraded = true;
    hal::sleep_for_ns(10'000'000);
  }
  // Frames again: back to tracking.
  while (hal::monotonic_ns() < until && feed->frame_at(hal::monotonic_ns()) < n + 80) hal::sleep_for_ns(10'000'000);
  const fw::BoxState end = box.state();
  box.stop();
  feed->skip_frames(2, 0, 0);
  DecodedRun run = decode_log(log);
  CHECK(saw_degraded);
  CHECK(run.events_camera_fault >= 1);
  CHECK(run.events_camera_restored >= 1);
  CHECK(end == fw::BoxState::kTracking);
}

namespace {
int count_files(const std::string& dir) {
  int n = 0;
  for (int k = 0; k < 8; ++k) {
    for (int i = 0; i < 2000; ++i) {
      char path[512];
      std::snprintf(path, sizeof path, "%s/cam%d/%06d.yuyv", dir.c_str(), k, i);
      if (!hal::read_file(path).ok()) break;
      ++n;
    }
  }
  return n;
}
}  // namespace

TEST_CASE("privacy: nothing is stored until record start, and the recording holds the camera frames, replayable") {
  auto feed = shared_feed(1.0);
  const std::string dir = tmp("fw_recording");
  (void)std::system(("rm -rf '" + dir + "'").c_str());
  const std::string log = tmp("fw_record.log");
  auto bus = hal::open_candump_log(log, "can0", true);
  REQUIRE(bus.ok());
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.ring_depth = 2;
  cfg.skip_stale_sets = true;
  fw::Pipeline box;
  REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  auto wait_sets = [&](std::uint64_t n) {
    const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
    while (hal::monotonic_ns() < until && box.sets_processed() < n) hal::sleep_for_ns(10'000'000);
  };
  wait_sets(10);
  fw::PipelineStatus s;
  box.snapshot(s);
  CHECK_FALSE(s.recording);
  CHECK(count_files(dir) == 0);
  CHECK_FALSE(hal::read_file(dir + "/recording.txt").ok());
  REQUIRE(box.record_start(dir).ok());
  CHECK_FALSE(box.record_start(dir).ok());  // already recording
  // Wait on the recorder's progress, not the clock: on a loaded machine the
  // recorder may get little CPU (its ring then drops sets, counted).
  {
    const std::int64_t until = hal::monotonic_ns() + std::int64_t(60e9);
    do {
      hal::sleep_for_ns(10'000'000);
      box.snapshot(s);
    } while (hal::monotonic_ns() < until && s.recorded_sets < 6);
  }
  CHECK(s.recording);
  CHECK(std::string(s.recording_dir.data()) == dir);
  REQUIRE(box.record_stop().ok());  // returns when the recorder has written what it was given
  CHECK_FALSE(box.record_stop().ok());
  const int files = count_files(dir);
  box.snapshot(s);
  CHECK(s.recorded_sets == box.last_recording_sets());
  std::uint64_t at = box.sets_processed();
  wait_sets(at + 10);  // tracking goes on; nothing more is stored
  box.snapshot(s);
  box.stop();
  CHECK_FALSE(s.recording);
  CHECK(files >= 5 * 5);
  CHECK(files % 5 == 0);
  CHECK(count_files(dir) == files);
  CHECK(s.recorded_sets == std::uint64_t(files / 5));
  // The stored frame is one of camera 0's real frames.
  auto first = hal::read_file(dir + "/cam0/000000.yuyv");
  REQUIRE(first.ok());
  REQUIRE(first->size() == std::size_t(feed->width(0)) * std::size_t(feed->height(0)) * 2);
  bool found = false;
  for (std::uint64_t n = 0; n < 20 + 24 && !found; ++n)
    found = std::memcmp(first->data(), feed->pixels(0, n), first->size()) == 0;
  CHECK(found);
  // The replay backend reads it back.
  auto cam = hal::open_camera("replay:" + dir + "?camera=0&rate=fast");
  REQUIRE(cam.ok());
  hal::CameraConfig cc;
  cc.width = feed->width(0);
  cc.height = feed->height(0);
  cc.fps = feed->fps();
  (void)(*cam)->validate(cc);
  REQUIRE((*cam)->init(cc).ok());
  REQUIRE((*cam)->start().ok());
  hal::CameraFrame f;
  REQUIRE((*cam)->dequeue(f, 1000) == 0);
  CHECK(std::memcmp(f.image.data, first->data(), first->size()) == 0);
  (*cam)->requeue(f);
  (*cam)->stop();
  // Recording started / stopped on CAN.
  DecodedRun run = decode_log(log);
  int started = 0, stopped = 0;
  for (const auto& ev : run.events) {
    if (ev.code == can::EventCode::kRecordingStarted) ++started;
    if (ev.code == can::EventCode::kRecordingStopped) {
      ++stopped;
      // Sent once the recorder has finished: exactly the sets on disk.
      CHECK(ev.detail == std::uint32_t(files / 5));
    }
  }
  CHECK(started == 1);
  CHECK(stopped == 1);
}

TEST_CASE("recording stopped while the recorder is behind: the event waits for it and counts every set written") {
  // The recorder is held up deterministically: camera 0's file of set 3 is
  // a named pipe, so the recorder blocks there until the test reads it.
  // The stop is asked for meanwhile; the RecordingStopped event (and
  // record_stop() itself) must wait for the recorder and count exactly the
  // sets that ended up on disk.
  auto feed = shared_feed(1.0);
  const std::string dir = tmp("fw_recording_behind");
  (void)std::system(("rm -rf '" + dir + "'").c_str());
  REQUIRE(hal::make_directories(dir + "/cam0").ok());
  const std::string fifo = dir + "/cam0/000003.yuyv";
  REQUIRE(::mkfifo(fifo.c_str(), 0600) == 0);
  const std::string log = tmp("fw_record_behind.log");
  auto bus = hal::open_candump_log(log, "can0", true);
  REQUIRE(bus.ok());
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.ring_depth = 2;
  cfg.skip_stale_sets = true;
  fw::Pipeline box;
  REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(60e9);
  while (hal::monotonic_ns() < until && box.state() != fw::BoxState::kTracking) hal::sleep_for_ns(10'000'000);
  REQUIRE(box.state() == fw::BoxState::kTracking);
  REQUIRE(box.record_start(dir).ok());
  // Until the recorder is stuck at set 3 with more sets handed to it.
  fw::PipelineStatus s;
  const std::uint64_t at = box.sets_processed();
  do {
    hal::sleep_for_ns(10'000'000);
    box.snapshot(s);
  } while (hal::monotonic_ns() < until && (s.recorded_sets < 3 || box.sets_processed() < at + 8));
  REQUIRE(s.recorded_sets == 3);
  // Half a second after the stop is asked for, the pipe is read (and then
  // replaced by a regular file with what was written into it).
  std::atomic<std::size_t> piped{0};
  std::thread reader([&] {
    hal::sleep_for_ns(500'000'000);
    std::vector<char> data;
    int fd = ::open(fifo.c_str(), O_RDONLY);
    if (fd < 0) return;
    char buf[65536];
    for (ssize_t n; (n = ::read(fd, buf, sizeof buf)) > 0;) data.insert(data.end(), buf, buf + n);
    ::close(fd);
    piped = data.size();
    (void)hal::write_file_atomic(fifo + ".tmp", std::string(data.begin(), data.end()));
    (void)std::rename((fifo + ".tmp").c_str(), fifo.c_str());
  });
  const std::int64_t asked = hal::monotonic_ns();
  REQUIRE(box.record_stop().ok());
  const double stop_took_s = double(hal::monotonic_ns() - asked) * 1e-9;
  reader.join();
  const int files = count_files(dir);
  box.snapshot(s);
  box.stop();
  std::printf("recorder behind: record_stop() took %.2f s, %d files (%llu sets written, %llu dropped by its ring)\n",
              stop_took_s, files, static_cast<unsigned long long>(s.recorded_sets),
              static_cast<unsigned long long>(s.recorder_dropped));
  CHECK(piped.load() == std::size_t(feed->width(0)) * std::size_t(feed->height(0)) * 2);
  CHECK(files % 5 == 0);
  CHECK(files / 5 > 3);  // the sets queued behind the blocked one were written after the stop was asked for
  CHECK(box.last_recording_sets() == std::uint64_t(files / 5));
  CHECK(s.recorded_sets == std::uint64_t(files / 5));
  DecodedRun run = decode_log(log);
  int stopped = 0;
  for (const auto& ev : run.events)
    if (ev.code == can::EventCode::kRecordingStopped) {
      ++stopped;
      CHECK(ev.detail == std::uint32_t(files / 5));
    }
  CHECK(stopped == 1);
}

TEST_CASE("timestamp skew within frame sets is measured and shown in the status") {
  // Cameras stamped 0, 2, 4, 6, 8 ms apart (unsynchronized cameras): skew 8 ms.
  sim::VirtualFeedOptions o;
  o.shared_dir = HULLCAP_SHARED_DIR;
  o.rig_path = std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig";
  o.empty_frames = 20;
  o.max_motion_frames = 2;
  o.jitter_ns = 2'000'000;
  auto feed = std::make_shared<sim::VirtualFeed>();
  REQUIRE(feed->init(o).ok());
  sim::register_virtual_camera_backend(feed);
  fw::PipelineConfig cfg = sim_config(*feed);
  fw::Pipeline box;
  REQUIRE(box.init(cfg, nullptr, &feed->rig()).ok());
  REQUIRE(box.start().ok());
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
  while (hal::monotonic_ns() < until && box.sets_processed() < 5) hal::sleep_for_ns(10'000'000);
  hal::sleep_for_ns(200'000'000);  // the capture thread publishes its statistics every 100 ms
  fw::PipelineStatus s;
  box.snapshot(s);
  box.stop();
  CHECK(s.sets_processed >= 5);
  CHECK(s.skew_last_ms == Approx(8.0).margin(0.01));
  CHECK(s.skew_max_ms == Approx(8.0).margin(0.01));
  CHECK(s.skew_mean_ms == Approx(8.0).margin(0.01));
  CHECK(s.sets_incomplete == 0);  // 8 ms is within the 20 ms tolerance
  std::string text = fw::status_text(s, box);
  CHECK(text.find("timestamp skew within sets: mean 8.00 ms, max 8.00 ms, last 8.00 ms") != std::string::npos);
  // The shared feed is the registered backend again for the other tests.
  (void)shared_feed(1.0);
}

TEST_CASE("background learning on command: no tracking until asked, then learned from empty sets and tracking") {
  auto feed = shared_feed(1.0);
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.learn_at_boot = false;
  cfg.ring_depth = 2;
  cfg.skip_stale_sets = true;
  const std::string log = tmp("fw_learn_cmd.log");
  auto bus = hal::open_candump_log(log, "can0", true);
  REQUIRE(bus.ok());
  fw::Pipeline box;
  REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
  REQUIRE(box.start().ok());
  hal::sleep_for_ns(1'500'000'000);  // ~37 frame sets offered
  fw::PipelineStatus s;
  box.snapshot(s);
  CHECK(s.state == fw::BoxState::kLearnBackground);
  CHECK(s.background_learned_sets == 0);
  CHECK(box.sets_processed() == 0);
  // The room is emptied (the sim's performer leaves) and the command given.
  const std::int64_t now_frame = feed->frame_at(hal::monotonic_ns());
  // From the frame count the command asks for (the console passes the
  // setting background.frames), not the count the box was started with.
  const int frames = cfg.learn_frames + 7;
  feed->show_empty(std::uint64_t(now_frame + 2), frames + 10);
  hal::sleep_for_ns(100'000'000);
  box.request_background(frames);
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(40e9);
  while (hal::monotonic_ns() < until && box.sets_processed() < 15) hal::sleep_for_ns(10'000'000);
  box.snapshot(s);
  // Then until a pose is sent (the budgeted person search takes a few dozen sets).
  fw::PipelineStatus t;
  do {
    hal::sleep_for_ns(10'000'000);
    box.snapshot(t);
  } while (hal::monotonic_ns() < until && !t.pose_valid);
  box.stop();
  feed->show_empty(0, 0);
  CHECK(s.background_learned_sets == frames);
  CHECK(box.sets_processed() >= 15);
  DecodedRun run = decode_log(log);
  int learned = 0;
  for (const auto& ev : run.events)
    if (ev.code == can::EventCode::kBackgroundLearned) {
      ++learned;
      CHECK(ev.arg == 0x1f);  // all five cameras
      CHECK(ev.detail == std::uint32_t(frames));
    }
  CHECK(learned == 1);
  bool tracked = false;
  for (const auto& g : run.groups) tracked = tracked || std::isfinite(g.pose[0]);
  CHECK(tracked);  // after learning on command, the person is tracked
}

TEST_CASE("can.heartbeat_ms: the heartbeat's period, and 0 sends none") {
  auto feed = shared_feed(1.0);
  for (int period : {250, 0}) {
    fw::PipelineConfig cfg = sim_config(*feed);
    cfg.can.heartbeat_ms = period;
    const std::string log = tmp("fw_heartbeat_" + std::to_string(period) + ".log");
    auto bus = hal::open_candump_log(log, "can0", true);
    REQUIRE(bus.ok());
    fw::Pipeline box;
    REQUIRE(box.init(cfg, bus->get(), &feed->rig()).ok());
    REQUIRE(box.start().ok());
    const std::int64_t t0 = hal::monotonic_ns();
    hal::sleep_for_ns(3'100'000'000);
    box.stop();
    const double seconds = double(hal::monotonic_ns() - t0) * 1e-9;
    DecodedRun run = decode_log(log);
    INFO("period " << period << " ms: " << run.heartbeats << " heartbeats in " << seconds << " s");
    if (period > 0) {
      // 12 at 250 ms in 3.1 s (the default 1 s period: at most 5 with the
      // boot's and the stop's); a loaded machine may skip a few turns.
      CHECK(run.heartbeats >= 7);
      CHECK(run.heartbeats <= int(seconds / 0.25) + 3);
    } else {
      CHECK(run.heartbeats == 0);
    }
  }
}

TEST_CASE("performer calibrate on the box: a 1.98 m performer's build estimated while tracking, then fitted") {
  // Its own feed: the performer 10 % taller than the default body.
  sim::MotionOptions tall;
  tall.height_m = 1.98;
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR, tall);
  REQUIRE(motion.ok());
  motion->poses.resize(24);
  sim::VirtualFeedOptions o;
  o.shared_dir = HULLCAP_SHARED_DIR;
  o.rig_path = std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig";
  o.empty_frames = 20;
  auto feed = std::make_shared<sim::VirtualFeed>();
  REQUIRE(feed->init(o, nullptr, &*motion).ok());
  sim::register_virtual_camera_backend(feed);

  fw::PipelineConfig cfg = sim_config(*feed);
  fw::Pipeline box;
  REQUIRE(box.init(cfg, nullptr, &feed->rig()).ok());
  fit::PerformerBuild none;
  CHECK_FALSE(box.calibrated_performer(none));
  CHECK_FALSE(box.request_performer_calibration(0).ok());  // SETS out of range
  CHECK_FALSE(box.set_performer(fit::PerformerBuild{3.0, 1, 1, 1}).ok());  // no 3 m performers
  {
    fw::PipelineConfig bad = cfg;
    bad.performer.girth_scale = 2.0;
    fw::Pipeline refused;
    const Status st = refused.init(bad, nullptr, &feed->rig());
    REQUIRE_FALSE(st.ok());
    CHECK(st.error().text().find("girth_scale") != std::string::npos);
  }
  // Sets processed and tracked (valid pose) before and after the switch to the estimate.
  // The poses after the switch are kept (fixed arrays: the hook runs on the
  // processing thread) to compare with the truth afterwards.
  struct Counts {
    std::atomic<bool> switched{false};
    std::atomic<int> before{0}, valid_before{0}, after{0}, valid_after{0};
    std::array<body::Pose, 256> pose{};
    std::array<std::uint64_t, 256> frame{};
    int kept = 0;
  };
  auto counts_owner = std::make_unique<Counts>();
  Counts& counts = *counts_owner;
  box.set_on_processed(
      [](void* user, const fw::FrameSet& set, const body::Pose& pose, bool valid) {
        auto& c = *static_cast<Counts*>(user);
        if (c.switched) {
          ++c.after;
          c.valid_after += valid ? 1 : 0;
          if (valid && c.kept < int(c.pose.size())) {
            c.pose[std::size_t(c.kept)] = pose;
            c.frame[std::size_t(c.kept)] = set.sequence[0];
            ++c.kept;
          }
        } else {
          ++c.before;
          c.valid_before += valid ? 1 : 0;
        }
      },
      &counts);
  REQUIRE(box.start().ok());
  fw::PipelineStatus s;
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(120e9);
  bool asked = false, refused_second = false;
  std::uint64_t done_at = 0;
  while (hal::monotonic_ns() < until) {
    box.snapshot(s);
    if (!asked && (s.pose_valid || s.searching)) {  // the person is in the room
      REQUIRE(box.request_performer_calibration(5).ok());
      refused_second = !box.request_performer_calibration(5).ok();  // one at a time
      asked = true;
    }
    if (asked && (s.calibration == fw::PerformerCalibration::kDone || s.calibration == fw::PerformerCalibration::kFailed)) {
      if (done_at == 0) {
        done_at = box.sets_processed();
        counts.switched = true;
      }
      if (box.sets_processed() >= done_at + 40) break;  // then tracked with the estimate
    }
    hal::sleep_for_ns(5'000'000);
  }
  box.snapshot(s);
  const std::string text = fw::status_text(s, box);
  box.stop();
  INFO(text);
  REQUIRE(asked);
  CHECK(refused_second);
  REQUIRE(s.calibration == fw::PerformerCalibration::kDone);
  fit::PerformerBuild estimate;
  REQUIRE(box.calibrated_performer(estimate));
  std::printf("box calibration: stature %.3f m, arms %.3f, legs %.3f, girth %.3f in %.1f s; sets tracked before the "
              "switch %d of %d, after %d of %d\n",
              estimate.stature_m, estimate.arm_scale, estimate.leg_scale, estimate.girth_scale, s.calibration_seconds,
              counts.valid_before.load(), counts.before.load(), counts.valid_after.load(), counts.after.load());
  CHECK(estimate.stature_m == Approx(1.98).epsilon(0.03));
  CHECK(estimate.girth_scale == Approx(1.0).margin(0.1));
  CHECK(s.performer.stature_m == Approx(estimate.stature_m));  // what the tracker fits now
  CHECK(s.calibration_sets == 5);
  CHECK(text.find("calibration done") != std::string::npos);
  // Tracked with the estimate: at least half of the 40 sets after the
  // switch have a pose, and the last one. Measured 2026-12-25: 26-41 of 41
  // in eight runs (the first sets after the switch are a new search's).
  CHECK(counts.after >= 40);
  CHECK(counts.valid_after >= 20);
  // The posture error after the switch: the performer's mesh at the true
  // pose against the estimate's mesh at the box's (the eval's measure).
  auto truth_mesh = std::make_unique<body::BodyMesh>(), model_mesh = std::make_unique<body::BodyMesh>();
  body::build_mesh(motion->shape, *truth_mesh);
  const body::BodyShape model = fit::performer_shape(estimate);
  body::build_mesh(model, *model_mesh);
  REQUIRE(truth_mesh->vertex_count == model_mesh->vertex_count);
  std::vector<Eigen::Vector3d> a(std::size_t(truth_mesh->vertex_count)), b(a.size());
  double sum = 0;
  int compared = 0;
  for (int i = 0; i < counts.kept; ++i) {
    const int p = feed->pose_index(counts.frame[std::size_t(i)]);
    if (p < 0) continue;
    body::Skeleton st, sm;
    body::forward_kinematics(motion->shape, motion->poses[std::size_t(p)], st);
    body::forward_kinematics(model, counts.pose[std::size_t(i)], sm);
    body::pose_mesh(*truth_mesh, st, a);
    body::pose_mesh(*model_mesh, sm, b);
    double e = 0;
    for (std::size_t v = 0; v < a.size(); ++v) e += (a[v] - b[v]).norm();
    sum += 1000.0 * e / double(a.size());
    ++compared;
  }
  const double after_mm = compared ? sum / compared : 1e9;
  std::printf("box posture error after the calibration: %.1f mm over %d sets\n", after_mm, compared);
  CHECK(compared >= 20);
  // Measured 2026-12-25: 12.4-13.6 mm in five runs of seven, 19.6-19.8 in
  // two (one beside a make test); the eval's whole walk calibrated, obe
  // 40: 11.3 mm.
  CHECK(after_mm < 25.0);
  CHECK(s.pose_valid);
}

TEST_CASE("performer calibrate without the person in view of every camera: fails after the timeout, the build kept") {
  auto feed = shared_feed(1.0);
  fw::PipelineConfig cfg = sim_config(*feed);
  cfg.performer_calibration_timeout_sets = 10;
  fw::Pipeline box;
  REQUIRE(box.init(cfg, nullptr, &feed->rig()).ok());
  REQUIRE(box.start().ok());
  fw::PipelineStatus s;
  const std::int64_t until = hal::monotonic_ns() + std::int64_t(60e9);
  bool asked = false;
  while (hal::monotonic_ns() < until) {
    box.snapshot(s);
    if (!asked && s.state == fw::BoxState::kTracking && box.sets_processed() > 20) {
      feed->set_unplugged(0, true);  // one camera gone: no set has every camera
      REQUIRE(box.request_performer_calibration(5).ok());
      asked = true;
    }
    if (asked && s.calibration == fw::PerformerCalibration::kFailed) break;
    hal::sleep_for_ns(5'000'000);
  }
  box.snapshot(s);
  const std::string text = fw::status_text(s, box);
  box.stop();
  feed->set_unplugged(0, false);
  INFO(text);
  REQUIRE(asked);
  CHECK(s.calibration == fw::PerformerCalibration::kFailed);
  CHECK(std::string(s.calibration_error.data()).find("in view of every camera") != std::string::npos);
  CHECK(text.find("calibration failed") != std::string::npos);
  CHECK(s.performer.stature_m == Approx(1.80));  // the build before is kept
  fit::PerformerBuild none;
  CHECK_FALSE(box.calibrated_performer(none));
}
