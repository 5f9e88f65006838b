#include "settings.hpp"

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>

namespace hullcap::fw {
namespace {

using T = SettingType;

// The registry. Keep keys sorted by group; defaults are canonical text.
constexpr std::array<SettingSpec, 37> kSpecs = {{
    {"mode", T::kEnum, 0, 0, "", "obe", "obe|full", "fitting mode: obe = ellipsoids only (real time), full = ellipsoids then mesh", false, true},
    {"voxel_mm", T::kInt, 25, 60, "mm", "40", "", "voxel edge length of the volume intersection", false, true},
    {"fit.max_iterations", T::kInt, 1, 200, "", "12", "", "LM iterations of the warm-started fit per frame set in obe mode (full mode: its stages' own)", false, true},
    {"fit.init_iterations_per_frame", T::kInt, 0, 10000, "", "90", "",
     "person search (re-initialisation) iterations per frame set, continued on the next sets; 0 = all on one set", false,
     true},
    {"performer.stature_m", T::kFloat, 1.0, 2.4, "m", "1.8", "",
     "the performer's standing height: the body the tracker fits ('performer calibrate' estimates it)"},
    {"performer.arm_scale", T::kFloat, 0.8, 1.25, "", "1", "", "arm lengths against the default body of that stature"},
    {"performer.leg_scale", T::kFloat, 0.8, 1.25, "", "1", "",
     "leg lengths against the default body of that stature (the trunk shorter by the legs' gain)"},
    {"performer.girth_scale", T::kFloat, 0.7, 1.4, "", "1", "", "widths and depths of every segment"},
    {"camera.backend", T::kEnum, 0, 0, "", "sim", "sim|v4l2|libcamera|replay", "where frames come from", false, true},
    {"camera.count", T::kInt, 1, 8, "", "5", "", "number of cameras", false, true},
    {"camera.devices", T::kString, 0, 200, "", "/dev/video0,/dev/video1,/dev/video2,/dev/video3,/dev/video4", "",
     "comma-separated capture devices (v4l2) or camera ids (libcamera)", false, true},
    {"camera.width", T::kInt, 160, 1920, "px", "640", "", "capture width", false, true},
    {"camera.height", T::kInt, 120, 1080, "px", "480", "", "capture height", false, true},
    {"camera.fps", T::kInt, 5, 60, "Hz", "25", "", "capture frame rate", false, true},
    {"camera.sync_tolerance_ms", T::kFloat, 0, 100, "ms", "20", "", "frames within this time form one frame set", false, true},
    {"camera.replay_path", T::kString, 0, 200, "", "", "", "recording folder for camera.backend replay", false, true},
    {"background.frames", T::kInt, 10, 1000, "frames", "200", "", "empty-scene frames learned by 'background learn'"},
    {"background.auto_learn", T::kBool, 0, 0, "", "on", "", "learn the background at boot", false, true},
    {"background.alpha_tol", T::kFloat, 0.1, 3, "", "0.9", "", "threshold factor T = alpha_tol * spread, the spread scaled to a 200-frame learning (paper: < 1)", false, true},
    {"background.alpha_shadow", T::kFloat, 1, 3, "", "1.2", "", "shadow test factor T_s = alpha_shadow * T_Y", false, true},
    {"background.update_rate", T::kFloat, 0, 0.5, "", "0.05", "", "adaptive background update alpha per frame", false, true},
    {"calibration.path", T::kString, 0, 200, "", "/etc/hullcap/rig.json", "", "rig (camera calibration) file", false, true},
    {"can.enable", T::kBool, 0, 0, "", "on", "", "send joint angles on CAN", false, true},
    {"can.iface", T::kString, 1, 15, "", "can0", "", "SocketCAN interface", false, true},
    {"can.bitrate", T::kInt, 125000, 1000000, "bit/s", "500000", "", "nominal bit rate (set on the interface by the board setup)", false, true},
    {"can.base_id", T::kInt, 0, 0x7EE, "", "0x100", "", "first 11-bit identifier of the message group (uses base..base+0x10)", true, true},
    {"can.node_id", T::kInt, 1, 127, "", "1", "", "node id carried in the heartbeat", false, true},
    {"can.output_divider", T::kInt, 1, 100, "", "1", "", "send every n-th pose (or every n-th SYNC)", false, true},
    {"can.fd", T::kBool, 0, 0, "", "off", "", "CAN FD layout: status + one 64-byte pose frame", false, true},
    {"can.fd_data_bitrate", T::kInt, 1000000, 8000000, "bit/s", "2000000", "", "CAN FD data-phase bit rate", false, true},
    {"can.sync_trigger", T::kBool, 0, 0, "", "off", "", "send on received SYNC frames instead of every frame", false, true},
    {"can.sync_id", T::kInt, 0, 0x7FF, "", "0x080", "", "identifier of the SYNC frame", true, true},
    {"can.heartbeat_ms", T::kInt, 0, 10000, "ms", "1000", "", "heartbeat period (0 = off)", false, true},
    {"can.log_path", T::kString, 0, 200, "", "", "", "also write CAN traffic to this candump log (empty = off)", false, true},
    {"console.baud", T::kInt, 9600, 4000000, "bit/s", "115200", "", "serial console baud rate", false, true},
    {"record.path", T::kString, 1, 200, "", "/var/lib/hullcap/recordings", "", "where 'record start' writes (frames stay on the box)"},
    {"log.level", T::kEnum, 0, 0, "", "info", "error|warning|info|debug", "log verbosity"},
}};

bool iequals(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    char x = a[i], y = b[i];
    if (x >= 'A' && x <= 'Z') x = static_cast<char>(x - 'A' + 'a');
    if (y >= 'A' && y <= 'Z') y = static_cast<char>(y - 'A' + 'a');
    if (x != y) return false;
  }
  return true;
}

int index_of(std::string_view key) {
  for (size_t i = 0; i < kSpecs.size(); ++i)
    if (kSpecs[i].key == key) return static_cast<int>(i);
  return -1;
}

Error value_error(const SettingSpec& spec, const std::string& reason) {
  return make_error("setting", std::string(spec.key), reason);
}

std::string format_number(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.10g", v);
  return buf;
}

// Integers: decimal, 0x hex, optional k / M suffix (x1000 / x1000000).
bool parse_int(std::string_view text, long* out) {
  if (text.empty() || text.size() > 24) return false;
  bool neg = false;
  size_t p = 0;
  if (text[0] == '-' || text[0] == '+') {
    neg = text[0] == '-';
    p = 1;
  }
  long mult = 1;
  std::string_view digits = text.substr(p);
  if (!digits.empty() && (digits.back() == 'k' || digits.back() == 'K')) {
    mult = 1000;
    digits.remove_suffix(1);
  } else if (!digits.empty() && digits.back() == 'M') {
    mult = 1000000;
    digits.remove_suffix(1);
  }
  if (digits.empty()) return false;
  long v = 0;
  if (digits.size() > 2 && digits[0] == '0' && (digits[1] == 'x' || digits[1] == 'X')) {
    if (mult != 1) return false;
    for (char c : digits.substr(2)) {
      int d = (c >= '0' && c <= '9') ? c - '0' : (c >= 'a' && c <= 'f') ? c - 'a' + 10 : (c >= 'A' && c <= 'F') ? c - 'A' + 10 : -1;
      if (d < 0) return false;
      if (v > (1L << 40)) return false;
      v = v * 16 + d;
    }
  } else {
    // decimal, with an optional fraction when a suffix is given ("1.5M")
    double dv = 0;
    bool frac = false;
    double scale = 0.1;
    int n = 0;
    for (char c : digits) {
      if (c == '.' && mult != 1 && !frac) {
        frac = true;
        continue;
      }
      if (c < '0' || c > '9') return false;
      if (++n > 15) return false;
      if (frac) {
        dv += (c - '0') * scale;
        scale /= 10;
      } else {
        dv = dv * 10 + (c - '0');
      }
    }
    const double total = dv * static_cast<double>(mult);
    if (total != std::floor(total)) return false;
    *out = neg ? -static_cast<long>(total) : static_cast<long>(total);
    return true;
  }
  *out = (neg ? -v : v) * mult;
  return true;
}

bool parse_float(std::string_view text, double* out) {
  if (text.empty() || text.size() > 32) return false;
  std::string s(text);
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  if (end != s.c_str() + s.size() || !std::isfinite(v)) return false;
  // strtod accepts hex floats, "inf", "nan": allow plain decimal only
  for (char c : s)
    if (!((c >= '0' && c <= '9') || c == '.' || c == '-' || c == '+' || c == 'e' || c == 'E')) return false;
  *out = v;
  return true;
}

}  // namespace

const char* setting_type_name(SettingType t) {
  switch (t) {
    case T::kBool: return "bool";
    case T::kInt: return "int";
    case T::kFloat: return "float";
    case T::kEnum: return "enum";
    case T::kString: return "string";
  }
  return "?";
}

std::span<const SettingSpec> setting_specs() { return kSpecs; }

const SettingSpec* find_setting(std::string_view key) {
  const int i = index_of(key);
  return i < 0 ? nullptr : &kSpecs[static_cast<size_t>(i)];
}

std::string describe_range(const SettingSpec& s) {
  auto num = [&](double v) {
    if (s.hex) {
      char buf[32];
      std::snprintf(buf, sizeof buf, "0x%03lx", static_cast<long>(v));
      return std::string(buf);
    }
    return format_number(v);
  };
  std::string out = setting_type_name(s.type);
  switch (s.type) {
    case T::kInt:
    case T::kFloat:
      out.append(" ").append(num(s.min)).append("..").append(num(s.max));
      break;
    case T::kEnum:
      out.append(" ").append(s.choices);
      break;
    case T::kString:
      out.append(" (").append(format_number(s.min)).append("..").append(format_number(s.max)).append(" chars)");
      break;
    case T::kBool:
      out.append(" on|off");
      break;
  }
  if (!s.unit.empty()) out.append(" ").append(s.unit);
  return out;
}

Result<std::string> canonical_value(const SettingSpec& spec, std::string_view text) {
  for (char c : text)
    if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) > 0x7E)
      return value_error(spec, "value contains a non-printable character");
  switch (spec.type) {
    case T::kBool:
      if (iequals(text, "on") || iequals(text, "true") || text == "1" || iequals(text, "yes")) return std::string("on");
      if (iequals(text, "off") || iequals(text, "false") || text == "0" || iequals(text, "no")) return std::string("off");
      return value_error(spec, "expected on or off");
    case T::kInt: {
      long v = 0;
      if (!parse_int(text, &v)) return value_error(spec, "expected an integer (decimal, 0x hex, or with k/M)");
      if (v < static_cast<long>(spec.min) || v > static_cast<long>(spec.max))
        return value_error(spec, "out of range: " + describe_range(spec));
      if (spec.hex) {
        char buf[32];
        std::snprintf(buf, sizeof buf, "0x%03lx", v);
        return std::string(buf);
      }
      return std::to_string(v);
    }
    case T::kFloat: {
      double v = 0;
      if (!parse_float(text, &v)) return value_error(spec, "expected a number");
      if (v < spec.min || v > spec.max) return value_error(spec, "out of range: " + describe_range(spec));
      return format_number(v);
    }
    case T::kEnum: {
      std::string_view choices = spec.choices;
      size_t pos = 0;
      while (pos <= choices.size()) {
        size_t bar = choices.find('|', pos);
        if (bar == std::string_view::npos) bar = choices.size();
        std::string_view c = choices.substr(pos, bar - pos);
        if (iequals(c, text)) return std::string(c);
        pos = bar + 1;
      }
      return value_error(spec, "expected one of " + std::string(spec.choices));
    }
    case T::kString:
      if (text.size() < spec.min || text.size() > spec.max)
        return value_error(spec, "length must be " + format_number(spec.min) + ".." + format_number(spec.max));
      if (!text.empty() && (text.front() == ' ' || text.back() == ' '))
        return value_error(spec, "no leading or trailing blanks");
      return std::string(text);
  }
  return value_error(spec, "unknown type");
}

Settings::Settings() { reset_to_defaults(); }

void Settings::reset_to_defaults() {
  values_.clear();
  for (const SettingSpec& s : kSpecs) values_.emplace_back(s.default_value);
}

Status Settings::set(std::string_view key, std::string_view value) {
  const int i = index_of(key);
  if (i < 0) return make_error("setting", std::string(key.substr(0, 64)), "unknown setting");
  auto v = canonical_value(kSpecs[static_cast<size_t>(i)], value);
  if (!v) return v.error();
  // Cross-field rule: the CAN identifiers must not collide with SYNC.
  if (key == "can.base_id" || key == "can.sync_id") {
    Settings trial = *this;
    trial.values_[static_cast<size_t>(i)] = *v;
    can::ProtocolConfig pc = trial.can_config();
    pc.sync_trigger = true;  // check the collision even while SYNC is off
    if (Status st = can::validate(pc); !st)
      return make_error("setting", std::string(key), st.error().reason);
  }
  values_[static_cast<size_t>(i)] = std::move(*v);
  return {};
}

Result<std::string> Settings::get(std::string_view key) const {
  const int i = index_of(key);
  if (i < 0) return make_error("setting", std::string(key.substr(0, 64)), "unknown setting");
  return values_[static_cast<size_t>(i)];
}

bool Settings::get_bool(std::string_view key) const {
  const int i = index_of(key);
  return i >= 0 && kSpecs[static_cast<size_t>(i)].type == T::kBool && values_[static_cast<size_t>(i)] == "on";
}

long Settings::get_int(std::string_view key) const {
  const int i = index_of(key);
  if (i < 0 || kSpecs[static_cast<size_t>(i)].type != T::kInt) return 0;
  long v = 0;
  return parse_int(values_[static_cast<size_t>(i)], &v) ? v : 0;
}

double Settings::get_float(std::string_view key) const {
  const int i = index_of(key);
  if (i < 0) return 0;
  const auto t = kSpecs[static_cast<size_t>(i)].type;
  if (t == T::kInt) return static_cast<double>(get_int(key));
  if (t != T::kFloat) return 0;
  double v = 0;
  return parse_float(values_[static_cast<size_t>(i)], &v) ? v : 0;
}

std::string Settings::get_string(std::string_view key) const {
  const int i = index_of(key);
  return i < 0 ? std::string() : values_[static_cast<size_t>(i)];
}

std::vector<std::pair<std::string, std::string>> Settings::entries() const {
  std::vector<std::pair<std::string, std::string>> out;
  for (size_t i = 0; i < kSpecs.size(); ++i) out.emplace_back(std::string(kSpecs[i].key), values_[i]);
  return out;
}

bool Settings::is_default(std::string_view key) const {
  const int i = index_of(key);
  return i >= 0 && values_[static_cast<size_t>(i)] == kSpecs[static_cast<size_t>(i)].default_value;
}

std::vector<std::string> Settings::differences(const Settings& other) const {
  std::vector<std::string> out;
  for (size_t i = 0; i < kSpecs.size(); ++i)
    if (values_[i] != other.values_[i]) out.emplace_back(kSpecs[i].key);
  return out;
}

can::ProtocolConfig Settings::can_config() const {
  can::ProtocolConfig c;
  c.base_id = static_cast<std::uint32_t>(get_int("can.base_id"));
  c.bitrate = static_cast<std::uint32_t>(get_int("can.bitrate"));
  c.fd = get_bool("can.fd");
  c.fd_data_bitrate = static_cast<std::uint32_t>(get_int("can.fd_data_bitrate"));
  c.output_divider = static_cast<int>(get_int("can.output_divider"));
  c.sync_trigger = get_bool("can.sync_trigger");
  c.sync_id = static_cast<std::uint32_t>(get_int("can.sync_id"));
  c.node_id = static_cast<std::uint8_t>(get_int("can.node_id"));
  c.heartbeat_ms = static_cast<int>(get_int("can.heartbeat_ms"));
  return c;
}

}  // namespace hullcap::fw
