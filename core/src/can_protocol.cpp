#include "hullcap/core/can_protocol.hpp"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>

namespace hullcap::can {
namespace {

constexpr double kPi = 3.14159265358979323846;

void put_u16(std::uint8_t* p, std::uint16_t v) {
  p[0] = static_cast<std::uint8_t>(v);
  p[1] = static_cast<std::uint8_t>(v >> 8);
}
void put_u32(std::uint8_t* p, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<std::uint8_t>(v >> (8 * i));
}
std::uint16_t get_u16(const std::uint8_t* p) { return static_cast<std::uint16_t>(p[0] | (p[1] << 8)); }
std::uint32_t get_u32(const std::uint8_t* p) {
  return static_cast<std::uint32_t>(p[0]) | (static_cast<std::uint32_t>(p[1]) << 8) |
         (static_cast<std::uint32_t>(p[2]) << 16) | (static_cast<std::uint32_t>(p[3]) << 24);
}

std::array<DofScaling, body::kDofs> make_scaling() {
  std::array<DofScaling, body::kDofs> s{};
  for (int i = 0; i < body::kDofs; ++i) {
    const auto& d = body::kDofTable[static_cast<size_t>(i)];
    if (d.unit == body::DofUnit::kMetre) {
      s[static_cast<size_t>(i)] = {d.name, "mm", kPositionFactorMm, d.min * 1000.0, d.max * 1000.0};
    } else {
      s[static_cast<size_t>(i)] = {d.name, "deg", kAngleFactorDeg, d.min * 180.0 / kPi, d.max * 180.0 / kPi};
    }
  }
  return s;
}

// SI -> bus units multiplier (before the factor).
double si_to_bus(int dof) {
  return body::kDofTable[static_cast<size_t>(dof)].unit == body::DofUnit::kMetre ? 1000.0 : 180.0 / kPi;
}

Error frame_error(const char* what, const CanFrame& f, const char* reason) {
  char where[32];
  std::snprintf(where, sizeof where, "id 0x%03X", static_cast<unsigned>(f.id));
  return make_error(what, where, reason);
}

}  // namespace

bool valid_fd_length(int len) {
  if (len >= 0 && len <= 8) return true;
  return len == 12 || len == 16 || len == 20 || len == 24 || len == 32 || len == 48 || len == 64;
}
int fd_round_up(int len) {
  static constexpr int kLens[] = {12, 16, 20, 24, 32, 48, 64};
  if (len <= 8) return len < 0 ? 0 : len;
  for (int l : kLens)
    if (len <= l) return l;
  return 64;
}

const std::array<DofScaling, body::kDofs>& dof_scaling() {
  static const std::array<DofScaling, body::kDofs> table = make_scaling();
  return table;
}

std::string_view tracking_state_name(TrackingState s) {
  switch (s) {
    case TrackingState::kBoot: return "boot";
    case TrackingState::kLearningBackground: return "learning_background";
    case TrackingState::kInitializing: return "initializing";
    case TrackingState::kTracking: return "tracking";
    case TrackingState::kDegraded: return "degraded";
    case TrackingState::kLost: return "lost";
    case TrackingState::kFault: return "fault";
  }
  return "unknown";
}

std::string_view node_state_name(NodeState s) {
  switch (s) {
    case NodeState::kBootUp: return "boot_up";
    case NodeState::kStopped: return "stopped";
    case NodeState::kOperational: return "operational";
    case NodeState::kPreOperational: return "pre_operational";
  }
  return "unknown";
}

std::string_view event_name(EventCode c) {
  switch (c) {
    case EventCode::kNone: return "none";
    case EventCode::kTrackingLost: return "tracking_lost";
    case EventCode::kTrackingRecovered: return "tracking_recovered";
    case EventCode::kCameraFault: return "camera_fault";
    case EventCode::kCameraRestored: return "camera_restored";
    case EventCode::kOverrun: return "overrun";
    case EventCode::kCanTxDropped: return "can_tx_dropped";
    case EventCode::kBusOffRecovered: return "bus_off_recovered";
    case EventCode::kConfigFallback: return "config_fallback";
    case EventCode::kStateChange: return "state_change";
    case EventCode::kBackgroundLearned: return "background_learned";
    case EventCode::kRecordingStarted: return "recording_started";
    case EventCode::kRecordingStopped: return "recording_stopped";
  }
  return "unknown";
}

Status validate(const ProtocolConfig& c) {
  const std::string src = "can config";
  if (c.base_id + kIdSpan - 1 > 0x7FF)
    return make_error(src, "base_id", "identifiers base..base+0x10 must fit 11 bits (base <= 0x7EE)");
  if (c.bitrate < 125000 || c.bitrate > 1000000) return make_error(src, "bitrate", "must be 125000..1000000 bit/s");
  if (c.fd && (c.fd_data_bitrate < c.bitrate || c.fd_data_bitrate > 8000000))
    return make_error(src, "fd_data_bitrate", "must be between the nominal bit rate and 8000000 bit/s");
  if (c.output_divider < 1 || c.output_divider > 100) return make_error(src, "output_divider", "must be 1..100");
  if (c.sync_id > 0x7FF) return make_error(src, "sync_id", "must fit 11 bits");
  if (c.sync_trigger && c.sync_id >= c.base_id && c.sync_id < c.base_id + kIdSpan)
    return make_error(src, "sync_id", "collides with the identifiers base..base+0x10");
  if (c.node_id < 1 || c.node_id > 127) return make_error(src, "node_id", "must be 1..127");
  if (c.heartbeat_ms < 0 || c.heartbeat_ms > 10000) return make_error(src, "heartbeat_ms", "must be 0..10000 ms");
  return {};
}

std::uint32_t status_id(const ProtocolConfig& c) { return c.base_id + kStatusOffset; }
std::uint32_t pose_id(const ProtocolConfig& c, int index) { return c.base_id + kPoseOffset + static_cast<std::uint32_t>(index); }
std::uint32_t event_id(const ProtocolConfig& c) { return c.base_id + kEventOffset; }
std::uint32_t heartbeat_id(const ProtocolConfig& c) { return c.base_id + kHeartbeatOffset; }
std::uint32_t pose_fd_id(const ProtocolConfig& c) { return c.base_id + kPoseFdOffset; }

std::int16_t dof_to_raw(int dof, double value_si) {
  if (dof < 0 || dof >= body::kDofs || !std::isfinite(value_si)) return kNotAvailable;
  const double raw = std::round(value_si * si_to_bus(dof) / dof_scaling()[static_cast<size_t>(dof)].factor);
  if (raw >= 32767.0) return 32767;
  if (raw <= -32767.0) return -32767;
  return static_cast<std::int16_t>(raw);
}

double raw_to_physical(int dof, std::int16_t raw) {
  if (raw == kNotAvailable || dof < 0 || dof >= body::kDofs) return std::numeric_limits<double>::quiet_NaN();
  return raw * dof_scaling()[static_cast<size_t>(dof)].factor;
}

double raw_to_dof(int dof, std::int16_t raw) {
  const double phys = raw_to_physical(dof, raw);
  return std::isnan(phys) ? phys : phys / si_to_bus(dof);
}

void encode_status(const ProtocolConfig& c, const PoseSample& s, CanFrame& f) {
  f = CanFrame{};
  f.id = status_id(c);
  f.len = 8;
  f.flags = c.fd ? static_cast<std::uint8_t>(kFlagFd | (c.fd_brs ? kFlagBrs : 0)) : 0;
  f.data[0] = s.frame_counter;
  put_u32(&f.data[1], static_cast<std::uint32_t>(s.timestamp_us / 100));
  f.data[5] = static_cast<std::uint8_t>(s.state);
  double q = std::isfinite(s.fit_quality) ? s.fit_quality : 0.0;
  q = q < 0 ? 0 : (q > 1 ? 1 : q);
  f.data[6] = static_cast<std::uint8_t>(std::lround(q * 100.0 / kFitQualityFactor));
  f.data[7] = s.cameras_ok;
}

int encode_pose_group(const ProtocolConfig& c, const PoseSample& s, std::span<CanFrame> out) {
  const int needed = c.fd ? 2 : 1 + kPoseFrames;
  if (static_cast<int>(out.size()) < needed) return -1;
  encode_status(c, s, out[0]);
  auto raw_of = [&](int dof) { return s.pose_valid ? dof_to_raw(dof, s.pose[dof]) : kNotAvailable; };
  if (c.fd) {
    CanFrame& f = out[1];
    f = CanFrame{};
    f.id = pose_fd_id(c);
    f.len = 64;
    f.flags = static_cast<std::uint8_t>(kFlagFd | (c.fd_brs ? kFlagBrs : 0));
    for (int d = 0; d < body::kDofs; ++d) put_u16(&f.data[static_cast<size_t>(2 * d)], static_cast<std::uint16_t>(raw_of(d)));
    return 2;
  }
  for (int k = 0; k < kPoseFrames; ++k) {
    CanFrame& f = out[static_cast<size_t>(1 + k)];
    f = CanFrame{};
    f.id = pose_id(c, k);
    f.len = 8;
    for (int j = 0; j < kDofPerFrame; ++j) {
      const int d = k * kDofPerFrame + j;
      put_u16(&f.data[static_cast<size_t>(2 * j)], static_cast<std::uint16_t>(raw_of(d)));
    }
  }
  return 1 + kPoseFrames;
}

void encode_heartbeat(const ProtocolConfig& c, const Heartbeat& hb, CanFrame& f) {
  f = CanFrame{};
  f.id = heartbeat_id(c);
  f.len = 8;
  f.flags = c.fd ? static_cast<std::uint8_t>(kFlagFd | (c.fd_brs ? kFlagBrs : 0)) : 0;
  f.data[0] = static_cast<std::uint8_t>(hb.node_state);
  f.data[1] = static_cast<std::uint8_t>(hb.tracking_state);
  put_u16(&f.data[2], hb.tx_dropped_cycles);
  put_u32(&f.data[4], hb.uptime_s);
}

void encode_event(const ProtocolConfig& c, const Event& ev, CanFrame& f) {
  f = CanFrame{};
  f.id = event_id(c);
  f.len = 8;
  f.flags = c.fd ? static_cast<std::uint8_t>(kFlagFd | (c.fd_brs ? kFlagBrs : 0)) : 0;
  f.data[0] = static_cast<std::uint8_t>(ev.code);
  f.data[1] = ev.arg;
  f.data[2] = ev.frame_counter;
  f.data[3] = ev.reserved;
  put_u32(&f.data[4], ev.detail);
}

MessageKind classify(const ProtocolConfig& c, const CanFrame& f, int* pose_index) {
  if (f.error() || f.extended() || (f.flags & kFlagRtr)) return MessageKind::kUnknown;
  if (f.id == c.sync_id) return MessageKind::kSync;
  if (f.id < c.base_id || f.id >= c.base_id + kIdSpan) return MessageKind::kUnknown;
  const std::uint32_t off = f.id - c.base_id;
  if (off == kStatusOffset) return MessageKind::kStatus;
  if (off >= kPoseOffset && off < kPoseOffset + kPoseFrames) {
    if (pose_index) *pose_index = static_cast<int>(off - kPoseOffset);
    return MessageKind::kPose;
  }
  if (off == kEventOffset) return MessageKind::kEvent;
  if (off == kHeartbeatOffset) return MessageKind::kHeartbeat;
  if (off == kPoseFdOffset) return MessageKind::kPoseFd;
  return MessageKind::kUnknown;
}

Result<DecodedStatus> decode_status(const CanFrame& f) {
  if (f.len != 8) return frame_error("status frame", f, "length must be 8");
  DecodedStatus s;
  s.frame_counter = f.data[0];
  s.timestamp_ticks = get_u32(&f.data[1]);
  if (f.data[5] > static_cast<std::uint8_t>(TrackingState::kFault))
    return frame_error("status frame", f, "unknown tracking state");
  s.state = static_cast<TrackingState>(f.data[5]);
  s.fit_quality = f.data[6] * kFitQualityFactor / 100.0;
  s.cameras_ok = f.data[7];
  return s;
}

Result<Heartbeat> decode_heartbeat(const CanFrame& f) {
  if (f.len != 8) return frame_error("heartbeat frame", f, "length must be 8");
  Heartbeat hb;
  const std::uint8_t ns = f.data[0];
  if (ns != 0x00 && ns != 0x04 && ns != 0x05 && ns != 0x7F) return frame_error("heartbeat frame", f, "unknown node state");
  hb.node_state = static_cast<NodeState>(ns);
  if (f.data[1] > static_cast<std::uint8_t>(TrackingState::kFault))
    return frame_error("heartbeat frame", f, "unknown tracking state");
  hb.tracking_state = static_cast<TrackingState>(f.data[1]);
  hb.tx_dropped_cycles = get_u16(&f.data[2]);
  hb.uptime_s = get_u32(&f.data[4]);
  return hb;
}

Result<Event> decode_event(const CanFrame& f) {
  if (f.len != 8) return frame_error("event frame", f, "length must be 8");
  Event ev;
  if (f.data[0] > static_cast<std::uint8_t>(EventCode::kRecordingStopped))
    return frame_error("event frame", f, "unknown event code");
  ev.code = static_cast<EventCode>(f.data[0]);
  ev.arg = f.data[1];
  ev.frame_counter = f.data[2];
  ev.reserved = f.data[3];
  ev.detail = get_u32(&f.data[4]);
  return ev;
}

bool GroupDecoder::feed(const CanFrame& f) {
  int pose_index = 0;
  const MessageKind kind = classify(config_, f, &pose_index);
  auto finish = [&]() {
    for (int d = 0; d < body::kDofs; ++d) group_.pose[d] = raw_to_dof(d, group_.raw[static_cast<size_t>(d)]);
    in_group_ = false;
    ++complete_;
    return true;
  };
  switch (kind) {
    case MessageKind::kStatus: {
      auto st = decode_status(f);
      if (!st) {
        ++malformed_;
        return false;
      }
      if (in_group_) ++incomplete_;
      if (have_counter_) {
        const std::uint8_t expected = static_cast<std::uint8_t>(last_counter_ + 1);
        lost_ += static_cast<std::uint8_t>(st->frame_counter - expected);
      }
      have_counter_ = true;
      last_counter_ = st->frame_counter;
      group_.status = *st;
      group_.first_frame_us = f.timestamp_us;
      group_.raw.fill(kNotAvailable);
      have_mask_ = 0;
      in_group_ = true;
      return false;
    }
    case MessageKind::kPose: {
      if (f.len != 8) {
        ++malformed_;
        return false;
      }
      if (!in_group_) return false;  // the start of this group was not seen
      for (int j = 0; j < kDofPerFrame; ++j)
        group_.raw[static_cast<size_t>(pose_index * kDofPerFrame + j)] =
            static_cast<std::int16_t>(get_u16(&f.data[static_cast<size_t>(2 * j)]));
      have_mask_ |= 1u << pose_index;
      if (have_mask_ == (1u << kPoseFrames) - 1) return finish();
      return false;
    }
    case MessageKind::kPoseFd: {
      if (f.len != 64) {
        ++malformed_;
        return false;
      }
      if (!in_group_) return false;
      for (int d = 0; d < body::kDofs; ++d)
        group_.raw[static_cast<size_t>(d)] = static_cast<std::int16_t>(get_u16(&f.data[static_cast<size_t>(2 * d)]));
      return finish();
    }
    case MessageKind::kHeartbeat:
      if (decode_heartbeat(f)) ++heartbeats_;
      else ++malformed_;
      return false;
    case MessageKind::kEvent: {
      auto ev = decode_event(f);
      if (ev) {
        ++events_;
        last_event_ = *ev;
      } else {
        ++malformed_;
      }
      return false;
    }
    default:
      return false;
  }
}

bool OutputGate::on_frame() {
  if (sync_) return false;
  const bool send = count_ == 0;
  count_ = (count_ + 1) % divider_;
  return send;
}

bool OutputGate::on_sync() {
  if (!sync_) return false;
  const bool send = count_ == 0;
  count_ = (count_ + 1) % divider_;
  return send;
}

int classic_frame_bits_worst(int n, bool extended) {
  // Stuffed region SOF..CRC: 34 + 8n bits (11-bit id) or 54 + 8n (29-bit);
  // worst case one stuff bit per 4 bits after the first; then CRC delimiter,
  // ACK slot + delimiter, EOF (7) and interframe space (3): 13 bits.
  const int stuffed = (extended ? 54 : 34) + 8 * n;
  return stuffed + (stuffed - 1) / 4 + 13;
}

double frame_time_worst_s(const CanFrame& f, std::uint32_t nominal, std::uint32_t data) {
  if (!f.fd()) return classic_frame_bits_worst(f.len, f.extended()) / static_cast<double>(nominal);
  const std::uint32_t dr = (f.flags & kFlagBrs) ? data : nominal;
  // Arbitration phase at the nominal rate: SOF, id, RRS, IDE, FDF, res, BRS
  // (+18 id bits extended), with worst-case stuffing.
  const int arb = 17 + (f.extended() ? 20 : 0);
  const int arb_bits = arb + (arb - 1) / 4;
  // Data phase: ESI, DLC, data with dynamic stuffing; stuff count (4) and
  // CRC (17 up to 16 bytes, else 21) with fixed stuff bits every 4; CRC delimiter.
  const int dyn = 5 + 8 * f.len;
  const int crc = f.len > 16 ? 21 : 17;
  const int data_bits = dyn + dyn / 4 + 4 + crc + (4 + crc + 3) / 4 + 1 + 1;
  // ACK, ACK delimiter, EOF, IFS at the nominal rate.
  const int tail = 12;
  return (arb_bits + tail) / static_cast<double>(nominal) + data_bits / static_cast<double>(dr);
}

double bus_load(const ProtocolConfig& c, double pose_rate_hz) {
  PoseSample sample;
  std::array<CanFrame, kMaxGroupFrames> frames;
  const int n = encode_pose_group(c, sample, frames);
  double group_s = 0;
  for (int i = 0; i < n; ++i) group_s += frame_time_worst_s(frames[static_cast<size_t>(i)], c.bitrate, c.fd_data_bitrate);
  CanFrame hb;
  encode_heartbeat(c, Heartbeat{}, hb);
  const double hb_s = frame_time_worst_s(hb, c.bitrate, c.fd_data_bitrate);
  return pose_rate_hz * group_s + hb_s;  // heartbeat at 1 Hz
}

// ---------------------------------------------------------------- candump

int format_candump_line(const CanFrame& f, std::string_view iface, char* out, std::size_t size) {
  static const char kHex[] = "0123456789ABCDEF";
  if (size < 160) return -1;
  const std::uint64_t sec = f.timestamp_us / 1000000;
  const std::uint64_t usec = f.timestamp_us % 1000000;
  int n = std::snprintf(out, size, "(%010llu.%06llu) %.*s ", static_cast<unsigned long long>(sec),
                        static_cast<unsigned long long>(usec), static_cast<int>(iface.size() > 16 ? 16 : iface.size()),
                        iface.data());
  if (f.error()) {
    n += std::snprintf(out + n, size - static_cast<size_t>(n), "%08X#", static_cast<unsigned>((f.id & 0x1FFFFFFF) | 0x20000000));
  } else if (f.extended()) {
    n += std::snprintf(out + n, size - static_cast<size_t>(n), "%08X#", static_cast<unsigned>(f.id & 0x1FFFFFFF));
  } else {
    n += std::snprintf(out + n, size - static_cast<size_t>(n), "%03X#", static_cast<unsigned>(f.id & 0x7FF));
  }
  if (f.fd()) {
    out[n++] = '#';
    out[n++] = kHex[(f.flags & kFlagBrs) ? 1 : 0];
  } else if (f.flags & kFlagRtr) {
    out[n++] = 'R';
    if (f.len > 0 && f.len <= 8) out[n++] = kHex[f.len];  // as can-utils: "123#R3"
    out[n] = 0;
    return n;
  }
  const int len = f.len > 64 ? 64 : f.len;
  for (int i = 0; i < len; ++i) {
    out[n++] = kHex[f.data[static_cast<size_t>(i)] >> 4];
    out[n++] = kHex[f.data[static_cast<size_t>(i)] & 15];
  }
  out[n] = 0;
  return n;
}

std::string format_candump_line(const CanFrame& f, std::string_view iface) {
  char buf[200];
  const int n = format_candump_line(f, iface, buf, sizeof buf);
  return std::string(buf, n > 0 ? static_cast<size_t>(n) : 0);
}

bool candump_line_is_blank(std::string_view line) {
  for (char c : line) {
    if (c == '#') return true;
    if (c != ' ' && c != '\t' && c != '\r' && c != '\n') return false;
  }
  return true;
}

namespace {

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

}  // namespace

Result<CanFrame> parse_candump_line(std::string_view line, std::string_view source, long line_number,
                                    std::string* iface) {
  const std::string src(source);
  const std::string where = "line " + std::to_string(line_number);
  auto fail = [&](const std::string& reason) { return make_error(src, where, reason); };
  while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t')) line.remove_suffix(1);
  size_t p = 0;
  while (p < line.size() && (line[p] == ' ' || line[p] == '\t')) ++p;
  if (p >= line.size() || line[p] != '(') return fail("expected '(' and a timestamp");
  ++p;
  std::uint64_t sec = 0;
  int sec_digits = 0;
  while (p < line.size() && line[p] >= '0' && line[p] <= '9') {
    if (++sec_digits > 12) return fail("timestamp too large");
    sec = sec * 10 + static_cast<std::uint64_t>(line[p] - '0');
    ++p;
  }
  if (sec_digits == 0 || p >= line.size() || line[p] != '.') return fail("timestamp must be seconds.microseconds");
  ++p;
  std::uint64_t usec = 0;
  int usec_digits = 0;
  while (p < line.size() && line[p] >= '0' && line[p] <= '9') {
    if (++usec_digits > 9) return fail("too many fraction digits in the timestamp");
    usec = usec * 10 + static_cast<std::uint64_t>(line[p] - '0');
    ++p;
  }
  if (usec_digits == 0) return fail("timestamp must be seconds.microseconds");
  while (usec_digits < 6) {
    usec *= 10;
    ++usec_digits;
  }
  while (usec_digits > 6) {
    usec /= 10;
    --usec_digits;
  }
  if (p >= line.size() || line[p] != ')') return fail("expected ')' after the timestamp");
  ++p;
  if (p >= line.size() || line[p] != ' ') return fail("expected a space after the timestamp");
  while (p < line.size() && line[p] == ' ') ++p;
  const size_t name_start = p;
  while (p < line.size() && line[p] != ' ') ++p;
  if (p == name_start || p >= line.size()) return fail("expected an interface name and a frame");
  if (p - name_start > 15) return fail("interface name longer than 15 characters");
  for (size_t i = name_start; i < p; ++i)
    if (line[i] <= ' ' || line[i] > '~') return fail("interface name has a non-printable character");
  if (iface) *iface = std::string(line.substr(name_start, p - name_start));
  while (p < line.size() && line[p] == ' ') ++p;
  std::string_view frame = line.substr(p);
  // candump may append " T"/" R" (direction) with -x: accept and ignore it.
  if (frame.size() > 2 && frame[frame.size() - 2] == ' ' && (frame.back() == 'T' || frame.back() == 'R'))
    frame.remove_suffix(2);
  const size_t hash = frame.find('#');
  if (hash == std::string_view::npos) return fail("expected <id>#<data>");
  const std::string_view id_text = frame.substr(0, hash);
  if (id_text.size() != 3 && id_text.size() != 8) return fail("identifier must have 3 (standard) or 8 (extended) hex digits");
  std::uint32_t id = 0;
  for (char c : id_text) {
    const int v = hex_value(c);
    if (v < 0) return fail("identifier is not hexadecimal");
    id = (id << 4) | static_cast<std::uint32_t>(v);
  }
  CanFrame f;
  f.timestamp_us = sec * 1000000 + usec;
  if (id_text.size() == 8) {
    if (id & 0x20000000) {
      f.flags |= kFlagError;
      id &= 0x1FFFFFFF;
    } else if (id & 0xC0000000) {
      return fail("identifier has reserved flag bits set");
    } else {
      f.flags |= kFlagExtended;
    }
  } else if (id > 0x7FF) {
    return fail("standard identifier above 0x7FF");
  }
  f.id = id;
  std::string_view data = frame.substr(hash + 1);
  int max_len = 8;
  if (!data.empty() && data[0] == '#') {
    if (f.error()) return fail("an error frame cannot be CAN FD");
    if (data.size() < 2) return fail("CAN FD frame needs a flags digit after ##");
    const int fl = hex_value(data[1]);
    if (fl < 0) return fail("CAN FD flags digit is not hexadecimal");
    f.flags |= kFlagFd;
    if (fl & 1) f.flags |= kFlagBrs;
    data = data.substr(2);
    max_len = 64;
  } else if (!data.empty() && (data[0] == 'R' || data[0] == 'r')) {
    if (data.size() > 2 || (data.size() == 2 && (data[1] < '0' || data[1] > '8'))) return fail("malformed remote frame");
    f.flags |= kFlagRtr;
    f.len = data.size() == 2 ? static_cast<std::uint8_t>(data[1] - '0') : 0;
    return f;
  }
  // Optional '.' separators between bytes (candump accepts them on input).
  int len = 0;
  int nibble = -1;
  for (char c : data) {
    if (c == '.') {
      if (nibble >= 0) return fail("'.' in the middle of a byte");
      continue;
    }
    const int v = hex_value(c);
    if (v < 0) return fail(std::string("data is not hexadecimal near '") + (c >= 32 && c < 127 ? std::string(1, c) : std::string("\\x") + std::to_string(static_cast<unsigned char>(c))) + "'");
    if (nibble < 0) {
      nibble = v;
    } else {
      if (len >= max_len) return fail(max_len == 8 ? "more than 8 data bytes in a classic frame" : "more than 64 data bytes");
      f.data[static_cast<size_t>(len++)] = static_cast<std::uint8_t>((nibble << 4) | v);
      nibble = -1;
    }
  }
  if (nibble >= 0) return fail("odd number of hex digits in the data");
  if (f.fd() && !valid_fd_length(len)) return fail("CAN FD data length " + std::to_string(len) + " is not a valid FD length");
  f.len = static_cast<std::uint8_t>(len);
  return f;
}

// ---------------------------------------------------------------- DBC

std::string make_dbc(const ProtocolConfig& c) {
  std::string s;
  char buf[256];
  auto add = [&](const char* fmt, auto... args) {
    std::snprintf(buf, sizeof buf, fmt, args...);
    s += buf;
  };
  const int cycle_ms = 40;  // 25 Hz, the default frame rate (divider 1)
  s += "VERSION \"hullcap-can 1\"\n\n";
  s += "NS_ :\n\tNS_DESC_\n\tCM_\n\tBA_DEF_\n\tBA_\n\tVAL_\n\tBA_DEF_DEF_\n\tVAL_TABLE_\n\tSIG_VALTYPE_\n\n";
  s += "BS_:\n\n";
  s += "BU_: Hullcap Receiver\n\n";
  add("BO_ %u Sync: 0 Receiver\n\n", c.sync_id);
  add("BO_ %u HullcapStatus: 8 Hullcap\n", status_id(c));
  s += " SG_ frame_counter : 0|8@1+ (1,0) [0|255] \"\" Receiver\n";
  s += " SG_ timestamp : 8|32@1+ (0.0001,0) [0|429496.7295] \"s\" Receiver\n";
  s += " SG_ tracking_state : 40|8@1+ (1,0) [0|6] \"\" Receiver\n";
  s += " SG_ fit_quality : 48|8@1+ (0.5,0) [0|100] \"%\" Receiver\n";
  s += " SG_ cameras_ok : 56|8@1+ (1,0) [0|255] \"\" Receiver\n\n";
  const auto& sc = dof_scaling();
  auto add_dof = [&](int d, int start) {
    const DofScaling& x = sc[static_cast<size_t>(d)];
    const std::string name(x.signal);
    const std::string unit(x.unit);
    if (x.factor == 1.0)
      add(" SG_ %s : %d|16@1- (1,0) [%.0f|%.0f] \"%s\" Receiver\n", name.c_str(), start, x.min_physical, x.max_physical,
          unit.c_str());
    else
      add(" SG_ %s : %d|16@1- (0.01,0) [%.2f|%.2f] \"%s\" Receiver\n", name.c_str(), start, x.min_physical,
          x.max_physical, unit.c_str());
  };
  for (int k = 0; k < kPoseFrames; ++k) {
    add("BO_ %u HullcapPose%d: 8 Hullcap\n", pose_id(c, k), k + 1);
    for (int j = 0; j < kDofPerFrame; ++j) add_dof(k * kDofPerFrame + j, 16 * j);
    s += "\n";
  }
  add("BO_ %u HullcapEvent: 8 Hullcap\n", event_id(c));
  s += " SG_ event_code : 0|8@1+ (1,0) [0|12] \"\" Receiver\n";
  s += " SG_ event_arg : 8|8@1+ (1,0) [0|255] \"\" Receiver\n";
  s += " SG_ event_frame_counter : 16|8@1+ (1,0) [0|255] \"\" Receiver\n";
  s += " SG_ event_detail : 32|32@1+ (1,0) [0|4294967295] \"\" Receiver\n\n";
  add("BO_ %u HullcapHeartbeat: 8 Hullcap\n", heartbeat_id(c));
  s += " SG_ node_state : 0|8@1+ (1,0) [0|127] \"\" Receiver\n";
  s += " SG_ hb_tracking_state : 8|8@1+ (1,0) [0|6] \"\" Receiver\n";
  s += " SG_ tx_dropped_cycles : 16|16@1+ (1,0) [0|65535] \"\" Receiver\n";
  s += " SG_ uptime : 32|32@1+ (1,0) [0|4294967295] \"s\" Receiver\n\n";
  add("BO_ %u HullcapPoseFD: 64 Hullcap\n", pose_fd_id(c));
  for (int d = 0; d < body::kDofs; ++d) add_dof(d, 16 * d);
  s += "\n\n";

  add("CM_ BO_ %u \"Start of a pose group: the pose frames that follow belong to this counter.\";\n", status_id(c));
  add("CM_ SG_ %u timestamp \"Device clock, 100 us ticks, wraps after 4.97 days.\";\n", status_id(c));
  add("CM_ SG_ %u fit_quality \"Share of the reconstructed volume explained by the fitted model.\";\n", status_id(c));
  add("CM_ SG_ %u cameras_ok \"Bit i set: camera i delivers frames.\";\n", status_id(c));
  for (int k = 0; k < kPoseFrames; ++k)
    add("CM_ BO_ %u \"DOF %d..%d of the 32-DOF body model; raw -32768 = not available.\";\n", pose_id(c, k),
        k * kDofPerFrame, k * kDofPerFrame + 3);
  add("CM_ BO_ %u \"Sent when something happens (tracking lost, camera fault, overrun, ...).\";\n", event_id(c));
  add("CM_ BO_ %u \"1 Hz; node_state uses the CANopen (CiA 301) heartbeat values.\";\n", heartbeat_id(c));
  add("CM_ BO_ %u \"CAN FD layout (can.fd on): all 32 DOF in one 64-byte frame after HullcapStatus.\";\n", pose_fd_id(c));
  add("CM_ BO_ %u \"Optional CANopen SYNC: with can.sync_trigger a group is sent on every n-th SYNC.\";\n", c.sync_id);
  s += "\n";
  s += "BA_DEF_ BO_ \"GenMsgCycleTime\" INT 0 65535;\n";
  s += "BA_DEF_ BO_ \"GenMsgSendType\" ENUM \"Cyclic\",\"OnEvent\";\n";
  s += "BA_DEF_ BO_ \"VFrameFormat\" ENUM \"StandardCAN\",\"ExtendedCAN\",\"reserved\",\"J1939PG\",\"reserved\","
       "\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\","
       "\"reserved\",\"StandardCAN_FD\",\"ExtendedCAN_FD\";\n";
  s += "BA_DEF_ \"BusType\" STRING ;\n";
  s += "BA_DEF_ \"Baudrate\" INT 125000 1000000;\n";
  s += "BA_DEF_DEF_ \"GenMsgCycleTime\" 0;\n";
  s += "BA_DEF_DEF_ \"GenMsgSendType\" \"Cyclic\";\n";
  s += "BA_DEF_DEF_ \"VFrameFormat\" \"StandardCAN\";\n";
  s += "BA_DEF_DEF_ \"BusType\" \"CAN\";\n";
  s += "BA_DEF_DEF_ \"Baudrate\" 500000;\n";
  add("BA_ \"Baudrate\" %u;\n", c.bitrate);
  add("BA_ \"GenMsgCycleTime\" BO_ %u %d;\n", status_id(c), cycle_ms);
  for (int k = 0; k < kPoseFrames; ++k) add("BA_ \"GenMsgCycleTime\" BO_ %u %d;\n", pose_id(c, k), cycle_ms);
  add("BA_ \"GenMsgCycleTime\" BO_ %u %d;\n", heartbeat_id(c), c.heartbeat_ms);
  add("BA_ \"GenMsgSendType\" BO_ %u 1;\n", event_id(c));
  add("BA_ \"GenMsgSendType\" BO_ %u 1;\n", c.sync_id);
  add("BA_ \"GenMsgCycleTime\" BO_ %u %d;\n", pose_fd_id(c), cycle_ms);
  add("BA_ \"VFrameFormat\" BO_ %u 14;\n", pose_fd_id(c));
  s += "\n";
  std::string states;
  for (int i = 6; i >= 0; --i)
    states += std::to_string(i) + " \"" + std::string(tracking_state_name(static_cast<TrackingState>(i))) + "\" ";
  add("VAL_ %u tracking_state ", status_id(c));
  s += states + ";\n";
  add("VAL_ %u hb_tracking_state ", heartbeat_id(c));
  s += states + ";\n";
  add("VAL_ %u node_state 127 \"pre_operational\" 5 \"operational\" 4 \"stopped\" 0 \"boot_up\" ;\n", heartbeat_id(c));
  add("VAL_ %u event_code ", event_id(c));
  for (int i = 12; i >= 0; --i) add("%d \"%s\" ", i, std::string(event_name(static_cast<EventCode>(i))).c_str());
  s += ";\n";
  return s;
}

}  // namespace hullcap::can
