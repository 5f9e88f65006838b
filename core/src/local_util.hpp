#pragma once
// Small helpers shared by core's sources (private to core).

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>

namespace hullcap::detail {

// A number as "%g" text, for error messages.
inline std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

// Eight bytes as one word (unaligned, native order): pixel loops read YUYV
// and masks a word at a time.
inline std::uint64_t load64(const std::uint8_t* p) {
  std::uint64_t w;
  std::memcpy(&w, p, 8);
  return w;
}

}  // namespace hullcap::detail
