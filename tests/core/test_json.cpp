#include <catch2/catch.hpp>

#include <cmath>

#include "hullcap/core/json.hpp"

using hullcap::format_json;
using hullcap::JsonValue;
using hullcap::parse_json;

TEST_CASE("json: parses the shared rig file's constructs") {
  auto doc = parse_json(R"({"name": "paper-5cam", "fps": 25, "k": [-0.08, 1e-2, 3.5E+1],
    "cams": [{"w": 640, "on": true, "x": null}], "s": "a\"b\u00e9\n"})", "t.json");
  REQUIRE(doc.ok());
  CHECK(doc->find("name")->string() == "paper-5cam");
  CHECK(doc->find("fps")->number() == 25);
  CHECK(doc->find("k")->array().at(1).number() == Approx(0.01));
  CHECK(doc->find("k")->array().at(2).number() == Approx(35));
  CHECK(doc->find("cams")->array().at(0).find("on")->boolean());
  CHECK(doc->find("cams")->array().at(0).find("x")->is_null());
  CHECK(doc->find("s")->string() == "a\"b\xc3\xa9\n");
  CHECK(doc->find("cams")->line() == 2);
}

TEST_CASE("json: errors name the source, line, column and reason") {
  auto bad = parse_json("{\n  \"a\": 1,\n  \"b\" 2\n}", "rig.json");
  REQUIRE_FALSE(bad.ok());
  CHECK(bad.error().text() == "rig.json:line 3 col 7: expected ':' after key \"b\"");
  CHECK_FALSE(parse_json("[1, 2", "x").ok());
  CHECK_FALSE(parse_json("{\"a\": 01}", "x").ok());
  CHECK_FALSE(parse_json("{\"a\": 1} x", "x").ok());
  CHECK_FALSE(parse_json("{\"a\": 1, \"a\": 2}", "x").ok());
  CHECK_FALSE(parse_json("\"\x01\"", "x").ok());
  CHECK_FALSE(parse_json(std::string(100, '['), "x").ok());
  CHECK_FALSE(parse_json("", "x").ok());
  CHECK_FALSE(parse_json("1e999", "x").ok());
}

TEST_CASE("json: format and parse round trip, numbers exact") {
  JsonValue v = JsonValue::new_object();
  v.set("pi", 3.141592653589793);
  v.set("tiny", 1e-300);
  v.set("name", "walk \"1\"");
  v.set("list", JsonValue::new_array()).push(1).push(2.5);
  v.set("nan", std::nan(""));
  auto back = parse_json(format_json(v), "round");
  REQUIRE(back.ok());
  CHECK(back->find("pi")->number() == 3.141592653589793);
  CHECK(back->find("tiny")->number() == 1e-300);
  CHECK(back->find("name")->string() == "walk \"1\"");
  CHECK(back->find("list")->array().size() == 2);
  CHECK(back->find("nan")->is_null());
}

TEST_CASE("json: member helpers report key, type and range") {
  auto doc = parse_json("{\n\"fx\": \"big\",\n\"w\": -3}", "cam.json");
  REQUIRE(doc.ok());
  auto fx = hullcap::json_number(*doc, "fx", "cam.json", 0, 1e6);
  REQUIRE_FALSE(fx.ok());
  CHECK(fx.error().text() == "cam.json:line 2: key \"fx\" must be a number, not a string");
  auto w = hullcap::json_number(*doc, "w", "cam.json", 1, 10000);
  REQUIRE_FALSE(w.ok());
  CHECK(w.error().text() == "cam.json:line 3: key \"w\" = -3 is out of range [1, 10000]");
  CHECK_FALSE(hullcap::json_number(*doc, "h", "cam.json", 0, 1).ok());
}
