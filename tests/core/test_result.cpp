#include <catch2/catch.hpp>

#include "hullcap/core/result.hpp"

using hullcap::Error;
using hullcap::Result;
using hullcap::Status;

static Result<int> parse_digit(char c) {
  if (c < '0' || c > '9') return hullcap::make_error("input", "byte 0", std::string("'") + c + "' is not a digit");
  return c - '0';
}

TEST_CASE("Result carries a value or an error that names source, place and reason") {
  auto good = parse_digit('7');
  REQUIRE(good.ok());
  CHECK(*good == 7);
  auto bad = parse_digit('x');
  REQUIRE_FALSE(bad.ok());
  CHECK(bad.error().text() == "input:byte 0: 'x' is not a digit");
  Status s = Error{"rig.txt", "", "empty file"};
  CHECK_FALSE(s.ok());
  CHECK(s.error().text() == "rig.txt: empty file");
  CHECK(Status{}.ok());
}
