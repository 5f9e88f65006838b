// The benchmark sequence file: the shared one parses; malformed ones get an
// error naming the line and the reason.

#include <catch2/catch.hpp>

#include <fstream>
#include <sstream>

#include "hullcap/core/sequence.hpp"

using namespace hullcap;

TEST_CASE("the shared paper_sequences.json") {
  const std::string path = std::string(HULLCAP_SHARED_DIR) + "/benchmark/paper_sequences.json";
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  auto set = parse_sequence_set(ss.str(), path);
  REQUIRE(set.ok());
  CHECK(set->fps == 25);
  REQUIRE(set->sequences.size() == 6);
  CHECK(set->names() == "linear_walk, circular_walk, run, gymnastic, bow, cartwheel");
  const SequenceDef* walk = set->find("linear_walk");
  REQUIRE(walk);
  CHECK(walk->clip == "cmu_02_01_walk.bvh");
  CHECK(walk->start_s == Approx(0.30));
  CHECK(walk->frames == 42);
  CHECK(walk->fps == 25);
  CHECK(walk->paper.find("Table 1") != std::string::npos);
  CHECK(set->find("bow")->start_s == Approx(11.40));
  CHECK(set->find("nope") == nullptr);
}

TEST_CASE("malformed sequence files") {
  struct Bad {
    const char* text;
    const char* where;
    const char* reason;
  };
  const Bad bad[] = {
      {"[]", "line 1", "expected an object"},
      {"{\"fps\": 25}", "line 1", "missing key \"sequences\""},
      {"{\"sequences\": []}", "line 1", "is empty"},
      {"{\"sequences\": [\n {\"name\": \"a\", \"clip\": \"a.bvh\", \"start_s\": 0}\n]}", "line 2", "missing key \"frames\""},
      {"{\"sequences\": [\n {\"name\": \"a\", \"clip\": \"a.bvh\", \"start_s\": -1, \"frames\": 3}\n]}", "line 2",
       "out of range"},
      {"{\"sequences\": [\n {\"name\": \"a\", \"clip\": \"a.bvh\", \"start_s\": 0, \"frames\": 2.5}\n]}", "line 2",
       "whole number"},
      {"{\"sequences\": [\n {\"name\": \"a\", \"clip\": \"../x.bvh\", \"start_s\": 0, \"frames\": 2}\n]}", "line 2",
       "file name"},
      {"{\"sequences\": [\n {\"name\": \"a\", \"clip\": \"a.bvh\", \"start_s\": 0, \"frames\": 2},\n"
       " {\"name\": \"a\", \"clip\": \"b.bvh\", \"start_s\": 0, \"frames\": 2}\n]}",
       "line 3", "defined twice"},
      {"{\"sequences\": [\n {\"name\": \"a\", \"clip\": \"a.bvh\" \"start_s\": 0}\n]}", "line 2", ""},
  };
  for (const Bad& b : bad) {
    INFO(b.text);
    auto r = parse_sequence_set(b.text, "seq.json");
    REQUIRE_FALSE(r.ok());
    INFO(r.error().text());
    CHECK(r.error().source == "seq.json");
    CHECK(r.error().where.rfind(b.where, 0) == 0);
    CHECK(r.error().reason.find(b.reason) != std::string::npos);
  }
}
