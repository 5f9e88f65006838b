// Fuzzes the candump log reader line by line, and the pose-group decoder
// on whatever frames come out. Properties: no crash; a parsed frame formats
// to a line that parses to the same frame.
#include <cstdint>
#include <cstdlib>
#include <string>
#include <string_view>

#include "hullcap/core/can_protocol.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view all(reinterpret_cast<const char*>(data), size);
  hullcap::can::GroupDecoder decoder(hullcap::can::ProtocolConfig{});
  size_t pos = 0;
  long line_no = 0;
  while (pos < all.size()) {
    size_t nl = all.find('\n', pos);
    if (nl == std::string_view::npos) nl = all.size();
    const std::string_view line = all.substr(pos, nl - pos);
    pos = nl + 1;
    ++line_no;
    if (hullcap::can::candump_line_is_blank(line)) continue;
    std::string iface;
    auto f = hullcap::can::parse_candump_line(line, "fuzz.log", line_no, &iface);
    if (!f) continue;
    decoder.feed(*f);
    auto back = hullcap::can::parse_candump_line(hullcap::can::format_candump_line(*f, iface), "fuzz.log", 1);
    if (!back || back->id != f->id || back->len != f->len || back->flags != f->flags || back->data != f->data ||
        back->timestamp_us != f->timestamp_us)
      std::abort();
  }
  return 0;
}
