#include "console.hpp"

#include <algorithm>
#include <array>
#include <cstdio>
#include <cstdlib>

#include "hullcap/core/can_protocol.hpp"

namespace hullcap::fw {
namespace {

struct CommandInfo {
  std::string_view name;
  std::string_view usage;
  std::string_view summary;
};

constexpr std::array<CommandInfo, 12> kCommands = {{
    {"help", "help [COMMAND]", "list the commands, or explain one (help set: every setting)"},
    {"show", "show config|status|version|calibration|can", "show the running configuration or the box's state"},
    {"get", "get KEY", "print one setting"},
    {"set", "set KEY VALUE", "change a setting of the running configuration ('save' keeps it)"},
    {"save", "save", "store the running configuration (two-slot store, survives power loss)"},
    {"revert", "revert", "drop unsaved changes: back to the last saved configuration"},
    {"factory-reset", "factory-reset", "all settings to their defaults, and save"},
    {"background", "background learn", "learn the empty scene (keep the area clear)"},
    {"record", "record start|stop", "start or stop recording camera frames on the box"},
    {"performer", "performer calibrate [SETS]|keep",
     "estimate the performer's build from the next SETS (default 5) sets with the person tracked; keep: into the "
     "settings performer.* ('save' stores them)"},
    {"restart", "restart [force]", "restart the box (force: even with unsaved changes)"},
    {"?", "?", "same as help"},
}};

constexpr std::array<std::string_view, 5> kShowWhat = {"config", "status", "version", "calibration", "can"};

std::vector<std::string_view> split_words(std::string_view line) {
  std::vector<std::string_view> words;
  size_t p = 0;
  while (p < line.size()) {
    while (p < line.size() && (line[p] == ' ' || line[p] == '\t')) ++p;
    if (p >= line.size()) break;
    size_t e = p;
    while (e < line.size() && line[e] != ' ' && line[e] != '\t') ++e;
    words.push_back(line.substr(p, e - p));
    p = e;
  }
  return words;
}

// The rest of the line after the n-th word (for set KEY VALUE with blanks).
std::string_view rest_after_words(std::string_view line, int n) {
  size_t p = 0;
  for (int i = 0; i < n; ++i) {
    while (p < line.size() && (line[p] == ' ' || line[p] == '\t')) ++p;
    while (p < line.size() && line[p] != ' ' && line[p] != '\t') ++p;
  }
  while (p < line.size() && (line[p] == ' ' || line[p] == '\t')) ++p;
  std::string_view r = line.substr(p);
  while (!r.empty() && (r.back() == ' ' || r.back() == '\t')) r.remove_suffix(1);
  return r;
}

// Exact match, else a unique prefix (Cisco style abbreviations).
template <class Range>
int resolve(std::string_view word, const Range& names, bool* ambiguous) {
  *ambiguous = false;
  int found = -1, i = 0;
  for (const auto& n : names) {
    std::string_view name = n;
    if (name == word) return i;
    if (name.substr(0, word.size()) == word) {
      if (found >= 0) *ambiguous = true;
      found = i;
    }
    ++i;
  }
  return *ambiguous ? -1 : found;
}

std::string printable(std::string_view s, size_t max = 40) {
  std::string out;
  for (char c : s.substr(0, max)) {
    const unsigned char u = static_cast<unsigned char>(c);
    if (u >= 0x20 && u < 0x7F) {
      out += c;
    } else {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02x", u);
      out += buf;
    }
  }
  if (s.size() > max) out += "...";
  return out;
}

// Lines of a host text, each ending CRLF.
void append_lines(std::string& out, std::string_view text) {
  size_t p = 0;
  while (p < text.size()) {
    size_t nl = text.find('\n', p);
    if (nl == std::string_view::npos) nl = text.size();
    std::string_view line = text.substr(p, nl - p);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    out += line;
    out += "\r\n";
    p = nl + 1;
  }
}

std::string ok(std::string body = {}) { return body + "OK\r\n"; }
std::string err(std::string body, int code, std::string_view text) {
  return body + "ERR " + std::to_string(code) + " " + std::string(text) + "\r\n";
}

std::string pad(std::string s, size_t width) {
  if (s.size() < width) s.append(width - s.size(), ' ');
  return s;
}

std::vector<std::string_view> setting_keys() {
  std::vector<std::string_view> keys;
  for (const SettingSpec& s : setting_specs()) keys.push_back(s.key);
  return keys;
}

}  // namespace

Console::Console(ConsoleHost& host, Settings& running, ConfigStore* store, ConsoleOptions options)
    : host_(host), running_(running), store_(store), saved_(running), options_(std::move(options)) {}

std::string Console::banner() const {
  std::string s = "hullcap console. Type 'help' for the commands, Tab to complete.\r\n";
  if (!load_report_.empty()) s += load_report_ + "\r\n";
  return s + options_.prompt;
}

bool Console::unsaved_changes() const { return !(running_ == saved_); }

std::string Console::execute(std::string_view line) {
  if (line.size() > options_.max_line)
    return err({}, 7, "line longer than " + std::to_string(options_.max_line) + " characters; nothing done");
  for (size_t i = 0; i < line.size(); ++i) {
    const unsigned char u = static_cast<unsigned char>(line[i]);
    if ((u < 0x20 && u != '\t') || u >= 0x7F) {
      char buf[96];
      std::snprintf(buf, sizeof buf, "line contains byte 0x%02x at column %zu; nothing done", u, i + 1);
      return err({}, 8, buf);
    }
  }
  const std::vector<std::string_view> w = split_words(line);
  if (w.empty()) return {};
  bool amb = false;
  std::vector<std::string_view> names;
  for (const auto& c : kCommands) names.push_back(c.name);
  const int ci = resolve(w[0], names, &amb);
  if (ci < 0)
    return err({}, 1,
               std::string(amb ? "ambiguous command '" : "unknown command '") + printable(w[0]) + "' (try 'help')");
  const std::string_view cmd = kCommands[static_cast<size_t>(ci)].name;
  auto usage = [&](int code = 2) {
    return err({}, code, "usage: " + std::string(kCommands[static_cast<size_t>(ci)].usage));
  };

  if (cmd == "help" || cmd == "?") {
    std::string body;
    if (w.size() == 1) {
      for (const auto& c : kCommands) {
        if (c.name == "?") continue;
        body += "  " + pad(std::string(c.usage), 44) + std::string(c.summary) + "\r\n";
      }
      body += "Keys: Tab completes, Up/Down history, Left/Right/Home/End edit, Ctrl-C cancels.\r\n";
      body += "Commands and words may be abbreviated to a unique prefix (sh conf).\r\n";
      return ok(body);
    }
    if (w.size() > 2) return usage();
    const int hi = resolve(w[1], names, &amb);
    if (hi < 0) return err({}, 1, "no help for '" + printable(w[1]) + "'");
    const CommandInfo& c = kCommands[static_cast<size_t>(hi)];
    body += "usage: " + std::string(c.usage) + "\r\n  " + std::string(c.summary) + "\r\n";
    if (c.name == "set" || c.name == "get") {
      body += "Settings (key, type and range, unit, default, description; * = needs restart):\r\n";
      for (const SettingSpec& s : setting_specs()) {
        body += "  " + pad(std::string(s.key), 26) + pad(describe_range(s), 34) + "default " +
                pad(std::string(s.default_value.empty() ? "\"\"" : s.default_value), 10) + " " +
                std::string(s.description) + (s.restart ? " *" : "") + "\r\n";
      }
      body += "Integers accept 0x hex and k/M (250k, 1M); bools on/off.\r\n";
    }
    if (c.name == "show") body += "  config: every setting with its value, range and unit (* = unsaved)\r\n";
    return ok(body);
  }

  if (cmd == "show") {
    if (w.size() != 2) return usage();
    const int si = resolve(w[1], kShowWhat, &amb);
    if (si < 0) return err({}, 2, "show what? config|status|version|calibration|can");
    const std::string_view what = kShowWhat[static_cast<size_t>(si)];
    std::string body;
    if (what == "config") {
      for (const SettingSpec& s : setting_specs()) {
        const std::string v = running_.get_string(s.key);
        const bool changed = v != saved_.get_string(s.key);
        body += (changed ? "* " : "  ") + pad(std::string(s.key), 26) + "= " + pad(v.empty() ? "\"\"" : v, 14) +
                " [" + describe_range(s) + "] " + std::string(s.description) + (s.restart ? " (restart)" : "") +
                "\r\n";
      }
      body += unsaved_changes() ? "(* = changed, not saved: 'save' keeps, 'revert' drops)\r\n"
                                : "(running configuration = saved configuration)\r\n";
      if (!load_report_.empty()) body += load_report_ + "\r\n";
      return ok(body);
    }
    if (what == "status") {
      append_lines(body, host_.status_text());
      if (!load_report_.empty()) body += load_report_ + "\r\n";
      body += std::string("unsaved changes: ") + (unsaved_changes() ? "yes" : "no") + "\r\n";
      return ok(body);
    }
    if (what == "version") {
      append_lines(body, host_.version_text());
      return ok(body);
    }
    if (what == "calibration") {
      append_lines(body, host_.calibration_text());
      return ok(body);
    }
    // can
    const can::ProtocolConfig pc = running_.can_config();
    char buf[160];
    std::snprintf(buf, sizeof buf, "protocol: base 0x%03x (ids 0x%03x..0x%03x), %s, %u bit/s, divider %d, %s\r\n",
                  pc.base_id, pc.base_id, pc.base_id + can::kIdSpan - 1, pc.fd ? "CAN FD" : "classic", pc.bitrate,
                  pc.output_divider, pc.sync_trigger ? "on SYNC" : "free-running");
    body += buf;
    const double rate = running_.get_float("camera.fps") / pc.output_divider;
    std::snprintf(buf, sizeof buf, "worst-case bus load at %.1f poses/s: %.1f %%\r\n", rate, 100.0 * can::bus_load(pc, rate));
    body += buf;
    append_lines(body, host_.can_text());
    return ok(body);
  }

  if (cmd == "get") {
    if (w.size() != 2) return usage();
    auto v = running_.get(w[1]);
    if (!v) return err({}, 3, "unknown setting '" + printable(w[1]) + "' (help set lists them)");
    return ok(std::string(w[1]) + " = " + *v + "\r\n");
  }

  if (cmd == "set") {
    if (w.size() < 3) return usage();
    const std::string key(w[1]);
    const SettingSpec* spec = find_setting(key);
    if (!spec) return err({}, 3, "unknown setting '" + printable(key) + "' (help set lists them)");
    const std::string_view value = rest_after_words(line, 2);
    const std::string old = running_.get_string(key);
    if (Status st = running_.set(key, value); !st) return err({}, 4, st.error().text() + "; nothing changed");
    if (Status st = host_.apply_setting(key, running_); !st) {
      (void)running_.set(key, old);
      return err({}, 6, "the box refused it: " + st.error().text() + "; nothing changed");
    }
    std::string body = key + " = " + running_.get_string(key);
    if (spec->restart) body += " (takes effect after restart)";
    if (unsaved_changes()) body += " (not saved yet)";
    return ok(body + "\r\n");
  }

  auto reapply = [&](const Settings& before) {
    std::string notes;
    for (const std::string& key : running_.differences(before)) {
      if (Status st = host_.apply_setting(key, running_); !st) notes += "note: " + st.error().text() + "\r\n";
    }
    return notes;
  };

  if (cmd == "save") {
    if (w.size() != 1) return usage();
    if (!store_) return err({}, 5, "no configuration store on this box");
    if (Status st = store_->save(running_); !st) return err({}, 5, "save failed: " + st.error().text());
    saved_ = running_;
    return ok("saved (generation " + std::to_string(store_->generation()) + ")\r\n");
  }

  if (cmd == "revert") {
    if (w.size() != 1) return usage();
    const Settings before = running_;
    const size_t n = running_.differences(saved_).size();
    running_ = saved_;
    std::string body = reapply(before);
    return ok(body + "reverted " + std::to_string(n) + " setting(s) to the saved configuration\r\n");
  }

  if (cmd == "factory-reset") {
    if (w.size() != 1) return usage();
    const Settings before = running_;
    running_.reset_to_defaults();
    std::string body = reapply(before);
    if (store_) {
      if (Status st = store_->save(running_); !st) {
        running_ = before;
        (void)reapply(Settings(running_));
        return err(body, 5, "factory reset not saved: " + st.error().text() + "; nothing changed");
      }
    }
    saved_ = running_;
    return ok(body + "all settings at their defaults" + (store_ ? ", saved\r\n" : "\r\n"));
  }

  if (cmd == "background") {
    if (w.size() != 2) return usage();
    static constexpr std::array<std::string_view, 1> kWhat = {"learn"};
    if (resolve(w[1], kWhat, &amb) < 0) return usage();
    if (Status st = host_.learn_background(); !st) return err({}, 6, st.error().text());
    return ok("learning the background from " + running_.get_string("background.frames") +
              " frames: keep the area empty\r\n");
  }

  if (cmd == "performer") {
    if (w.size() < 2 || w.size() > 3) return usage();
    static constexpr std::array<std::string_view, 2> kWhat = {"calibrate", "keep"};
    const int pi = resolve(w[1], kWhat, &amb);
    if (pi < 0) return usage();
    if (pi == 0) {
      int sets = 5;
      if (w.size() == 3) {
        const std::string text(w[2]);
        char* end = nullptr;
        const long v = std::strtol(text.c_str(), &end, 10);
        if (text.empty() || *end || v < 1 || v > 50) return err({}, 2, "SETS: expected 1..50, got '" + printable(text) + "'");
        sets = int(v);
      }
      if (Status st = host_.calibrate_performer(sets); !st) return err({}, 6, st.error().text());
      return ok("calibrating the performer from the next " + std::to_string(sets) +
                " sets with the person tracked: keep them moving naturally; 'show status' shows the estimate, "
                "'performer keep' puts it in the settings\r\n");
    }
    if (w.size() != 2) return usage();
    fit::PerformerBuild b;
    if (!host_.calibrated_performer(b))
      return err({}, 6, "no performer calibration has finished ('performer calibrate' first)");
    const Settings before = running_;
    const std::pair<const char*, double> values[] = {{"performer.stature_m", b.stature_m},
                                                     {"performer.arm_scale", b.arm_scale},
                                                     {"performer.leg_scale", b.leg_scale},
                                                     {"performer.girth_scale", b.girth_scale}};
    for (const auto& [key, v] : values) {
      char text[32];
      std::snprintf(text, sizeof text, "%.3f", v);
      if (Status st = running_.set(key, text); !st) {
        running_ = before;
        return err({}, 4, st.error().text() + "; nothing changed");
      }
    }
    std::string body = reapply(before);
    for (const auto& [key, v] : values) body += std::string(key) + " = " + running_.get_string(key) + "\r\n";
    if (unsaved_changes()) body += "(not saved yet: 'save' keeps them)\r\n";
    return ok(body);
  }

  if (cmd == "record") {
    if (w.size() != 2) return usage();
    static constexpr std::array<std::string_view, 2> kWhat = {"start", "stop"};
    const int ri = resolve(w[1], kWhat, &amb);
    if (ri < 0) return usage();
    Status st = ri == 0 ? host_.record_start() : host_.record_stop();
    if (!st) return err({}, 6, st.error().text());
    return ok(ri == 0 ? "recording to " + running_.get_string("record.path") + "\r\n" : "recording stopped\r\n");
  }

  if (cmd == "restart") {
    if (w.size() > 2) return usage();
    if (w.size() == 2 && w[1] != "force") return usage();
    if (w.size() == 1 && unsaved_changes())
      return err({}, 6, "unsaved changes would be lost: 'save' or 'revert' first, or 'restart force'");
    if (Status st = host_.restart(); !st) return err({}, 6, st.error().text());
    return ok("restarting\r\n");
  }
  return err({}, 1, "unknown command");
}

// ---------------------------------------------------------------- completion

std::vector<std::string> Console::completions(std::string_view line) const {
  std::vector<std::string> out;
  const std::vector<std::string_view> w = split_words(line);
  const bool new_word = line.empty() || line.back() == ' ' || line.back() == '\t';
  const size_t index = new_word ? w.size() : w.size() - 1;
  const std::string_view prefix = new_word ? std::string_view() : w.back();
  std::vector<std::string_view> pool;
  auto command_of = [&]() -> std::string_view {
    bool amb = false;
    std::vector<std::string_view> names;
    for (const auto& c : kCommands) names.push_back(c.name);
    const int ci = resolve(w[0], names, &amb);
    return ci < 0 ? std::string_view() : kCommands[static_cast<size_t>(ci)].name;
  };
  if (index == 0) {
    for (const auto& c : kCommands)
      if (c.name != "?") pool.push_back(c.name);
  } else {
    const std::string_view cmd = command_of();
    if (index == 1) {
      if (cmd == "show") pool.assign(kShowWhat.begin(), kShowWhat.end());
      else if (cmd == "get" || cmd == "set") pool = setting_keys();
      else if (cmd == "help") {
        for (const auto& c : kCommands)
          if (c.name != "?") pool.push_back(c.name);
      } else if (cmd == "record") pool = {"start", "stop"};
      else if (cmd == "background") pool = {"learn"};
      else if (cmd == "performer") pool = {"calibrate", "keep"};
      else if (cmd == "restart") pool = {"force"};
    } else if (index == 2 && cmd == "set") {
      const SettingSpec* spec = find_setting(w[1]);
      if (spec && spec->type == SettingType::kBool) pool = {"on", "off"};
      if (spec && spec->type == SettingType::kEnum) {
        std::string_view ch = spec->choices;
        size_t p = 0;
        while (p <= ch.size()) {
          size_t bar = ch.find('|', p);
          if (bar == std::string_view::npos) bar = ch.size();
          pool.push_back(ch.substr(p, bar - p));
          p = bar + 1;
        }
      }
    }
  }
  for (std::string_view c : pool)
    if (c.substr(0, prefix.size()) == prefix) out.emplace_back(c);
  return out;
}

// ---------------------------------------------------------------- line editor

void Console::redraw(std::string& out) {
  out += "\r";
  out += options_.prompt;
  out += line_;
  out += "\x1b[K";
  if (cursor_ < line_.size()) out += "\x1b[" + std::to_string(line_.size() - cursor_) + "D";
}

void Console::feed(std::string_view input, std::string& out) {
  for (char ch : input) handle_byte(static_cast<unsigned char>(ch), out);
}

void Console::notify(std::string_view message, std::string& out) {
  out += "\r\x1b[K";
  append_lines(out, message);
  redraw(out);
}

void Console::history_step(int direction, std::string& out) {
  if (history_.empty()) {
    out += "\a";
    return;
  }
  if (direction < 0) {
    if (history_pos_ == -1) {
      pending_line_ = line_;
      history_pos_ = static_cast<int>(history_.size()) - 1;
    } else if (history_pos_ > 0) {
      --history_pos_;
    } else {
      out += "\a";
      return;
    }
    line_ = history_[static_cast<size_t>(history_pos_)];
  } else {
    if (history_pos_ == -1) {
      out += "\a";
      return;
    }
    ++history_pos_;
    if (history_pos_ >= static_cast<int>(history_.size())) {
      history_pos_ = -1;
      line_ = pending_line_;
    } else {
      line_ = history_[static_cast<size_t>(history_pos_)];
    }
  }
  cursor_ = line_.size();
  overflow_ = false;
  bad_byte_ = -1;
  redraw(out);
}

void Console::handle_escape(char final_byte, std::string& out) {
  const std::string params = csi_params_;
  switch (final_byte) {
    case 'A': history_step(-1, out); return;
    case 'B': history_step(+1, out); return;
    case 'C':
      if (cursor_ < line_.size()) {
        ++cursor_;
        out += "\x1b[C";
      }
      return;
    case 'D':
      if (cursor_ > 0) {
        --cursor_;
        out += "\x1b[D";
      }
      return;
    case 'H': cursor_ = 0; redraw(out); return;
    case 'F': cursor_ = line_.size(); redraw(out); return;
    case '~':
      if (params == "1" || params == "7") {
        cursor_ = 0;
        redraw(out);
      } else if (params == "4" || params == "8") {
        cursor_ = line_.size();
        redraw(out);
      } else if (params == "3" && cursor_ < line_.size()) {
        line_.erase(cursor_, 1);
        redraw(out);
      }
      return;
    default: return;  // other sequences (F-keys, ...) ignored
  }
}

void Console::enter(std::string& out) {
  out += "\r\n";
  std::string reply;
  if (overflow_) {
    reply = err({}, 7, "line longer than " + std::to_string(options_.max_line) + " characters; nothing done");
  } else if (bad_byte_ >= 0) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "line contained byte 0x%02x at column %zu; nothing done", bad_byte_, bad_column_);
    reply = err({}, 8, buf);
  } else {
    const std::vector<std::string_view> w = split_words(line_);
    if (!w.empty()) {
      if (history_.empty() || history_.back() != line_) history_.push_back(line_);
      while (history_.size() > options_.history) history_.pop_front();
      reply = execute(line_);
    }
  }
  out += reply;
  line_.clear();
  cursor_ = 0;
  overflow_ = false;
  bad_byte_ = -1;
  history_pos_ = -1;
  pending_line_.clear();
  out += options_.prompt;
}

void Console::tab(std::string& out) {
  const bool second = last_was_tab_;
  if (cursor_ != line_.size() || overflow_) {
    out += "\a";
    return;
  }
  std::vector<std::string> cands = completions(line_);
  if (cands.empty()) {
    out += "\a";
    return;
  }
  const bool new_word = line_.empty() || line_.back() == ' ';
  size_t word_start = line_.size();
  if (!new_word) {
    while (word_start > 0 && line_[word_start - 1] != ' ') --word_start;
  }
  const std::string typed = line_.substr(word_start);
  std::string common = cands[0];
  for (const std::string& c : cands) {
    size_t k = 0;
    while (k < common.size() && k < c.size() && common[k] == c[k]) ++k;
    common.resize(k);
  }
  std::string insert;
  if (cands.size() == 1) insert = cands[0].substr(typed.size()) + " ";
  else if (common.size() > typed.size()) insert = common.substr(typed.size());
  if (line_.size() + insert.size() > options_.max_line) {
    out += "\a";
    return;
  }
  if (!insert.empty()) {
    line_ += insert;
    cursor_ = line_.size();
    out += insert;
    return;
  }
  // Several candidates and nothing more in common: list them (at once on
  // the second Tab, as shells do; a bell on the first).
  if (!second) {
    out += "\a";
    last_was_tab_ = true;
    return;
  }
  out += "\r\n";
  std::string row;
  for (const std::string& c : cands) {
    if (row.size() + c.size() + 2 > 78) {
      out += row + "\r\n";
      row.clear();
    }
    row += c + "  ";
  }
  if (!row.empty()) out += row + "\r\n";
  redraw(out);
}

void Console::handle_byte(unsigned char c, std::string& out) {
  const bool was_tab = last_was_tab_;
  last_was_tab_ = false;
  // Escape sequences: ESC [ params final, ESC O final.
  if (esc_ == Esc::kEsc) {
    if (c == '[') {
      esc_ = Esc::kCsi;
      csi_params_.clear();
    } else if (c == 'O') {
      esc_ = Esc::kSs3;
    } else {
      esc_ = Esc::kNone;  // a lone ESC (or Alt-key): ignored
    }
    return;
  }
  if (esc_ == Esc::kCsi) {
    if ((c >= '0' && c <= '9') || c == ';') {
      if (csi_params_.size() < 16) csi_params_ += static_cast<char>(c);
      return;
    }
    esc_ = Esc::kNone;
    if (c >= 0x40 && c <= 0x7E) handle_escape(static_cast<char>(c), out);
    return;
  }
  if (esc_ == Esc::kSs3) {
    esc_ = Esc::kNone;
    csi_params_.clear();
    if (c >= 0x40 && c <= 0x7E) handle_escape(static_cast<char>(c), out);
    return;
  }
  if (c == '\n' && last_was_cr_) {  // CR LF: one Enter
    last_was_cr_ = false;
    return;
  }
  last_was_cr_ = c == '\r';
  switch (c) {
    case 0x1B: esc_ = Esc::kEsc; return;
    case '\r':
    case '\n': enter(out); return;
    case 0x7F:
    case 0x08:
      if (cursor_ == 0) {
        out += "\a";
        return;
      }
      line_.erase(cursor_ - 1, 1);
      --cursor_;
      if (cursor_ == line_.size()) out += "\b \b";
      else redraw(out);
      return;
    case '\t':
      last_was_tab_ = was_tab;
      tab(out);
      if (!out.empty() && out.back() != '\a') last_was_tab_ = false;
      return;
    case 0x01: cursor_ = 0; redraw(out); return;                     // Ctrl-A
    case 0x05: cursor_ = line_.size(); redraw(out); return;          // Ctrl-E
    case 0x02: handle_escape('D', out); return;                      // Ctrl-B
    case 0x06: handle_escape('C', out); return;                      // Ctrl-F
    case 0x10: history_step(-1, out); return;                        // Ctrl-P
    case 0x0E: history_step(+1, out); return;                        // Ctrl-N
    case 0x15: line_.erase(0, cursor_); cursor_ = 0; overflow_ = false; bad_byte_ = -1; redraw(out); return;  // Ctrl-U
    case 0x0B: line_.erase(cursor_); redraw(out); return;            // Ctrl-K
    case 0x0C: out += "\x1b[2J\x1b[H"; redraw(out); return;          // Ctrl-L
    case 0x03:                                                       // Ctrl-C
      out += "^C\r\n";
      line_.clear();
      cursor_ = 0;
      overflow_ = false;
      bad_byte_ = -1;
      history_pos_ = -1;
      out += options_.prompt;
      return;
    default: break;
  }
  if (c < 0x20 || c >= 0x7F) {
    // Binary garbage / other control characters: not inserted; the line is
    // refused at Enter so that nothing half-understood is executed.
    if (bad_byte_ < 0) {
      bad_byte_ = c;
      bad_column_ = cursor_ + 1;
    }
    out += "\a";
    return;
  }
  if (line_.size() >= options_.max_line) {
    overflow_ = true;
    out += "\a";
    return;
  }
  line_.insert(cursor_, 1, static_cast<char>(c));
  ++cursor_;
  if (cursor_ == line_.size()) out += static_cast<char>(c);
  else redraw(out);
}

}  // namespace hullcap::fw
