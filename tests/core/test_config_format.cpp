// The configuration file format: round trip, CRC, every single-byte
// corruption and every truncation detected, clear errors.
#include <catch2/catch.hpp>

#include "hullcap/core/config_format.hpp"

using namespace hullcap;
using namespace hullcap::config;

namespace {
ConfigFile sample() {
  ConfigFile f;
  f.generation = 42;
  f.entries = {{"can.bitrate", "500000"}, {"mode", "obe"}, {"camera.devices", "/dev/video0,/dev/video1"}, {"can.log_path", ""}};
  return f;
}
}  // namespace

TEST_CASE("crc32 is the IEEE 802.3 CRC (zlib)") {
  CHECK(crc32("123456789") == 0xCBF43926u);
  CHECK(crc32("") == 0u);
}

TEST_CASE("config files round-trip") {
  const std::string text = format_config(sample());
  auto p = parse_config(text, "cfg");
  REQUIRE(p.ok());
  CHECK(p->generation == 42);
  CHECK(p->entries == sample().entries);
  CHECK(format_config(*p) == text);
}

TEST_CASE("every single-byte change and every truncation is detected") {
  const std::string text = format_config(sample());
  long detected = 0;
  for (size_t i = 0; i < text.size(); ++i) {
    for (unsigned char x : {0x01, 0x20, 0x80, 0xFF}) {
      std::string bad = text;
      bad[i] = static_cast<char>(bad[i] ^ x);
      auto p = parse_config(bad, "cfg");
      CHECK_FALSE(p.ok());
      detected += !p.ok();
    }
  }
  CHECK(detected == static_cast<long>(text.size()) * 4);
  for (size_t n = 0; n < text.size(); ++n) {
    auto p = parse_config(std::string_view(text).substr(0, n), "cfg");
    CHECK_FALSE(p.ok());
  }
}

TEST_CASE("malformed files give one-line errors with the line") {
  auto with_crc = [](std::string body) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "crc32 0x%08x\n", crc32(body));
    return body + buf;
  };
  struct Case {
    std::string text;
    std::string expect;
  };
  const Case cases[] = {
      {with_crc("hullcap-config 2\ngeneration 1\n"), "cfg:line 1: unsupported format version '2'"},
      {with_crc("hullcap-config 1\ngen 1\n"), "cfg:line 2: expected 'generation <number>' second"},
      {with_crc("hullcap-config 1\ngeneration 1\nmode=obe\n"), "cfg:line 3: expected 'key = value'"},
      {with_crc("hullcap-config 1\ngeneration 1\nMode = obe\n"), "cfg:line 3: invalid key 'Mode'"},
      {with_crc("hullcap-config 1\ngeneration 1\nmode = obe\nmode = full\n"), "cfg:line 4: duplicate key 'mode'"},
      {with_crc("hullcap-config 1\ngeneration 1\nmode = \x01obe\n"), "cfg:line 3: non-printable byte in line"},
      {"hullcap-config 1\ngeneration 1\n", "cfg: no crc32 line (truncated?)"},
      {"", "cfg: empty file"},
  };
  for (const Case& c : cases) {
    auto p = parse_config(c.text, "cfg");
    REQUIRE_FALSE(p.ok());
    CHECK(p.error().text() == c.expect);
  }
}
