#include "box_console.hpp"

#include <cmath>
#include <cstdarg>
#include <cstdio>

#include "box_config.hpp"
#include "log.hpp"

namespace hullcap::fw {

namespace {
std::string fmt(const char* f, ...) __attribute__((format(printf, 1, 2)));
std::string fmt(const char* f, ...) {
  char buf[512];
  va_list ap;
  va_start(ap, f);
  std::vsnprintf(buf, sizeof buf, f, ap);
  va_end(ap);
  return buf;
}
double deg(double rad) { return rad * 180.0 / 3.14159265358979323846; }
}  // namespace

std::string summary_line(const PipelineStatus& s) {
  int ok = __builtin_popcount(s.cameras_ok);
  std::string line = fmt("%6.0fs %-16s fps %5.1f  latency %5.1f/%5.1f/%5.1f ms (med/p99/max)  cpu %3.0f%%  cams %d/%d",
                         s.uptime_s, box_state_name(s.state), s.fps, s.latency.median_ms, s.latency.p99_ms,
                         s.latency.max_ms, s.cpu_percent, ok, s.camera_count);
  if (s.state == BoxState::kTracking || s.state == BoxState::kDegraded) line += fmt("  voxels %d", s.voxels);
  if (s.sets_dropped) line += fmt("  dropped %llu", static_cast<unsigned long long>(s.sets_dropped));
  if (s.state == BoxState::kLearnBackground) line += fmt("  background %d sets", s.background_learned_sets);
  if (s.state == BoxState::kFault) line += fmt("  (%s)", s.fault_reason.data());
  if (s.pose_valid && (s.state == BoxState::kTracking || s.state == BoxState::kDegraded))
    line += fmt("  hip_l %5.1f knee_l %5.1f hip_r %5.1f knee_r %5.1f elbow_r %5.1f deg",
                deg(s.pose[body::kHipLFlexion]), deg(s.pose[body::kKneeLFlexion]), deg(s.pose[body::kHipRFlexion]),
                deg(s.pose[body::kKneeRFlexion]), deg(s.pose[body::kElbowRFlexion]));
  else if ((s.state == BoxState::kTracking || s.state == BoxState::kDegraded) && s.searching)
    line += "  (searching the person)";
  else if (s.state == BoxState::kTracking || s.state == BoxState::kDegraded)
    line += "  (no pose)";
  if (s.calibration == PerformerCalibration::kCollecting || s.calibration == PerformerCalibration::kEstimating)
    line += fmt("  performer calibration %s %d/%d", performer_calibration_name(s.calibration), s.calibration_sets,
                s.calibration_wanted);
  if (s.recording) line += "  REC";
  return line;
}

std::string status_text(const PipelineStatus& s, const Pipeline& p) {
  std::string t;
  t += fmt("state: %s (CAN tracking state %s)\r\n", box_state_name(s.state),
           std::string(can::tracking_state_name(s.tracking_state)).c_str());
  if (s.fault_reason[0]) t += fmt("fault: %s\r\n", s.fault_reason.data());
  if (s.searching)
    t += fmt("searching the person: a budgeted (re)initialisation is under way (%llu sets so far; no pose sent)\r\n",
             static_cast<unsigned long long>(s.searching_sets));
  t += fmt("uptime: %.0f s\r\n", s.uptime_s);
  t += fmt("frame sets: %llu processed, %llu dropped (overrun), %llu incomplete, %llu late frames\r\n",
           static_cast<unsigned long long>(s.sets_processed), static_cast<unsigned long long>(s.sets_dropped),
           static_cast<unsigned long long>(s.sets_incomplete), static_cast<unsigned long long>(s.late_frames));
  t += fmt("rate: %.1f fps, cpu %.0f %% of one core\r\n", s.fps, s.cpu_percent);
  t += fmt("latency (last frame of a set -> CAN write): median %.2f ms, p99 %.2f ms, max %.2f ms (%d sets)\r\n",
           s.latency.median_ms, s.latency.p99_ms, s.latency.max_ms, s.latency.samples);
  t += fmt("processing: median %.2f ms per set; voxels %d; fit rms %.1f mm, coverage %.2f; losses %llu\r\n",
           s.processing_ms_median, s.voxels, s.fit_rms_mm, s.fit_coverage,
           static_cast<unsigned long long>(s.tracking_losses));
  t += fmt("timestamp skew within sets: mean %.2f ms, max %.2f ms, last %.2f ms\r\n", s.skew_mean_ms, s.skew_max_ms,
           s.skew_last_ms);
  for (int k = 0; k < s.camera_count && k < kMaxCameras; ++k) {
    const auto& c = s.cameras[std::size_t(k)];
    const char* name = k < int(p.config().cameras.size()) ? p.config().cameras[std::size_t(k)].c_str() : "?";
    t += fmt("camera %d %s: %s, %llu frames, %llu missing, %llu gaps, lost %llu, reconnected %llu, background %s\r\n",
             k, name, hal::camera_state_name(c.state), static_cast<unsigned long long>(c.frames),
             static_cast<unsigned long long>(c.missing), static_cast<unsigned long long>(c.sequence_gaps),
             static_cast<unsigned long long>(c.lost_events), static_cast<unsigned long long>(c.reconnects),
             c.background_ready ? "learned" : "not learned");
  }
  t += fmt("performer: stature %.3f m, arms %.3f, legs %.3f, girth %.3f; calibration %s",
           s.performer.stature_m, s.performer.arm_scale, s.performer.leg_scale, s.performer.girth_scale,
           performer_calibration_name(s.calibration));
  if (s.calibration == PerformerCalibration::kCollecting || s.calibration == PerformerCalibration::kEstimating)
    t += fmt(" (%d of %d sets)", s.calibration_sets, s.calibration_wanted);
  if (s.calibration == PerformerCalibration::kDone)
    t += fmt(" (%.1f s; 'performer keep' puts it in the settings)", s.calibration_seconds);
  if (s.calibration == PerformerCalibration::kFailed) t += fmt(": %s", s.calibration_error.data());
  t += "\r\n";
  t += fmt("can: %llu cycles sent, %llu dropped\r\n", static_cast<unsigned long long>(s.can_cycles),
           static_cast<unsigned long long>(s.can_dropped));
  if (s.recording)
    t += fmt("recording: ON to %s (%llu sets, %llu dropped)\r\n", s.recording_dir.data(),
             static_cast<unsigned long long>(s.recorded_sets), static_cast<unsigned long long>(s.recorder_dropped));
  else
    t += "recording: off (no image is stored or sent)\r\n";
  return t;
}

std::string BoxConsoleHost::status_text() {
  PipelineStatus s;
  pipeline_.snapshot(s);
  return fw::status_text(s, pipeline_);
}

std::string BoxConsoleHost::version_text() {
  return fmt("hullcapd %s (built %s %s)\r\n", "0.1.0", __DATE__, __TIME__);
}

std::string BoxConsoleHost::calibration_text() {
  const Rig& rig = pipeline_.rig();
  if (rig.cameras.empty()) return "no calibration loaded\r\n";
  std::string t = fmt("rig %s: %zu cameras, %.1f fps\r\n", rig.name.c_str(), rig.cameras.size(), rig.frame_rate_hz);
  for (const auto& c : rig.cameras) {
    auto p = c.center_world();
    t += fmt("  %s: %dx%d fx %.1f fy %.1f at (%.2f, %.2f, %.2f) m\r\n", c.name.c_str(), c.intrinsics.width,
             c.intrinsics.height, c.intrinsics.fx, c.intrinsics.fy, p.x(), p.y(), p.z());
  }
  return t;
}

std::string BoxConsoleHost::can_text() {
  if (!bus_) return "can: off\r\n";
  const auto& c = bus_->counters();
  return fmt("%s: %s, %llu frames, %llu cycles, %llu cycles dropped, %llu errors\r\n", bus_->name().c_str(),
             hal::bus_state_name(bus_->state()), static_cast<unsigned long long>(c.tx_frames),
             static_cast<unsigned long long>(c.tx_cycles), static_cast<unsigned long long>(c.tx_dropped_cycles),
             static_cast<unsigned long long>(c.tx_errors));
}

Status BoxConsoleHost::learn_background() {
  if (pipeline_.rig().cameras.empty()) return make_error("background", "", "no calibration: the box is in fault");
  // The setting decides how many frames each `background learn` takes.
  const int frames = int(running_.get_int("background.frames"));
  if (on_learn_background) on_learn_background(frames);
  pipeline_.request_background(frames);
  return {};
}

Status BoxConsoleHost::record_start() { return pipeline_.record_start(running_.get_string("record.path")); }
Status BoxConsoleHost::record_stop() { return pipeline_.record_stop(); }

Status BoxConsoleHost::restart() {
  restart_ = true;
  return {};
}

Status BoxConsoleHost::apply_setting(std::string_view key, const Settings& running) {
  if (key.starts_with("performer.")) return pipeline_.set_performer(performer_build_from(running));
  if (key == "log.level") {
    std::string v = running.get_string("log.level");
    set_log_level(v == "debug" ? LogLevel::kDebug : v == "warning" ? LogLevel::kWarning
                                                  : v == "error"   ? LogLevel::kError
                                                                   : LogLevel::kInfo);
  }
  return {};
}

}  // namespace hullcap::fw
