#pragma once
// The settings registry: every setting of the box with its type, range,
// unit, default and one-line description (shown by `help set` and
// `show config` on the console, stored by the config store), and Settings,
// the values of one configuration (the running or the saved one).
//
//   hullcap::fw::Settings s;                       // all defaults
//   if (auto st = s.set("can.bitrate", "250k"); !st) ... st.error().text();
//   long rate = s.get_int("can.bitrate");          // 250000
//   hullcap::can::ProtocolConfig pc = s.can_config();
//
// set() validates and changes nothing on error. Integer settings accept
// decimal, 0x hex and k/M suffixes (125k, 1M); bools on/off, true/false, 1/0.

#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "hullcap/core/can_protocol.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::fw {

enum class SettingType : std::uint8_t { kBool, kInt, kFloat, kEnum, kString };
const char* setting_type_name(SettingType t);

struct SettingSpec {
  std::string_view key;
  SettingType type;
  double min;                     // kInt/kFloat: range; kString: max length
  double max;
  std::string_view unit;          // "mm", "bit/s", "" ...
  std::string_view default_value; // canonical text
  std::string_view choices;       // kEnum: "obe|full"
  std::string_view description;   // one line
  bool hex = false;               // kInt shown as 0x...
  bool restart = false;           // takes effect at the next restart
};

std::span<const SettingSpec> setting_specs();
const SettingSpec* find_setting(std::string_view key);
// "int 125000..1000000 bit/s", "enum obe|full", "bool", ...
std::string describe_range(const SettingSpec& spec);

class Settings {
 public:
  Settings();  // defaults
  Status set(std::string_view key, std::string_view value);
  Result<std::string> get(std::string_view key) const;
  // Typed access; the key must be a registered setting of that type (a
  // wrong key returns 0 / false / "" — a programming error, caught by tests).
  bool get_bool(std::string_view key) const;
  long get_int(std::string_view key) const;
  double get_float(std::string_view key) const;
  std::string get_string(std::string_view key) const;

  // Canonical text of every setting, in registry order.
  std::vector<std::pair<std::string, std::string>> entries() const;
  bool is_default(std::string_view key) const;
  void reset_to_defaults();
  // Keys whose values differ from `other`.
  std::vector<std::string> differences(const Settings& other) const;
  bool operator==(const Settings& other) const { return values_ == other.values_; }

  can::ProtocolConfig can_config() const;

 private:
  std::vector<std::string> values_;  // canonical text, index = registry index
};

// Parses `text` for `spec` into canonical text (or an error naming the key).
Result<std::string> canonical_value(const SettingSpec& spec, std::string_view text);

}  // namespace hullcap::fw
