// The serial console: commands and replies, the running/saved model, and
// the line editor fed byte by byte as a terminal sends them. Bad input of
// every kind gives an ERR and changes nothing. (The same console is driven
// through a real pseudo-terminal by tests/tools/test_console_pty.py.)
#include <catch2/catch.hpp>

#include <algorithm>

#include <cstdlib>
#include <string>

#include "config_store.hpp"
#include "console.hpp"
#include "hullcap/hal/file_io.hpp"

using namespace hullcap;
using namespace hullcap::fw;

namespace {

// The host side as a recorder: the console under test is the real one.
struct RecordingHost : ConsoleHost {
  std::string status_text() override { return "state: test\nframes: 0\n"; }
  std::string version_text() override { return "hullcap test\n"; }
  std::string calibration_text() override { return "rig: none\n"; }
  std::string can_text() override { return "bus: test\n"; }
  Status learn_background() override {
    ++learns;
    return {};
  }
  Status record_start() override {
    if (recording) return make_error("record", "", "already recording");
    recording = true;
    return {};
  }
  Status record_stop() override {
    recording = false;
    return {};
  }
  Status restart() override {
    ++restarts;
    return {};
  }
  Status apply_setting(std::string_view key, const Settings& s) override {
    applied.emplace_back(key);
    if (key == "mode" && s.get_string("mode") == "full" && refuse_full) return make_error("fit", "", "busy");
    return {};
  }
  Status calibrate_performer(int sets) override {
    calibrate_sets = sets;
    return {};
  }
  bool calibrated_performer(fit::PerformerBuild& out) override {
    if (!has_build) return false;
    out = build;
    return true;
  }
  int learns = 0, restarts = 0, calibrate_sets = 0;
  bool recording = false, refuse_full = false, has_build = false;
  fit::PerformerBuild build;
  std::vector<std::string> applied;
};

std::string fresh_dir(const std::string& name) {
  const std::string dir = std::string(HULLCAP_TEST_TMP) + "/" + name;
  REQUIRE(std::system(("rm -rf '" + dir + "'").c_str()) == 0);
  return dir;
}

std::string last_line(const std::string& reply) {
  std::string r = reply;
  while (!r.empty() && (r.back() == '\n' || r.back() == '\r')) r.pop_back();
  const size_t p = r.rfind("\r\n");
  return p == std::string::npos ? r : r.substr(p + 2);
}

struct Fixture {
  explicit Fixture(const std::string& name) : store(fresh_dir(name)) { (void)store.load(running); }
  RecordingHost host;
  Settings running;
  ConfigStore store;
  Console console{host, running, &store};
  std::string type(std::string_view bytes) {
    std::string out;
    console.feed(bytes, out);
    return out;
  }
};

}  // namespace

TEST_CASE("commands reply with OK or ERR <code> <text>") {
  Fixture f("console_cmds");
  Console& c = f.console;
  CHECK(last_line(c.execute("help")) == "OK");
  CHECK(c.execute("help").find("set KEY VALUE") != std::string::npos);
  const std::string hs = c.execute("help set");
  CHECK(hs.find("can.bitrate") != std::string::npos);
  CHECK(hs.find("int 125000..1000000 bit/s") != std::string::npos);
  CHECK(hs.find("voxel edge length") != std::string::npos);
  CHECK(last_line(c.execute("show config")) == "OK");
  CHECK(c.execute("show config").find("voxel_mm") != std::string::npos);
  CHECK(c.execute("show status").find("state: test") != std::string::npos);
  CHECK(c.execute("show version").find("hullcap test") != std::string::npos);
  CHECK(c.execute("show calibration").find("rig: none") != std::string::npos);
  const std::string can = c.execute("show can");
  CHECK(can.find("base 0x100") != std::string::npos);
  CHECK(can.find("worst-case bus load at 25.0 poses/s: 6.1 %") != std::string::npos);
  CHECK(c.execute("get can.bitrate") == "can.bitrate = 500000\r\nOK\r\n");
  CHECK(c.execute("sh conf").find("voxel_mm") != std::string::npos);  // unique prefixes
  CHECK(last_line(c.execute("background learn")) == "OK");
  CHECK(f.host.learns == 1);
  CHECK(last_line(c.execute("record start")) == "OK");
  CHECK(last_line(c.execute("record start")) == "ERR 6 record: already recording");
  CHECK(last_line(c.execute("record stop")) == "OK");
  CHECK(c.execute("") == "");
}

TEST_CASE("performer calibrate / keep: the estimate into the settings performer.*, unsaved until save") {
  Fixture f("console_performer");
  Console& c = f.console;
  CHECK(last_line(c.execute("performer calibrate")) == "OK");
  CHECK(f.host.calibrate_sets == 5);
  CHECK(last_line(c.execute("perf cal 12")) == "OK");
  CHECK(f.host.calibrate_sets == 12);
  CHECK(last_line(c.execute("performer calibrate 0")).rfind("ERR 2", 0) == 0);
  CHECK(last_line(c.execute("performer calibrate x")).rfind("ERR 2", 0) == 0);
  CHECK(last_line(c.execute("performer keep")) ==
        "ERR 6 no performer calibration has finished ('performer calibrate' first)");
  CHECK(c.execute("get performer.stature_m") == "performer.stature_m = 1.8\r\nOK\r\n");
  f.host.has_build = true;
  f.host.build = fit::PerformerBuild{1.9624, 0.992, 0.985, 1.04};
  const std::string kept = c.execute("performer keep");
  CHECK(last_line(kept) == "OK");
  CHECK(kept.find("performer.stature_m = 1.962") != std::string::npos);
  CHECK(kept.find("not saved yet") != std::string::npos);
  CHECK(f.running.get_float("performer.stature_m") == Approx(1.962));
  CHECK(f.running.get_float("performer.girth_scale") == Approx(1.04));
  CHECK(std::count(f.host.applied.begin(), f.host.applied.end(), "performer.leg_scale") == 1);  // applied live
  CHECK(c.unsaved_changes());
  CHECK(last_line(c.execute("save")) == "OK");
  Settings reloaded;
  (void)f.store.load(reloaded);
  CHECK(reloaded.get_float("performer.arm_scale") == Approx(0.992));
  // Out of the settings' range: refused, nothing changed.
  f.host.build.girth_scale = 2.0;
  CHECK(last_line(c.execute("performer keep")).rfind("ERR 4", 0) == 0);
  CHECK(f.running.get_float("performer.girth_scale") == Approx(1.04));
  CHECK(f.running.get_float("performer.stature_m") == Approx(1.962));
}

TEST_CASE("set / save / revert / factory-reset follow running vs saved") {
  Fixture f("console_model");
  Console& c = f.console;
  CHECK(c.execute("set can.bitrate 250k") == "can.bitrate = 250000 (takes effect after restart) (not saved yet)\r\nOK\r\n");
  CHECK(c.unsaved_changes());
  CHECK(c.execute("show config").find("* can.bitrate") != std::string::npos);
  CHECK(last_line(c.execute("restart")).rfind("ERR 6 unsaved changes", 0) == 0);
  CHECK(f.host.restarts == 0);
  CHECK(last_line(c.execute("revert")) == "OK");
  CHECK(f.running.get_int("can.bitrate") == 500000);
  CHECK(last_line(c.execute("set voxel_mm 30")) == "OK");
  CHECK(last_line(c.execute("save")) == "OK");
  CHECK_FALSE(c.unsaved_changes());
  {
    Settings s;
    CHECK(ConfigStore(f.store.folder()).load(s).generation == 1);
    CHECK(s.get_int("voxel_mm") == 30);
  }
  CHECK(last_line(c.execute("set voxel_mm 45")) == "OK");
  CHECK(last_line(c.execute("revert")) == "OK");
  CHECK(f.running.get_int("voxel_mm") == 30);
  CHECK(last_line(c.execute("factory-reset")) == "OK");
  CHECK(f.running.get_int("voxel_mm") == 40);
  Settings s;
  ConfigStore(f.store.folder()).load(s);
  CHECK(s == Settings());
  CHECK(last_line(c.execute("restart")) == "OK");
  CHECK(f.host.restarts == 1);
}

TEST_CASE("bad commands and values: a clear ERR and nothing changed") {
  Fixture f("console_bad");
  Console& c = f.console;
  const Settings before = f.running;
  CHECK(last_line(c.execute("frobnicate")) == "ERR 1 unknown command 'frobnicate' (try 'help')");
  CHECK(last_line(c.execute("s voxel_mm 30")) == "ERR 1 ambiguous command 's' (try 'help')");
  CHECK(last_line(c.execute("get nope")) == "ERR 3 unknown setting 'nope' (help set lists them)");
  CHECK(last_line(c.execute("set voxel_mm 10")) ==
        "ERR 4 setting:voxel_mm: out of range: int 25..60 mm; nothing changed");
  CHECK(last_line(c.execute("set can.bitrate 3M")).rfind("ERR 4 ", 0) == 0);
  CHECK(last_line(c.execute("set mode fast")) == "ERR 4 setting:mode: expected one of obe|full; nothing changed");
  CHECK(last_line(c.execute("set voxel_mm")) == "ERR 2 usage: set KEY VALUE");
  CHECK(last_line(c.execute("show")) == "ERR 2 usage: show config|status|version|calibration|can");
  CHECK(last_line(c.execute("record sideways")) == "ERR 2 usage: record start|stop");
  CHECK(last_line(c.execute(std::string(300, 'x'))).rfind("ERR 7 ", 0) == 0);
  CHECK(last_line(c.execute(std::string("set mode \xff\xfe", 11))).rfind("ERR 8 line contains byte 0xff", 0) == 0);
  f.host.refuse_full = true;
  CHECK(last_line(c.execute("set mode full")) == "ERR 6 the box refused it: fit: busy; nothing changed");
  CHECK(f.running == before);
  CHECK_FALSE(c.unsaved_changes());
}

TEST_CASE("the line editor: echo, backspace, cursor keys, Home/End, Delete, Ctrl-U/C") {
  Fixture f("console_edit");
  std::string out = f.type("get can.bitratX\x7f" "e\r");
  CHECK(out.find("can.bitrate = 500000\r\nOK\r\nhullcap> ") != std::string::npos);
  // left arrow twice, insert, right arrow: "get voxl_mm" -> "get voxel_mm"
  out = f.type("get voxl_mm\x1b[D\x1b[D\x1b[D\x1b[De\x1b[C\r");
  CHECK(out.find("voxel_mm = 40\r\nOK") != std::string::npos);
  // Home, then type the command in front; End; Delete at end does nothing
  out = f.type(" mode\x1b[Hget\x1b[F\x1b[3~\r");
  CHECK(out.find("mode = obe\r\nOK") != std::string::npos);
  // Ctrl-U kills the line, Ctrl-C cancels
  out = f.type("set voxel_mm 25\x15get mode\r");
  CHECK(out.find("mode = obe\r\nOK") != std::string::npos);
  CHECK(f.running.get_int("voxel_mm") == 40);
  out = f.type("set voxel_mm 25\x03");
  CHECK(out.find("^C\r\nhullcap> ") != std::string::npos);
  CHECK(f.running.get_int("voxel_mm") == 40);
  // CR LF is one Enter, not two
  out = f.type("get mode\r\n");
  CHECK(out.find("OK\r\nhullcap> ") != std::string::npos);
  CHECK(out.find("hullcap> hullcap> ") == std::string::npos);
}

TEST_CASE("history with up/down arrows") {
  Fixture f("console_history");
  f.type("get mode\r");
  f.type("get voxel_mm\r");
  std::string out = f.type("\x1b[A\x1b[A\r");  // two up: "get mode"
  CHECK(out.find("mode = obe") != std::string::npos);
  // history is now: get mode, get voxel_mm, get mode. Up x3 stops at the
  // oldest (bell), down goes one newer: "get voxel_mm"
  out = f.type("\x1b[A\x1b[A\x1b[A\x1b[A\x1b[B\r");
  CHECK(out.find("voxel_mm = 40") != std::string::npos);
  out = f.type("get ca\x1b[A\x1b[B\x1b[B");  // browsing and back keeps the typed line
  out = f.type("n.fd\r");
  CHECK(out.find("can.fd = off") != std::string::npos);
  CHECK(f.console.history().size() == 5);
}

TEST_CASE("Tab completes commands, sub-words, keys and enum values") {
  Fixture f("console_tab");
  std::string out = f.type("sh\t");
  CHECK(out == "show ");
  out = f.type("con\t\r");
  CHECK(out.find("config ") == 0);
  CHECK(out.find("voxel_mm") != std::string::npos);
  out = f.type("get can.bit\t\r");
  CHECK(out.find("get can.bitrate ") == 0);
  CHECK(out.find("can.bitrate = 500000") != std::string::npos);
  out = f.type("set mode f\t\r");
  CHECK(out.find("set mode full ") == 0);
  CHECK(f.running.get_string("mode") == "full");
  // ambiguous: bell first, the list on the second Tab
  out = f.type("get can.s\t");
  CHECK(out == "get can.sync_");
  out = f.type("\t");
  CHECK(out == "\a");
  out = f.type("\t");
  CHECK(out.find("can.sync_trigger") != std::string::npos);
  CHECK(out.find("can.sync_id") != std::string::npos);
  CHECK(f.console.completions("re").size() == 3);  // record, restart, revert
}

TEST_CASE("garbage, control characters and overlong lines at the keyboard change nothing") {
  Fixture f("console_garbage");
  const Settings before = f.running;
  std::string noise;
  for (int i = 0; i < 4096; ++i) noise += static_cast<char>((i * 7919 + 13) & 0xFF);
  std::string out = f.type(noise);
  out += f.type("\r");
  CHECK(f.running == before);
  // an overlong line (pasted) is refused as a whole
  out = f.type(std::string(400, 'a') + "\r");
  CHECK(out.find("ERR 7 line longer than 256 characters; nothing done") != std::string::npos);
  out = f.type(std::string("set voxel_mm 3\x1f" "0\r"));
  INFO(out);
  CHECK(out.find("ERR 8 line contained byte 0x1f at column 15; nothing done") != std::string::npos);
  CHECK(f.running == before);
  out = f.type("get mode\r");
  CHECK(out.find("mode = obe\r\nOK") != std::string::npos);  // still usable
}

TEST_CASE("notify prints above the input line and redraws it") {
  Fixture f("console_notify");
  f.type("get mo");
  std::string out;
  f.console.notify("event: tracking lost", out);
  CHECK(out == "\r\x1b[Kevent: tracking lost\r\n\rhullcap> get mo\x1b[K");
}
