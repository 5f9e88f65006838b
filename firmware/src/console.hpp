#pragma once
// The serial console: a line editor (backspace, left/right, Home/End,
// Delete, Ctrl-A/E/U/C, history with up/down, Tab completion) in front of a
// command interpreter. Replies end with "OK" or "ERR <code> <text>".
//
// The console knows the settings (running configuration) and the config
// store; everything else it asks of the ConsoleHost, which hullcapd
// implements (and `hullcap console-sim`, a harness for development).
//
//   struct Box : fw::ConsoleHost { ... };
//   fw::Settings running;  fw::ConfigStore store(dir);
//   auto report = store.load(running);
//   fw::Console console(box, running, &store);
//   console.set_load_report(report.summary());
//   std::string out = console.banner();      // greeting + prompt
//   console.feed(bytes_typed, out);          // echo, edits, replies, prompt
//   port.write(out);
// Or let fw::ConsoleSession (console_session.hpp) do the reading/writing.
//
// Not thread-safe: call feed()/execute()/notify() from one thread; the host
// callbacks run inside those calls.
//
// Error codes:
//   1 unknown command      2 bad arguments / syntax     3 unknown setting
//   4 invalid value        5 storage failure            6 refused by the box
//   7 line too long        8 bad characters in line

#include <cstddef>
#include <deque>
#include <string>
#include <string_view>
#include <vector>

#include "config_store.hpp"
#include "hullcap/core/fit.hpp"
#include "hullcap/core/result.hpp"
#include "settings.hpp"

namespace hullcap::fw {

class ConsoleHost {
 public:
  virtual ~ConsoleHost() = default;
  // Multi-line texts for `show status|version|calibration|can` (no trailing OK).
  virtual std::string status_text() = 0;
  virtual std::string version_text() = 0;
  virtual std::string calibration_text() = 0;
  virtual std::string can_text() = 0;
  virtual Status learn_background() = 0;  // start learning (returns at once)
  virtual Status record_start() = 0;
  virtual Status record_stop() = 0;
  virtual Status restart() = 0;           // schedule a restart (after the reply is sent)
  // `performer calibrate [SETS]`: start estimating the performer's build
  // (returns at once); `performer keep`: the last finished estimate.
  virtual Status calibrate_performer(int sets) {
    (void)sets;
    return make_error("performer", "", "this box does not calibrate performers");
  }
  virtual bool calibrated_performer(fit::PerformerBuild& out) {
    (void)out;
    return false;
  }
  // A setting of the running configuration changed (set, revert,
  // factory-reset). Return an error to refuse it: the console then puts the
  // old value back. Settings marked `restart` need no live action.
  virtual Status apply_setting(std::string_view key, const Settings& running) {
    (void)key;
    (void)running;
    return {};
  }
};

struct ConsoleOptions {
  std::string prompt = "hullcap> ";
  std::size_t max_line = 256;  // bytes; longer input is refused as a whole (ERR 7)
  std::size_t history = 32;
};

class Console {
 public:
  Console(ConsoleHost& host, Settings& running, ConfigStore* store, ConsoleOptions options = {});

  // Greeting, the configuration load report, and the prompt.
  std::string banner() const;
  // Bytes from the terminal; appends what to send back (echo, redraws,
  // replies, the next prompt) to `out`.
  void feed(std::string_view input, std::string& out);
  // Runs one command line (as if typed and Enter pressed, without the
  // editor); returns the reply, lines ending "\r\n", last line OK / ERR.
  std::string execute(std::string_view line);
  // An asynchronous message (e.g. "tracking lost") printed above the
  // current input line, which is then redrawn.
  void notify(std::string_view message, std::string& out);
  void set_load_report(std::string report) { load_report_ = std::move(report); }

  bool unsaved_changes() const;
  // Candidates for completing `line` at its end (tests, Tab).
  std::vector<std::string> completions(std::string_view line) const;
  const std::deque<std::string>& history() const { return history_; }

 private:
  void handle_byte(unsigned char c, std::string& out);
  void handle_escape(char final_byte, std::string& out);
  void enter(std::string& out);
  void tab(std::string& out);
  void redraw(std::string& out);
  void history_step(int direction, std::string& out);

  ConsoleHost& host_;
  Settings& running_;
  ConfigStore* store_;
  Settings saved_;  // as last loaded / saved (for revert and "unsaved")
  ConsoleOptions options_;
  std::string load_report_;

  // line editor state
  std::string line_;
  std::size_t cursor_ = 0;
  bool overflow_ = false;
  int bad_byte_ = -1;          // first non-printable byte in the line (-1 none)
  std::size_t bad_column_ = 0;
  enum class Esc { kNone, kEsc, kCsi, kSs3 } esc_ = Esc::kNone;
  std::string csi_params_;
  bool last_was_cr_ = false;
  bool last_was_tab_ = false;
  std::deque<std::string> history_;
  int history_pos_ = -1;       // -1 = editing a new line
  std::string pending_line_;   // the new line while browsing history
};

}  // namespace hullcap::fw
