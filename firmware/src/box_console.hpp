#pragma once
// hullcapd's side of the serial console (console.hpp's ConsoleHost): the
// texts of `show status|version|calibration|can` and the actions
// `background learn`, `record start|stop`, `restart`, from the Pipeline.

#include <atomic>
#include <functional>
#include <string>

#include "console.hpp"
#include "pipeline.hpp"

namespace hullcap::fw {

// One status line for people (the terminal summary, once a second).
std::string summary_line(const PipelineStatus& s);
// The multi-line `show status` text.
std::string status_text(const PipelineStatus& s, const Pipeline& p);

class BoxConsoleHost : public ConsoleHost {
 public:
  BoxConsoleHost(Pipeline& pipeline, hal::CanBus* bus, const Settings& running)
      : pipeline_(pipeline), bus_(bus), running_(running) {}

  std::string status_text() override;
  std::string version_text() override;
  std::string calibration_text() override;
  std::string can_text() override;
  Status learn_background() override;
  Status record_start() override;
  Status record_stop() override;
  Status restart() override;
  Status apply_setting(std::string_view key, const Settings& running) override;
  Status calibrate_performer(int sets) override { return pipeline_.request_performer_calibration(sets); }
  bool calibrated_performer(fit::PerformerBuild& out) override { return pipeline_.calibrated_performer(out); }

  // The sim board hides the performer while learning (the room is empty).
  std::function<void(int frames)> on_learn_background;
  bool restart_requested() const { return restart_.load(); }

 private:
  Pipeline& pipeline_;
  hal::CanBus* bus_;
  const Settings& running_;
  std::atomic<bool> restart_{false};
};

}  // namespace hullcap::fw
