// `hullcap v4l2-check`: the project's V4L2 backend against a real kernel
// driver (vivid inside the emulated board). One marker line per check,
// then a result line, so the board's test can match them:
//   V4L2CHECK open /dev/video0: PASS 640x480 YUYV 25.00 fps, 4 buffers
//   V4L2CHECK frame-size: PASS ...
//   V4L2CHECK timestamps-monotonic: PASS ...
//   V4L2CHECK frame-sets-grouped: PASS ...
//   V4L2CHECK no-buffer-lost: PASS ...
//   V4L2CHECK RESULT: PASS
// What each check asserts (and what it only measures, printed as MEASURED):
//   frame-size            every frame WxH, the buffer holds W*H*2 bytes (YUYV)
//   timestamps-monotonic  driver timestamps strictly increasing per camera
//   frame-sets-grouped    the box's own FrameGrouper on these frames: every
//                         frame of every set within the tolerance of the set's
//                         reference, references increasing, each frame in
//                         exactly one set or counted late / duplicate, no
//                         set dropped; the share of complete sets is asserted
//                         (>= --min-complete %, default 80) unless
//                         --min-complete 0, then MEASURED with each camera's
//                         phase (free-running devices such as vivid's
//                         instances are not synchronized)
//   no-buffer-lost        every dequeued buffer requeued (no requeue failure,
//                         no errored buffer, no device lost); the driver's own
//                         sequence gaps (frames it skipped while it still had
//                         buffers queued: every buffer goes back right after
//                         dequeue) fail too, unless --allow-driver-drops, then
//                         MEASURED (software emulation: vivid's generator
//                         threads fall behind)
// Exit status 0 all passed, 1 a check failed, 2 bad arguments.
#include <errno.h>
#include <poll.h>

#include <algorithm>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "cli.hpp"
#include "command.hpp"
#include "frame_set.hpp"
#include "hullcap/hal/camera_source.hpp"
#include "hullcap/hal/clock.hpp"

namespace {

using namespace hullcap;

const char* kUsage =
    "usage: hullcap v4l2-check --devices /dev/video0[,/dev/video1,...] [--width 640] [--height 480]\n"
    "                          [--fps 25] [--frames 100] [--buffers 4] [--format yuyv|mjpeg]\n"
    "                          [--min-complete 80] [--allow-driver-drops] [--allow-out-of-order-sets]\n"
    "                          [--unplug-check]\n"
    "Captures --frames frames from every device at once with the project's V4L2 backend (mmap\n"
    "streaming) and checks: frame sizes right, driver timestamps monotonic per camera, frames grouped\n"
    "into multi-camera sets (tolerance half a frame period), no buffer lost (no sequence gaps, every\n"
    "buffer requeued). One 'V4L2CHECK <check>: PASS|FAIL ...' line per check, then 'V4L2CHECK RESULT:'.\n"
    "--min-complete PCT: share of complete frame sets required (0: measured only, unsynchronized devices).\n"
    "--allow-driver-drops: the driver's own sequence gaps are measured, not a failure (emulation).\n"
    "--allow-out-of-order-sets: a set older than the one before is measured, not a failure (emulation).\n"
    "--unplug-check: after capturing, keeps streaming and reports when a device is lost (ENODEV) and\n"
    "when it comes back (run the module removal / re-add beside it).\n";

void marker(const char* check, bool pass, const std::string& detail) {
  std::printf("V4L2CHECK %s: %s %s\n", check, pass ? "PASS" : "FAIL", detail.c_str());
  std::fflush(stdout);
}

int run_v4l2_check(tools::Args& args) {
  if (args.help_requested()) {
    std::fputs(kUsage, stdout);
    return 0;
  }
  auto devices = args.value("devices");
  long width = args.integer("width", 16, 8192).value_or(640);
  long height = args.integer("height", 16, 8192).value_or(480);
  double fps = args.number("fps", 1, 240).value_or(25);
  long frames = args.integer("frames", 1, 1000000).value_or(100);
  long buffers = args.integer("buffers", 2, 16).value_or(4);
  std::string format = args.value_or("format", "yuyv");
  bool unplug_check = args.flag("unplug-check");
  const long min_complete = args.integer("min-complete", 0, 100).value_or(80);
  const bool allow_driver_drops = args.flag("allow-driver-drops");
  const bool allow_out_of_order = args.flag("allow-out-of-order-sets");
  if (!args.finish()) return tools::usage_error(args, args.error());
  if (!devices) return tools::usage_error(args, "--devices is required");
  if (format != "yuyv" && format != "mjpeg") return tools::usage_error(args, "--format: expected yuyv or mjpeg");
  auto specs = hal::split_camera_specs(std::string("v4l2:") + *devices);
  if (!specs.ok()) return tools::input_error(specs.error().text());
  const int n = int(specs->size());
  if (n > fw::kMaxCameras) return tools::usage_error(args, "at most 8 devices");

  hal::register_builtin_camera_backends();
  std::vector<std::unique_ptr<hal::CameraSource>> cams;
  bool all_ok = true;
  for (const auto& spec : *specs) {
    auto cam = hal::open_camera(spec);
    if (!cam.ok()) return tools::input_error(cam.error().text());
    hal::CameraConfig cfg;
    cfg.width = int(width);
    cfg.height = int(height);
    cfg.fps = fps;
    cfg.buffer_count = int(buffers);
    cfg.format = format == "mjpeg" ? hal::PixelFormat::kMjpeg : hal::PixelFormat::kYuyv;
    hal::ConfigStatus vs = (*cam)->validate(cfg);
    std::string open_name = std::string("open ") + spec.substr(5);
    if (vs == hal::ConfigStatus::kInvalid) {
      marker(open_name.c_str(), false, "validate: invalid: " + (*cam)->last_error());
      all_ok = false;
      continue;
    }
    Status st = (*cam)->init(cfg);
    if (st.ok()) st = (*cam)->start();
    if (!st.ok()) {
      marker(open_name.c_str(), false, st.error().text());
      all_ok = false;
      continue;
    }
    const auto& c = (*cam)->config();
    char detail[160];
    std::snprintf(detail, sizeof detail, "%dx%d %s %.2f fps, %d buffers (validate: %s)", c.width, c.height,
                  hal::pixel_format_name(c.format), c.fps, c.buffer_count, hal::config_status_name(vs));
    marker(open_name.c_str(), c.width == width && c.height == height, detail);
    if (c.width != width || c.height != height) all_ok = false;
    cams.push_back(std::move(cam.value()));
  }
  if (int(cams.size()) != n) {
    std::printf("V4L2CHECK RESULT: FAIL (%d of %d devices opened)\n", int(cams.size()), n);
    return 1;
  }

  fw::FrameSetRing ring;
  std::vector<std::pair<int, int>> sizes(std::size_t(n), {int(width), int(height)});
  if (auto st = ring.init(8, n, sizes); !st.ok()) return tools::input_error(st.error().text());
  fw::FrameGrouper grouper;
  const std::int64_t period = std::int64_t(1e9 / cams[0]->config().fps);
  if (auto st = grouper.init(&ring, n, period); !st.ok()) return tools::input_error(st.error().text());

  std::vector<long> got(std::size_t(n), 0), bad_size(std::size_t(n), 0), non_monotonic(std::size_t(n), 0);
  std::vector<std::int64_t> last_ts(std::size_t(n), 0);
  std::vector<std::uint32_t> first_seq(std::size_t(n), 0), last_seq(std::size_t(n), 0);
  std::vector<std::int64_t> first_ts(std::size_t(n), 0);
  long dequeued = 0, requeued = 0;
  // The grouping as the processing side sees it (one grouper setting for
  // the whole check: the box's defaults, tolerance half a period, wait one).
  long frames_added = 0, frames_in_sets = 0, sets_seen = 0, outside_tolerance = 0, not_increasing = 0;
  std::int64_t last_reference = 0;
  auto consume_sets = [&] {
    while (const fw::FrameSet* set = ring.acquire()) {
      ++sets_seen;
      if (sets_seen > 1 && set->reference_ns <= last_reference) ++not_increasing;
      last_reference = set->reference_ns;
      for (int k = 0; k < n; ++k)
        if (set->has(k)) {
          ++frames_in_sets;
          const std::int64_t d = set->timestamp_ns[std::size_t(k)] - set->reference_ns;
          if (d > grouper.tolerance_ns() || -d > grouper.tolerance_ns()) ++outside_tolerance;
        }
    }
    ring.release();
  };
  const std::size_t expected_bytes = std::size_t(width) * std::size_t(height) * 2;
  const std::int64_t deadline = hal::monotonic_ns() + std::int64_t((double(frames) / fps * 3.0 + 10.0) * 1e9);
  std::vector<pollfd> fds(static_cast<std::size_t>(n));
  bool lost = false;
  auto done = [&] {
    for (long g : got)
      if (g < frames) return false;
    return true;
  };
  while (!done() && hal::monotonic_ns() < deadline) {
    for (int k = 0; k < n; ++k) fds[std::size_t(k)] = pollfd{cams[std::size_t(k)]->fd(), POLLIN, 0};
    ::poll(fds.data(), nfds_t(n), 100);
    for (int k = 0; k < n; ++k) {
      auto& cam = *cams[std::size_t(k)];
      hal::CameraFrame f;
      int rc = cam.dequeue(f, 0);
      if (rc == -ENODEV) lost = true;
      if (rc != 0) continue;
      ++dequeued;
      const std::size_t ki = std::size_t(k);
      if (got[ki] < frames) {
        std::size_t bytes = std::size_t(f.image.stride_bytes) * std::size_t(f.image.height);
        bool size_ok = f.image.width == width && f.image.height == height && bytes >= expected_bytes &&
                       (cam.config().format != hal::PixelFormat::kYuyv || f.bytes_used == 0 ||
                        f.bytes_used >= expected_bytes);
        if (!size_ok) ++bad_size[ki];
        if (got[ki] > 0 && f.timestamp_ns <= last_ts[ki]) ++non_monotonic[ki];
        if (got[ki] == 0) {
          first_seq[ki] = f.sequence;
          first_ts[ki] = f.timestamp_ns;
        }
        last_seq[ki] = f.sequence;
        last_ts[ki] = f.timestamp_ns;
        ++got[ki];
        ++frames_added;
        grouper.add(k, f, hal::monotonic_ns());
      }
      const std::uint64_t failures_before = cam.counters().requeue_failures;
      cam.requeue(f);
      if (cam.counters().requeue_failures == failures_before) ++requeued;
    }
    grouper.poll(hal::monotonic_ns());
    consume_sets();
  }
  grouper.flush();
  consume_sets();

  long total_bad = 0, total_nonmono = 0, total_got = 0;
  std::uint64_t gaps = 0, requeue_failures = 0, errors = 0;
  for (int k = 0; k < n; ++k) {
    total_bad += bad_size[std::size_t(k)];
    total_nonmono += non_monotonic[std::size_t(k)];
    total_got += got[std::size_t(k)];
    gaps += cams[std::size_t(k)]->counters().sequence_gaps;
    requeue_failures += cams[std::size_t(k)]->counters().requeue_failures;
    errors += cams[std::size_t(k)]->counters().errors;
  }
  char d[768];
  bool complete = total_got == long(n) * frames;
  std::snprintf(d, sizeof d, "%ld frames of %ld (%ld per camera), %ld of the wrong size, expected %zu bytes", total_got,
                long(n) * frames, frames, total_bad, expected_bytes);
  bool size_pass = complete && total_bad == 0;
  marker("frame-size", size_pass, d);
  std::snprintf(d, sizeof d, "%ld timestamps not increasing", total_nonmono);
  bool mono_pass = complete && total_nonmono == 0;
  marker("timestamps-monotonic", mono_pass, d);
  const auto& gs = grouper.stats();
  // Each camera's phase in the frame period (from its first timestamp):
  // free-running devices drift in and out of one another's tolerance.
  std::string phases;
  for (int k = 0; k < n; ++k) {
    char b[24];
    std::snprintf(b, sizeof b, "%s%.1f", k ? " " : "", double(first_ts[std::size_t(k)] % period) * 1e-6);
    phases += b;
  }
  const long accounted = frames_in_sets + long(gs.late_frames) + long(gs.duplicate_frames);
  const bool invariants = sets_seen > 0 && std::uint64_t(sets_seen) == gs.sets && outside_tolerance == 0 &&
                          (not_increasing == 0 || allow_out_of_order) && accounted == frames_added &&
                          ring.dropped() == 0;
  const double complete_pct = gs.sets ? 100.0 * double(gs.complete_sets) / double(gs.sets) : 0.0;
  const bool complete_ok = min_complete == 0 || complete_pct >= double(min_complete);
  std::snprintf(d, sizeof d,
                "%ld sets, every frame within %.1f ms of its set's reference (%ld outside), references increasing "
                "(%ld not%s), %ld frames = %ld in sets + %llu late + %llu duplicate, %llu sets dropped; ",
                sets_seen, double(grouper.tolerance_ns()) * 1e-6, outside_tolerance, not_increasing,
                not_increasing && allow_out_of_order ? ": MEASURED, a frame dequeued after its set closed opens an "
                                                       "older one" : "",
                frames_added,
                frames_in_sets, static_cast<unsigned long long>(gs.late_frames),
                static_cast<unsigned long long>(gs.duplicate_frames), static_cast<unsigned long long>(ring.dropped()));
  std::string group_detail = d;
  std::snprintf(d, sizeof d, "%s %llu of %llu sets complete (%.0f %%%s), skew mean %.2f ms max %.2f ms, camera phases %s ms",
                min_complete == 0 ? "MEASURED" : "complete:", static_cast<unsigned long long>(gs.complete_sets),
                static_cast<unsigned long long>(gs.sets), complete_pct,
                min_complete == 0 ? "" : (", need " + std::to_string(min_complete) + " %").c_str(),
                gs.mean_skew_ns * 1e-6, double(gs.max_skew_ns) * 1e-6, phases.c_str());
  group_detail += d;
  bool group_pass = complete && invariants && complete_ok;
  marker("frame-sets-grouped", group_pass, group_detail);
  const bool backend_ok = requeue_failures == 0 && errors == 0 && !lost && requeued == dequeued;
  std::snprintf(d, sizeof d,
                "%ld buffers dequeued, %ld requeued, requeue failures %llu, errored buffers %llu%s; driver sequence "
                "gaps %llu%s",
                dequeued, requeued, static_cast<unsigned long long>(requeue_failures),
                static_cast<unsigned long long>(errors), lost ? ", a device was lost" : "",
                static_cast<unsigned long long>(gaps),
                gaps == 0 ? "" : (allow_driver_drops ? " MEASURED (frames the driver skipped with buffers queued)"
                                                     : " (frames the driver skipped)"));
  bool lost_pass = complete && backend_ok && (gaps == 0 || allow_driver_drops);
  marker("no-buffer-lost", lost_pass, d);
  all_ok = all_ok && size_pass && mono_pass && group_pass && lost_pass;

  if (unplug_check) {
    // Stream on; report the kLost / reconnection transitions as markers.
    const std::int64_t end = hal::monotonic_ns() + std::int64_t(30e9);
    std::vector<bool> was_lost(std::size_t(n), false), restored(std::size_t(n), false);
    bool any_lost = false, all_back = false;
    while (hal::monotonic_ns() < end && !(any_lost && all_back)) {
      for (int k = 0; k < n; ++k) {
        auto& cam = *cams[std::size_t(k)];
        if (cam.state() == hal::CameraState::kStreaming) {
          hal::CameraFrame f;
          int rc = cam.dequeue(f, 5);
          if (rc == 0) cam.requeue(f);
          if (rc == -ENODEV && !was_lost[std::size_t(k)]) {
            was_lost[std::size_t(k)] = true;
            any_lost = true;
            marker(("lost " + cam.name()).c_str(), true, cam.last_error());
          }
        } else if (cam.reconnect() == 0 && was_lost[std::size_t(k)] && !restored[std::size_t(k)]) {
          restored[std::size_t(k)] = true;
          marker(("reconnected " + cam.name()).c_str(), true, "streaming again");
        }
      }
      all_back = true;
      for (int k = 0; k < n; ++k)
        if (was_lost[std::size_t(k)] && !restored[std::size_t(k)]) all_back = false;
      hal::sleep_for_ns(20'000'000);
    }
    marker("unplug-reconnect", any_lost && all_back, any_lost ? (all_back ? "lost and back" : "lost, not back") : "no device was lost");
    all_ok = all_ok && any_lost && all_back;
  }
  for (auto& c : cams) c->stop();
  std::printf("V4L2CHECK RESULT: %s\n", all_ok ? "PASS" : "FAIL");
  return all_ok ? 0 : 1;
}

}  // namespace

HULLCAP_COMMAND("v4l2-check", "check the V4L2 camera backend on real devices (emulated board)", run_v4l2_check);
