#pragma once
// The configuration file format (text, one setting per line, versioned,
// CRC-protected). Parsing and formatting only; the two-slot store that
// writes it lives in firmware/src/config_store.hpp.
//
//   hullcap-config 1
//   generation 42
//   can.bitrate = 500000
//   mode = obe
//   crc32 0x1c291ca3
//
// The CRC-32 (IEEE 802.3, as zlib / U-Boot) covers every byte before the
// "crc32 " line, newlines included. Keys: [a-z0-9_.]+; values: printable
// ASCII without leading/trailing blanks (may be empty). Anything else is an
// error naming the source, the line and the reason.

#include <cstdint>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "hullcap/core/result.hpp"

namespace hullcap::config {

constexpr int kFormatVersion = 1;
constexpr std::size_t kMaxFileBytes = 64 * 1024;
constexpr std::size_t kMaxKeyLength = 64;
constexpr std::size_t kMaxValueLength = 256;

std::uint32_t crc32(std::string_view bytes, std::uint32_t crc = 0);

struct ConfigFile {
  int version = kFormatVersion;
  std::uint64_t generation = 0;
  std::vector<std::pair<std::string, std::string>> entries;  // file order
};

std::string format_config(const ConfigFile& file);
Result<ConfigFile> parse_config(std::string_view text, std::string_view source);

bool valid_key(std::string_view key);
bool valid_value(std::string_view value);

}  // namespace hullcap::config
