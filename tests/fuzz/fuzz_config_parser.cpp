// Fuzzes the configuration file parser. Properties: no crash; an accepted
// file formats back to text that parses to the same content; applying its
// entries to Settings never crashes.
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "hullcap/core/config_format.hpp"
#include "settings.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  auto parsed = hullcap::config::parse_config(text, "fuzz.conf");
  if (!parsed) {
    if (parsed.error().text().find('\n') != std::string::npos) std::abort();  // one-line errors
    return 0;
  }
  const std::string again = hullcap::config::format_config(*parsed);
  auto reparsed = hullcap::config::parse_config(again, "fuzz.conf");
  if (!reparsed || reparsed->entries != parsed->entries || reparsed->generation != parsed->generation) std::abort();
  hullcap::fw::Settings s;
  for (const auto& [k, v] : parsed->entries) (void)s.set(k, v);
  return 0;
}
