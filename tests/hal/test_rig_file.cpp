// Rig files on disk: load (own format and the paper JSON by content), atomic
// save, the default path, and the `hullcap rig` command's bad-input contract.
#include <catch2/catch.hpp>

#include <sys/stat.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

#include "hullcap/hal/file_io.hpp"
#include "run_command.hpp"
#include "hullcap/hal/rig_file.hpp"

namespace {

std::string tmp(const std::string& name) { return std::string(HULLCAP_TEST_TMP) + "/rig_file_" + name; }

using hullcap::test::slurp;

bool exists(const std::string& path) { return ::access(path.c_str(), F_OK) == 0; }

using hullcap::test::run;
using Run = hullcap::test::CommandRun;

const std::string kPaperJson = std::string(HULLCAP_SHARED_DIR) + "/benchmark/paper_rig.json";
const std::string kHullcap = std::string(HULLCAP_BIN_DIR) + "/hullcap";

}  // namespace

TEST_CASE("load_rig_file reads the paper JSON by content and our format") {
  auto from_json = hullcap::hal::load_rig_file(kPaperJson);
  REQUIRE(from_json.ok());
  CHECK(from_json->cameras.size() == 5);
  const std::string path = tmp("saved.rig");
  REQUIRE(hullcap::hal::save_rig_file(path, *from_json).ok());
  auto back = hullcap::hal::load_rig_file(path);
  REQUIRE(back.ok());
  CHECK(hullcap::format_rig(*back) == hullcap::format_rig(*from_json));
  // A JSON document under a .rig name is still recognised by its content.
  const std::string disguised = tmp("disguised.rig");
  REQUIRE(hullcap::hal::write_file_atomic(disguised, slurp(kPaperJson)).ok());
  auto d = hullcap::hal::load_rig_file(disguised);
  REQUIRE(d.ok());
  CHECK(d->cameras.size() == 5);
}

TEST_CASE("load_rig_file errors name the file") {
  auto missing = hullcap::hal::load_rig_file(tmp("does-not-exist.rig"));
  REQUIRE_FALSE(missing.ok());
  CHECK(missing.error().text().find("does-not-exist.rig") != std::string::npos);
  const std::string bad = tmp("bad.rig");
  REQUIRE(hullcap::hal::write_file_atomic(bad, "hullcap-rig 1\nunits length=m image=px\nname x\nbogus 1\n").ok());
  auto r = hullcap::hal::load_rig_file(bad);
  REQUIRE_FALSE(r.ok());
  CHECK(r.error().text() == bad + ":line 4: unknown key 'bogus' (expected units, name, frame_rate_hz, active_volume or camera)");
}

TEST_CASE("default_rig_path finds the project's rig") {
  const std::string path = hullcap::hal::default_rig_path();
  INFO(path);
  auto rig = hullcap::hal::load_rig_file(path);
  REQUIRE(rig.ok());
  CHECK(rig->name == "paper-5cam");
  CHECK(rig->cameras.size() == 5);
}

TEST_CASE("hullcap rig import writes our format and show prints the cameras") {
  const std::string out = tmp("imported.rig");
  std::remove(out.c_str());
  Run r = run(kHullcap + " rig import " + kPaperJson + " --out " + out);
  INFO(r.output);
  REQUIRE(r.status == 0);
  auto rig = hullcap::hal::load_rig_file(out);
  REQUIRE(rig.ok());
  CHECK(slurp(out) == slurp(std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig"));
  Run show = run(kHullcap + " rig show " + out);
  CHECK(show.status == 0);
  CHECK(show.output.find("cam0") != std::string::npos);
  CHECK(show.output.find("top") != std::string::npos);
  CHECK(run(kHullcap + " rig --help").status == 0);
}

TEST_CASE("hullcap rig: malformed input exits 2 with one line naming file and line, writes nothing") {
  const std::string bad = tmp("malformed.rig");
  std::string text = slurp(std::string(HULLCAP_SOURCE_DIR) + "/data/rigs/paper-5cam.rig");
  const auto at = text.find("  focal");
  REQUIRE(at != std::string::npos);
  text.insert(at + 7, " x");
  REQUIRE(hullcap::hal::write_file_atomic(bad, text).ok());
  int line = 1;
  for (size_t i = 0; i < at; ++i) line += text[i] == '\n';

  const std::string out = tmp("never-written.rig");
  std::remove(out.c_str());
  Run r = run(kHullcap + " rig import " + bad + " --out " + out);
  CHECK(r.status == 2);
  CHECK(r.output == bad + ":line " + std::to_string(line) + ": 'focal' needs 2 numbers, found 3\n");
  CHECK_FALSE(exists(out));

  // An existing output stays untouched when the input is bad.
  REQUIRE(hullcap::hal::write_file_atomic(out, "keep me").ok());
  CHECK(run(kHullcap + " rig import " + bad + " --out " + out).status == 2);
  CHECK(slurp(out) == "keep me");
  std::remove(out.c_str());

  Run c = run(kHullcap + " rig check " + bad);
  CHECK(c.status == 2);
  CHECK(c.output.find(":line " + std::to_string(line) + ":") != std::string::npos);
  CHECK(run(kHullcap + " rig").status == 2);
  CHECK(run(kHullcap + " rig import " + kPaperJson).status == 2);  // no --out
  CHECK(run(kHullcap + " rig frobnicate").status == 2);
  CHECK(run(kHullcap + " rig show --bogus 1").status == 2);
}
