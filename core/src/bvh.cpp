// BVH reader and writer. The reader tokenizes by whitespace (spaces, tabs,
// CR, LF: CRLF files and tab-separated headers read the same), keeps the line
// of every token for errors, and parses the hierarchy with an explicit stack
// (no recursion, so a deeply nested file cannot overflow the stack).

#include "hullcap/core/bvh.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <numbers>

namespace hullcap::bvh {
namespace {

constexpr int kMaxJoints = 1024;
constexpr int kMaxFrames = 100000;
constexpr int kMaxDepth = 256;
constexpr long kMaxValues = 60'000'000;

struct Token {
  std::string_view text;
  int line = 0;
};

class Lexer {
 public:
  explicit Lexer(std::string_view t) : text_(t) {}
  // The next whitespace-separated token; empty text at the end.
  Token next() {
    skip();
    Token t;
    t.line = line_;
    const std::size_t start = pos_;
    while (pos_ < text_.size() && !is_space(text_[pos_])) ++pos_;
    t.text = text_.substr(start, pos_ - start);
    return t;
  }
  Token peek() {
    const std::size_t p = pos_;
    const int l = line_;
    Token t = next();
    pos_ = p;
    line_ = l;
    return t;
  }
  int line() const { return line_; }

 private:
  static bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v'; }
  void skip() {
    while (pos_ < text_.size() && is_space(text_[pos_])) {
      if (text_[pos_] == '\n') ++line_;
      ++pos_;
    }
  }
  std::string_view text_;
  std::size_t pos_ = 0;
  int line_ = 1;
};

bool parse_double(std::string_view s, double& out) {
  if (s.empty()) return false;
  const char* b = s.data();
  const char* e = b + s.size();
  if (*b == '+') ++b;
  auto [p, ec] = std::from_chars(b, e, out);
  return ec == std::errc() && p == e && std::isfinite(out);
}

bool parse_int(std::string_view s, long& out) {
  if (s.empty()) return false;
  auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), out);
  return ec == std::errc() && p == s.data() + s.size();
}

bool channel_from(std::string_view s, Channel& c) {
  // Case-insensitive: some exporters write "XPosition" or "xrotation".
  auto eq = [&](std::string_view want) {
    if (s.size() != want.size()) return false;
    for (std::size_t i = 0; i < s.size(); ++i) {
      char a = s[i], b = want[i];
      if (a >= 'A' && a <= 'Z') a = static_cast<char>(a - 'A' + 'a');
      if (b >= 'A' && b <= 'Z') b = static_cast<char>(b - 'A' + 'a');
      if (a != b) return false;
    }
    return true;
  };
  if (eq("Xposition")) c = Channel::kXposition;
  else if (eq("Yposition")) c = Channel::kYposition;
  else if (eq("Zposition")) c = Channel::kZposition;
  else if (eq("Xrotation")) c = Channel::kXrotation;
  else if (eq("Yrotation")) c = Channel::kYrotation;
  else if (eq("Zrotation")) c = Channel::kZrotation;
  else return false;
  return true;
}

const char* channel_name(Channel c) {
  switch (c) {
    case Channel::kXposition: return "Xposition";
    case Channel::kYposition: return "Yposition";
    case Channel::kZposition: return "Zposition";
    case Channel::kXrotation: return "Xrotation";
    case Channel::kYrotation: return "Yrotation";
    case Channel::kZrotation: return "Zrotation";
  }
  return "?";
}

std::string quoted(std::string_view s) {
  std::string out = "'";
  for (char c : s.substr(0, 40)) out += (c >= 32 && c < 127) ? c : '?';
  if (s.size() > 40) out += "...";
  return out + "'";
}

}  // namespace

int Clip::find(std::string_view name) const {
  for (std::size_t i = 0; i < joints.size(); ++i)
    if (joints[i].name == name) return static_cast<int>(i);
  return -1;
}

Result<Clip> parse_bvh(std::string_view text, std::string_view source) {
  // A UTF-8 byte-order mark is tolerated.
  if (text.size() >= 3 && static_cast<unsigned char>(text[0]) == 0xEF && static_cast<unsigned char>(text[1]) == 0xBB &&
      static_cast<unsigned char>(text[2]) == 0xBF)
    text.remove_prefix(3);
  Lexer lx(text);
  const std::string src(source);
  auto fail = [&](int line, const std::string& reason) -> Error {
    return make_error(src, "line " + std::to_string(line), reason);
  };
  Clip clip;
  Token t = lx.next();
  if (t.text != "HIERARCHY") return fail(t.line, "expected 'HIERARCHY', found " + quoted(t.text));

  t = lx.next();
  if (t.text != "ROOT") return fail(t.line, "expected 'ROOT', found " + quoted(t.text));

  std::vector<int> stack;  // open joints
  bool expect_name = true;
  bool root_done = false;
  std::string pending_kind = "ROOT";
  int pending_line = t.line;
  while (true) {
    if (expect_name) {
      // A joint header: NAME '{' OFFSET x y z [CHANNELS n ...] (End Site has no name / channels)
      const bool end_site = pending_kind == "End";
      Joint j;
      j.end_site = end_site;
      j.parent = stack.empty() ? -1 : stack.back();
      if (end_site) {
        Token site = lx.next();
        if (site.text != "Site") return fail(site.line, "expected 'Site' after 'End', found " + quoted(site.text));
        j.name = clip.joints[j.parent].name + "_end";
      } else {
        Token name = lx.next();
        if (name.text.empty()) return fail(name.line, "file ends where a joint name was expected");
        if (name.text == "{") return fail(name.line, "joint without a name");
        j.name = std::string(name.text);
      }
      Token brace = lx.next();
      if (brace.text != "{") return fail(brace.line, "expected '{' after the joint name, found " + quoted(brace.text));
      Token off = lx.next();
      if (off.text != "OFFSET") return fail(off.line, "expected 'OFFSET', found " + quoted(off.text));
      for (int k = 0; k < 3; ++k) {
        Token v = lx.next();
        if (!parse_double(v.text, j.offset[k]))
          return fail(v.line, "OFFSET needs 3 numbers, found " + quoted(v.text));
      }
      if (!end_site) {
        Token ch = lx.peek();
        if (ch.text == "CHANNELS") {
          lx.next();
          Token n = lx.next();
          long count = 0;
          if (!parse_int(n.text, count) || count < 0 || count > 6)
            return fail(n.line, "CHANNELS needs a count from 0 to 6, found " + quoted(n.text));
          for (long k = 0; k < count; ++k) {
            Token c = lx.next();
            Channel channel;
            if (!channel_from(c.text, channel))
              return fail(c.line, "unknown channel " + quoted(c.text) + " (expected X/Y/Z position/rotation)");
            for (Channel have : j.channels)
              if (have == channel) return fail(c.line, "channel " + quoted(c.text) + " given twice");
            j.channels.push_back(channel);
          }
        } else if (j.parent == -1) {
          return fail(ch.line, "the ROOT needs CHANNELS");
        }
      }
      j.channel_offset = clip.channel_count;
      clip.channel_count += static_cast<int>(j.channels.size());
      if (static_cast<int>(clip.joints.size()) >= kMaxJoints)
        return fail(pending_line, "more than " + std::to_string(kMaxJoints) + " joints");
      clip.joints.push_back(std::move(j));
      stack.push_back(static_cast<int>(clip.joints.size()) - 1);
      if (static_cast<int>(stack.size()) > kMaxDepth)
        return fail(pending_line, "joints nested deeper than " + std::to_string(kMaxDepth));
      expect_name = false;
      continue;
    }
    // Inside a joint: JOINT, End Site, or '}'.
    t = lx.next();
    if (t.text == "}") {
      stack.pop_back();
      if (stack.empty()) {
        root_done = true;
        break;
      }
    } else if (t.text == "JOINT" || t.text == "End") {
      if (clip.joints[stack.back()].end_site)
        return fail(t.line, "an End Site cannot have children");
      pending_kind = t.text == "End" ? "End" : "JOINT";
      pending_line = t.line;
      expect_name = true;
    } else if (t.text.empty()) {
      return fail(t.line, "file ends inside the hierarchy (missing '}')");
    } else {
      return fail(t.line, "expected 'JOINT', 'End Site' or '}', found " + quoted(t.text));
    }
  }
  (void)root_done;

  t = lx.next();
  if (t.text == "ROOT") return fail(t.line, "more than one ROOT is not supported");
  if (t.text != "MOTION") return fail(t.line, "expected 'MOTION' after the hierarchy, found " + quoted(t.text));
  // Frames: N  (also "Frames:N")
  t = lx.next();
  long frames = -1;
  if (t.text == "Frames:") {
    Token n = lx.next();
    if (!parse_int(n.text, frames)) return fail(n.line, "Frames: needs a whole number, found " + quoted(n.text));
  } else if (t.text.starts_with("Frames:")) {
    if (!parse_int(t.text.substr(7), frames)) return fail(t.line, "Frames: needs a whole number");
  } else {
    return fail(t.line, "expected 'Frames:', found " + quoted(t.text));
  }
  if (frames < 0 || frames > kMaxFrames)
    return fail(t.line, "Frames: " + std::to_string(frames) + " is out of range (0.." + std::to_string(kMaxFrames) + ")");
  t = lx.next();
  if (t.text != "Frame") return fail(t.line, "expected 'Frame Time:', found " + quoted(t.text));
  t = lx.next();
  double frame_time = 0;
  if (t.text == "Time:") {
    Token v = lx.next();
    if (!parse_double(v.text, frame_time)) return fail(v.line, "Frame Time: needs a number, found " + quoted(v.text));
    t = v;
  } else if (t.text.starts_with("Time:")) {
    if (!parse_double(t.text.substr(5), frame_time)) return fail(t.line, "Frame Time: needs a number");
  } else {
    return fail(t.line, "expected 'Frame Time:', found " + quoted(t.text));
  }
  if (!(frame_time > 1e-6 && frame_time < 10)) return fail(t.line, "Frame Time: must be in (1e-6, 10) seconds");
  const long total = frames * clip.channel_count;
  if (total > kMaxValues) return fail(t.line, "too much motion data (" + std::to_string(total) + " values)");
  clip.frame_count = static_cast<int>(frames);
  clip.frame_time = frame_time;
  clip.values.resize(static_cast<std::size_t>(total));
  for (long i = 0; i < total; ++i) {
    Token v = lx.next();
    if (v.text.empty())
      return fail(v.line, "file ends in frame " + std::to_string(i / clip.channel_count + 1) + " of " +
                              std::to_string(frames) + " (" + std::to_string(clip.channel_count) +
                              " values per frame)");
    if (!parse_double(v.text, clip.values[static_cast<std::size_t>(i)]))
      return fail(v.line, "expected a number in frame " + std::to_string(i / clip.channel_count + 1) + ", found " +
                              quoted(v.text));
  }
  t = lx.next();
  if (!t.text.empty())
    return fail(t.line, "more values than Frames: " + std::to_string(frames) + " x " +
                            std::to_string(clip.channel_count) + " channels");
  return clip;
}

void bvh_forward_kinematics(const Clip& clip, int frame, std::vector<Eigen::Isometry3d>& world) {
  world.resize(clip.joints.size());
  const double* v = clip.frame_count > 0 ? clip.frame(std::clamp(frame, 0, clip.frame_count - 1)) : nullptr;
  constexpr double kRad = std::numbers::pi / 180.0;
  for (std::size_t i = 0; i < clip.joints.size(); ++i) {
    const Joint& j = clip.joints[i];
    Eigen::Vector3d t = j.offset;
    Eigen::Matrix3d r = Eigen::Matrix3d::Identity();
    if (v) {
      for (std::size_t k = 0; k < j.channels.size(); ++k) {
        const double x = v[j.channel_offset + static_cast<int>(k)];
        switch (j.channels[k]) {
          case Channel::kXposition: t.x() += x; break;
          case Channel::kYposition: t.y() += x; break;
          case Channel::kZposition: t.z() += x; break;
          case Channel::kXrotation: r = r * Eigen::AngleAxisd(x * kRad, Eigen::Vector3d::UnitX()).toRotationMatrix(); break;
          case Channel::kYrotation: r = r * Eigen::AngleAxisd(x * kRad, Eigen::Vector3d::UnitY()).toRotationMatrix(); break;
          case Channel::kZrotation: r = r * Eigen::AngleAxisd(x * kRad, Eigen::Vector3d::UnitZ()).toRotationMatrix(); break;
        }
      }
    }
    Eigen::Isometry3d local = Eigen::Isometry3d::Identity();
    local.linear() = r;
    local.translation() = t;
    world[i] = j.parent < 0 ? local : world[static_cast<std::size_t>(j.parent)] * local;
  }
}

std::string format_bvh(const Clip& clip) {
  std::string out = "HIERARCHY\n";
  char buf[128];
  // Children lists, to write the tree.
  const int n = static_cast<int>(clip.joints.size());
  std::vector<std::vector<int>> children(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i)
    if (clip.joints[i].parent >= 0) children[static_cast<std::size_t>(clip.joints[i].parent)].push_back(i);
  // Iterative depth-first writing: (joint, next child index).
  std::vector<std::pair<int, std::size_t>> stack;
  auto indent = [&](std::size_t depth) { out.append(depth * 2, ' '); };
  auto open = [&](int i) {
    const Joint& j = clip.joints[i];
    indent(stack.size());
    if (j.end_site) out += "End Site\n";
    else out += (j.parent < 0 ? "ROOT " : "JOINT ") + j.name + "\n";
    indent(stack.size());
    out += "{\n";
    indent(stack.size() + 1);
    std::snprintf(buf, sizeof buf, "OFFSET %.6f %.6f %.6f\n", j.offset.x(), j.offset.y(), j.offset.z());
    out += buf;
    if (!j.end_site) {
      indent(stack.size() + 1);
      out += "CHANNELS " + std::to_string(j.channels.size());
      for (Channel c : j.channels) out += std::string(" ") + channel_name(c);
      out += "\n";
    }
    stack.push_back({i, 0});
  };
  for (int i = 0; i < n; ++i) {
    if (clip.joints[i].parent >= 0) continue;
    open(i);
    while (!stack.empty()) {
      auto& [j, next] = stack.back();
      if (next < children[static_cast<std::size_t>(j)].size()) {
        const int c = children[static_cast<std::size_t>(j)][next++];
        open(c);
      } else {
        stack.pop_back();
        indent(stack.size());
        out += "}\n";
      }
    }
  }
  out += "MOTION\nFrames: " + std::to_string(clip.frame_count) + "\n";
  std::snprintf(buf, sizeof buf, "Frame Time: %.7f\n", clip.frame_time);
  out += buf;
  for (int f = 0; f < clip.frame_count; ++f) {
    const double* v = clip.frame(f);
    for (int c = 0; c < clip.channel_count; ++c) {
      std::snprintf(buf, sizeof buf, c ? " %.6f" : "%.6f", v[c] == 0 ? 0.0 : v[c]);
      out += buf;
    }
    out += "\n";
  }
  return out;
}

}  // namespace hullcap::bvh
