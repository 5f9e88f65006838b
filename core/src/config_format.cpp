#include "hullcap/core/config_format.hpp"

#include <array>
#include <cstdio>

namespace hullcap::config {
namespace {

std::array<std::uint32_t, 256> make_crc_table() {
  std::array<std::uint32_t, 256> t{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    t[i] = c;
  }
  return t;
}

bool is_key_char(char c) { return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' || c == '.'; }

}  // namespace

std::uint32_t crc32(std::string_view bytes, std::uint32_t crc) {
  static const std::array<std::uint32_t, 256> table = make_crc_table();
  crc = ~crc;
  for (char ch : bytes) crc = table[(crc ^ static_cast<std::uint8_t>(ch)) & 0xFF] ^ (crc >> 8);
  return ~crc;
}

bool valid_key(std::string_view key) {
  if (key.empty() || key.size() > kMaxKeyLength) return false;
  if (key.front() == '.' || key.back() == '.') return false;
  for (char c : key)
    if (!is_key_char(c)) return false;
  return true;
}

bool valid_value(std::string_view value) {
  if (value.size() > kMaxValueLength) return false;
  for (char c : value)
    if (c < 0x20 || c > 0x7E) return false;
  if (!value.empty() && (value.front() == ' ' || value.back() == ' ')) return false;
  return true;
}

std::string format_config(const ConfigFile& file) {
  std::string body = "hullcap-config " + std::to_string(file.version) + "\n";
  body += "generation " + std::to_string(file.generation) + "\n";
  for (const auto& [k, v] : file.entries) body += k + " = " + v + "\n";
  char crc[32];
  std::snprintf(crc, sizeof crc, "crc32 0x%08x\n", crc32(body));
  return body + crc;
}

Result<ConfigFile> parse_config(std::string_view text, std::string_view source) {
  const std::string src(source);
  auto fail = [&](long line, const std::string& reason) {
    return make_error(src, line > 0 ? "line " + std::to_string(line) : std::string(), reason);
  };
  if (text.empty()) return fail(0, "empty file");
  if (text.size() > kMaxFileBytes) return fail(0, "file larger than " + std::to_string(kMaxFileBytes) + " bytes");
  // Find the CRC line first: a torn or corrupt file fails here, before any
  // value is looked at.
  if (text.back() != '\n') return fail(0, "truncated (no final newline)");
  const size_t crc_pos = text.rfind("\ncrc32 ");
  if (crc_pos == std::string_view::npos) return fail(0, "no crc32 line (truncated?)");
  const std::string_view body = text.substr(0, crc_pos + 1);
  const std::string_view crc_line = text.substr(crc_pos + 1, text.size() - crc_pos - 2);
  long crc_line_no = 1;
  for (char c : body)
    if (c == '\n') ++crc_line_no;
  if (crc_line.size() != 16 || crc_line.substr(0, 8) != "crc32 0x")
    return fail(crc_line_no, "malformed crc32 line (expected crc32 0x<8 hex digits>)");
  std::uint32_t stored = 0;
  for (char c : crc_line.substr(8)) {
    int v = (c >= '0' && c <= '9') ? c - '0' : (c >= 'a' && c <= 'f') ? c - 'a' + 10 : -1;
    if (v < 0) return fail(crc_line_no, "malformed crc32 line (expected lower-case hex digits)");
    stored = (stored << 4) | static_cast<std::uint32_t>(v);
  }
  const std::uint32_t actual = crc32(body);
  if (stored != actual) {
    char reason[96];
    std::snprintf(reason, sizeof reason, "crc mismatch (stored 0x%08x, computed 0x%08x): file corrupt", stored, actual);
    return fail(crc_line_no, reason);
  }

  ConfigFile out;
  long line_no = 0;
  size_t pos = 0;
  bool have_version = false, have_generation = false;
  while (pos < body.size()) {
    const size_t nl = body.find('\n', pos);
    std::string_view line = body.substr(pos, nl - pos);
    pos = nl + 1;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    for (char c : line)
      if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) > 0x7E)
        return fail(line_no, "non-printable byte in line");
    if (line.empty() || line.front() == '#') continue;
    if (!have_version) {
      if (line.substr(0, 15) != "hullcap-config ") return fail(line_no, "expected 'hullcap-config <version>' first");
      std::string_view v = line.substr(15);
      if (v != std::to_string(kFormatVersion)) return fail(line_no, "unsupported format version '" + std::string(v) + "'");
      out.version = kFormatVersion;
      have_version = true;
      continue;
    }
    if (!have_generation) {
      if (line.substr(0, 11) != "generation ") return fail(line_no, "expected 'generation <number>' second");
      std::string_view g = line.substr(11);
      if (g.empty() || g.size() > 19) return fail(line_no, "generation must be a number");
      std::uint64_t gen = 0;
      for (char c : g) {
        if (c < '0' || c > '9') return fail(line_no, "generation must be a number");
        gen = gen * 10 + static_cast<std::uint64_t>(c - '0');
      }
      out.generation = gen;
      have_generation = true;
      continue;
    }
    const size_t eq = line.find(" = ");
    if (eq == std::string_view::npos) {
      // also allow "key =" (empty value)
      if (line.size() >= 2 && line.substr(line.size() - 2) == " =") {
        std::string_view key = line.substr(0, line.size() - 2);
        if (!valid_key(key)) return fail(line_no, "invalid key '" + std::string(key.substr(0, 64)) + "'");
        for (const auto& e : out.entries)
          if (e.first == key) return fail(line_no, "duplicate key '" + std::string(key) + "'");
        out.entries.emplace_back(std::string(key), std::string());
        continue;
      }
      return fail(line_no, "expected 'key = value'");
    }
    std::string_view key = line.substr(0, eq);
    std::string_view value = line.substr(eq + 3);
    if (!valid_key(key)) return fail(line_no, "invalid key '" + std::string(key.substr(0, 64)) + "'");
    if (!valid_value(value)) return fail(line_no, "invalid value for '" + std::string(key) + "'");
    for (const auto& e : out.entries)
      if (e.first == key) return fail(line_no, "duplicate key '" + std::string(key) + "'");
    out.entries.emplace_back(std::string(key), std::string(value));
  }
  if (!have_version) return fail(0, "no 'hullcap-config' header");
  if (!have_generation) return fail(0, "no 'generation' line");
  return out;
}

}  // namespace hullcap::config
