// The configuration store never loses the last saved configuration:
// every byte of the stored file corrupted, every truncation, a writer killed
// (SIGKILL) at random moments of save(). Plus the settings registry.
#include <catch2/catch.hpp>

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <random>
#include <sstream>
#include <string>

#include "config_store.hpp"
#include "hullcap/core/config_format.hpp"
#include "hullcap/hal/file_io.hpp"
#include "settings.hpp"

using namespace hullcap;
using namespace hullcap::fw;

namespace {

std::string fresh_dir(const std::string& name) {
  const std::string dir = std::string(HULLCAP_TEST_TMP) + "/" + name;
  std::string cmd = "rm -rf '" + dir + "'";
  REQUIRE(std::system(cmd.c_str()) == 0);
  REQUIRE(hal::make_directories(dir).ok());
  return dir;
}

std::string slurp(const std::string& path) {
  auto r = hal::read_file(path);
  REQUIRE(r.ok());
  return *r;
}

// Overwrite in place (no truncate-to-zero: ext4 would flush on every close).
void put(const std::string& path, const std::string& bytes) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT, 0644);
  REQUIRE(fd >= 0);
  REQUIRE(::pwrite(fd, bytes.data(), bytes.size(), 0) == static_cast<ssize_t>(bytes.size()));
  REQUIRE(::ftruncate(fd, static_cast<off_t>(bytes.size())) == 0);
  ::close(fd);
}

Settings settings_x() {
  Settings s;
  REQUIRE(s.set("voxel_mm", "35").ok());
  REQUIRE(s.set("can.bitrate", "250k").ok());
  REQUIRE(s.set("mode", "full").ok());
  return s;
}
Settings settings_y() {
  Settings s = settings_x();
  REQUIRE(s.set("voxel_mm", "50").ok());
  REQUIRE(s.set("can.base_id", "0x200").ok());
  return s;
}

}  // namespace

TEST_CASE("settings validate, canonicalize and refuse bad values without change") {
  Settings s;
  CHECK(s.get_int("can.bitrate") == 500000);
  CHECK(s.set("can.bitrate", "1M").ok());
  CHECK(s.get_int("can.bitrate") == 1000000);
  CHECK(s.set("can.bitrate", "125k").ok());
  CHECK(*s.get("can.bitrate") == "125000");
  const Settings before = s;
  for (auto [k, v] : {std::pair{"can.bitrate", "2M"}, {"can.bitrate", "100k"}, {"can.bitrate", "fast"},
                      {"voxel_mm", "24"}, {"voxel_mm", "61"}, {"voxel_mm", "40.5"}, {"mode", "fast"},
                      {"can.fd", "maybe"}, {"can.base_id", "0x7f0"}, {"background.alpha_tol", "nan"},
                      {"background.alpha_tol", "1e9"}, {"can.iface", ""}, {"can.iface", "a_very_long_interface_name"},
                      {"camera.devices", "/dev/video0\x01"}, {"can.sync_id", "0x100"}}) {
    auto st = s.set(k, v);
    CHECK_FALSE(st.ok());
    if (!st.ok()) CHECK(st.error().where == k);
  }
  CHECK(s == before);
  CHECK_FALSE(s.set("no.such.key", "1").ok());
  CHECK(s.set("can.base_id", "512").ok());
  CHECK(*s.get("can.base_id") == "0x200");
  CHECK(s.set("can.fd", "ON").ok());
  CHECK(s.get_bool("can.fd"));
  CHECK(s.can_config().base_id == 0x200);
  // every default is valid for its own spec
  for (const SettingSpec& spec : setting_specs()) {
    auto v = canonical_value(spec, spec.default_value);
    CHECK(v.ok());
    if (v.ok()) CHECK(*v == spec.default_value);
    CHECK_FALSE(spec.description.empty());
  }
}

TEST_CASE("save and load round-trip, alternating slots with rising generations") {
  const std::string dir = fresh_dir("store_roundtrip");
  ConfigStore store(dir);
  Settings s;
  LoadReport r = store.load(s);
  CHECK(r.source == LoadSource::kDefaults);
  CHECK(r.first_boot);
  CHECK_FALSE(r.fallback);
  CHECK(s == Settings());
  REQUIRE(store.save(settings_x()).ok());
  REQUIRE(store.save(settings_y()).ok());
  REQUIRE(store.save(settings_x()).ok());
  ConfigStore again(dir);
  Settings t;
  r = again.load(t);
  CHECK(r.source == LoadSource::kSlotA);  // generations 1 (A), 2 (B), 3 (A)
  CHECK(r.generation == 3);
  CHECK(t == settings_x());
  REQUIRE(again.save(settings_y()).ok());
  CHECK(again.generation() == 4);
  Settings u;
  r = ConfigStore(dir).load(u);
  CHECK(r.source == LoadSource::kSlotB);
  CHECK(u == settings_y());
}

TEST_CASE("corrupting or truncating the newest slot at every byte offset falls back to the previous save") {
  const std::string dir = fresh_dir("store_corrupt");
  ConfigStore store(dir);
  REQUIRE(store.save(settings_x()).ok());  // slot A, gen 1
  REQUIRE(store.save(settings_y()).ok());  // slot B, gen 2 (newest)
  const std::string newest = store.slot_path(1);
  const std::string older = store.slot_path(0);
  const std::string good_newest = slurp(newest);
  const std::string good_older = slurp(older);
  long checked = 0;
  for (size_t i = 0; i < good_newest.size(); ++i) {
    for (int mode = 0; mode < 3; ++mode) {
      std::string bad = good_newest;
      if (mode == 0) bad[i] = static_cast<char>(bad[i] ^ 0x01);
      else if (mode == 1) bad[i] = static_cast<char>(0xFF);
      else bad.resize(i);  // torn write: only the first i bytes reached the disk
      if (bad == good_newest) continue;
      put(newest, bad);
      Settings s;
      const LoadReport r = ConfigStore(dir).load(s);
      // the previous save (X) is what survives; never defaults, never half of Y
      CHECK(s == settings_x());
      CHECK(r.source == LoadSource::kSlotA);
      CHECK(r.fallback);
      CHECK(r.summary().find("slot B unusable") != std::string::npos);
      ++checked;
    }
  }
  CHECK(checked > 2 * static_cast<long>(good_newest.size()));
  put(newest, good_newest);
  // corrupting the older slot never hides the newest
  for (size_t i = 0; i < good_older.size(); i += 3) {
    std::string bad = good_older;
    bad.resize(i);
    put(older, bad);
    Settings s;
    const LoadReport r = ConfigStore(dir).load(s);
    CHECK(s == settings_y());
    CHECK(r.source == LoadSource::kSlotB);
  }
  // both gone bad: defaults, and the report says so loudly
  put(older, "garbage\n");
  put(newest, std::string("\x00\x01\x02", 3));
  Settings s;
  const LoadReport r = ConfigStore(dir).load(s);
  CHECK(r.source == LoadSource::kDefaults);
  CHECK(r.fallback);
  CHECK_FALSE(r.first_boot);
  CHECK(r.summary().find("WARNING no valid saved configuration") != std::string::npos);
  CHECK(s == Settings());
  // and the next save does not fail because of the junk
  ConfigStore st(dir);
  Settings t;
  (void)st.load(t);
  REQUIRE(st.save(settings_x()).ok());
  Settings w;
  CHECK(ConfigStore(dir).load(w).source != LoadSource::kDefaults);
  CHECK(w == settings_x());
}

TEST_CASE("after a save, the next save never writes over the slot it is falling back on") {
  const std::string dir = fresh_dir("store_alternate");
  ConfigStore store(dir);
  REQUIRE(store.save(settings_x()).ok());
  REQUIRE(store.save(settings_y()).ok());
  // Newest (B) gets corrupted; the box boots from A. The next save must go to
  // B (the bad one), keeping A until the new save is complete.
  put(store.slot_path(1), "torn");
  ConfigStore booted(dir);
  Settings s;
  REQUIRE(booted.load(s).source == LoadSource::kSlotA);
  const std::string a_before = slurp(store.slot_path(0));
  Settings z = settings_x();
  REQUIRE(z.set("voxel_mm", "60").ok());
  REQUIRE(booted.save(z).ok());
  CHECK(slurp(store.slot_path(0)) == a_before);
  Settings t;
  const LoadReport r = ConfigStore(dir).load(t);
  CHECK(t == z);
  CHECK(r.source == LoadSource::kSlotB);
}

TEST_CASE("values that no longer validate keep their defaults and are reported") {
  const std::string dir = fresh_dir("store_values");
  ConfigStore store(dir);
  REQUIRE(store.save(settings_x()).ok());
  // A CRC-valid file (e.g. from another firmware version) with a bad value
  // and an unknown key.
  std::string text = slurp(store.slot_path(0));
  auto body_end = text.rfind("crc32 ");
  std::string body = text.substr(0, body_end);
  body.replace(body.find("voxel_mm = 35"), 13, "voxel_mm = 99");
  body += "future.key = 1\n";
  char crc[32];
  std::snprintf(crc, sizeof crc, "crc32 0x%08x\n", config::crc32(body));
  put(store.slot_path(0), body + crc);
  Settings s;
  const LoadReport r = ConfigStore(dir).load(s);
  CHECK(r.source == LoadSource::kSlotA);
  CHECK(s.get_int("voxel_mm") == 40);
  CHECK(s.get_string("mode") == "full");
  CHECK(r.summary().find("voxel_mm") != std::string::npos);
  CHECK(r.summary().find("future.key") != std::string::npos);
}

TEST_CASE("a writer killed at random moments of save() never loses the last completed save") {
  const std::string dir = fresh_dir("store_kill");
  std::mt19937 rng(12345);
  long last_confirmed = 0;
  int kills = 0;
  for (int round = 0; round < 12; ++round) {
    int pipefd[2];
    REQUIRE(::pipe(pipefd) == 0);
    const long start = last_confirmed + 1;
    const pid_t pid = ::fork();
    REQUIRE(pid >= 0);
    if (pid == 0) {
      ::close(pipefd[0]);
      ConfigStore store(dir);
      Settings s;
      (void)store.load(s);
      for (long g = start;; ++g) {
        (void)s.set("camera.replay_path", "/save/" + std::to_string(g));
        if (!store.save(s).ok()) ::_exit(3);
        if (::write(pipefd[1], &g, sizeof g) != sizeof g) ::_exit(4);
      }
    }
    ::close(pipefd[1]);
    // wait for its first completed save, then kill it at an arbitrary point
    // (mostly in the middle of a later save: the fsyncs take most of the time)
    long first = 0;
    REQUIRE(::read(pipefd[0], &first, sizeof first) == sizeof first);
    last_confirmed = first;
    std::uniform_int_distribution<int> delay_us(2000, 40000);
    ::usleep(static_cast<useconds_t>(delay_us(rng)));
    ::kill(pid, SIGKILL);
    int status = 0;
    ::waitpid(pid, &status, 0);
    CHECK(WIFSIGNALED(status));
    kills += WIFSIGNALED(status);
    long g = 0;
    while (::read(pipefd[0], &g, sizeof g) == sizeof g) last_confirmed = g;
    ::close(pipefd[0]);

    Settings loaded;
    const LoadReport r = ConfigStore(dir).load(loaded);
    REQUIRE(r.source != LoadSource::kDefaults);
    CHECK_FALSE(r.fallback);  // atomic writes: no slot is ever torn
    const std::string v = loaded.get_string("camera.replay_path");
    REQUIRE(v.rfind("/save/", 0) == 0);
    const long found = std::stol(v.substr(6));
    // the save confirmed last (or the one in flight, if it completed) is there
    CHECK(found >= last_confirmed);
    CHECK(found <= last_confirmed + 1);
    last_confirmed = found;
  }
  CHECK(kills == 12);
  CHECK(last_confirmed >= 12);  // at least one completed save per round
}
