// The project's rig format (docs/rig-format.md) and the import of the
// paper's JSON layout. Text in, text out: core opens no files.
#include "hullcap/core/rig.hpp"

#include <Eigen/SVD>
#include <charconv>
#include <cmath>
#include <string>
#include <system_error>
#include <vector>

#include "hullcap/core/json.hpp"

namespace hullcap {

namespace {

constexpr int kRigFormatVersion = 1;
constexpr double kPi = 3.14159265358979323846;

std::string format_number(double d) {
  char buf[64];
  auto res = std::to_chars(buf, buf + sizeof buf, d);  // shortest text that reads back exactly
  if (res.ec != std::errc()) return "nan";
  std::string s(buf, res.ptr);
  if (s == "-0") s = "0";
  return s;
}

std::vector<std::string_view> split_words(std::string_view line) {
  std::vector<std::string_view> words;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    size_t j = i;
    while (j < line.size() && line[j] != ' ' && line[j] != '\t') ++j;
    if (j > i) words.push_back(line.substr(i, j - i));
    i = j;
  }
  return words;
}

bool parse_double(std::string_view word, double& out) {
  if (!word.empty() && word[0] == '+') word.remove_prefix(1);
  auto res = std::from_chars(word.data(), word.data() + word.size(), out);
  return res.ec == std::errc() && res.ptr == word.data() + word.size() && std::isfinite(out);
}

struct Parser {
  std::string source;
  int line_no = 0;
  Error error(std::string reason) const { return make_error(source, "line " + std::to_string(line_no), std::move(reason)); }
  Error error_at(int line, std::string reason) const {
    return make_error(source, "line " + std::to_string(line), std::move(reason));
  }
};

// Reads exactly n numbers after the key.
Result<std::vector<double>> numbers(const Parser& p, const std::vector<std::string_view>& words, size_t n) {
  const std::string key(words[0]);
  if (words.size() - 1 != n)
    return p.error("'" + key + "' needs " + std::to_string(n) + (n == 1 ? " number" : " numbers") + ", found " +
                   std::to_string(words.size() - 1));
  std::vector<double> v(n);
  for (size_t i = 0; i < n; ++i)
    if (!parse_double(words[i + 1], v[i]))
      return p.error("'" + key + "': '" + std::string(words[i + 1]) + "' is not a finite number");
  return v;
}

struct CameraDraft {
  Camera camera;
  int line = 0;
  unsigned seen = 0;  // bit per key
};

enum CameraKey : unsigned {
  kSize = 1u << 0,
  kFocal = 1u << 1,
  kPrincipal = 1u << 2,
  kDistortion = 1u << 3,
  kPosition = 1u << 4,
  kRotation = 1u << 5,
};
constexpr unsigned kAllCameraKeys = kSize | kFocal | kPrincipal | kDistortion | kPosition | kRotation;

const char* camera_key_name(unsigned bit) {
  switch (bit) {
    case kSize: return "size";
    case kFocal: return "focal";
    case kPrincipal: return "principal";
    case kDistortion: return "distortion";
    case kPosition: return "position";
    case kRotation: return "world_R_camera";
  }
  return "?";
}

Status finish_camera(const Parser& p, const CameraDraft& d) {
  for (unsigned bit = 1; bit & kAllCameraKeys; bit <<= 1)
    if (!(d.seen & bit))
      return p.error_at(d.line, "camera '" + d.camera.name + "' has no '" + camera_key_name(bit) + "' line");
  return {};
}

}  // namespace

Result<Rig> parse_rig(std::string_view text, std::string_view source_view) {
  Parser p;
  p.source = std::string(source_view);
  Rig rig;
  bool have_header = false, have_units = false, have_volume = false, have_name = false, have_rate = false;
  std::vector<CameraDraft> drafts;

  size_t pos = 0;
  while (pos <= text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    std::string_view line = text.substr(pos, end - pos);
    pos = end + 1;
    ++p.line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (auto hash = line.find('#'); hash != std::string_view::npos) line = line.substr(0, hash);
    const auto words = split_words(line);
    if (words.empty()) {
      if (end == text.size()) break;
      continue;
    }
    const std::string_view key = words[0];

    if (!have_header) {
      if (key != "hullcap-rig")
        return p.error("not a hullcap rig file: the first line must be 'hullcap-rig " +
                       std::to_string(kRigFormatVersion) + "'");
      if (words.size() != 2) return p.error("'hullcap-rig' needs the format version");
      double version = 0;
      if (!parse_double(words[1], version) || version != std::floor(version))
        return p.error("format version '" + std::string(words[1]) + "' is not a whole number");
      if (version != kRigFormatVersion)
        return p.error("unsupported rig format version " + std::string(words[1]) + " (this build reads version " +
                       std::to_string(kRigFormatVersion) + ")");
      have_header = true;
      continue;
    }

    if (key == "camera") {
      if (!have_units) return p.error("the 'units' line must come before the first camera");
      if (words.size() != 2) return p.error("'camera' needs exactly one name (no spaces)");
      if (!drafts.empty())
        if (auto s = finish_camera(p, drafts.back()); !s) return s.error();
      for (const auto& d : drafts)
        if (d.camera.name == words[1])
          return p.error("camera '" + std::string(words[1]) + "' is defined twice (first at line " +
                         std::to_string(d.line) + ")");
      CameraDraft d;
      d.camera.name = std::string(words[1]);
      d.line = p.line_no;
      drafts.push_back(std::move(d));
      continue;
    }

    if (drafts.empty()) {
      // Rig-level keys.
      if (key == "units") {
        if (words.size() != 3 || words[1] != "length=m" || words[2] != "image=px")
          return p.error("units must be 'units length=m image=px' (metres and pixels)");
        have_units = true;
      } else if (key == "name") {
        if (words.size() != 2) return p.error("'name' needs exactly one word");
        rig.name = std::string(words[1]);
        have_name = true;
      } else if (key == "frame_rate_hz") {
        auto v = numbers(p, words, 1);
        if (!v) return v.error();
        if ((*v)[0] <= 0 || (*v)[0] > 1000) return p.error("frame_rate_hz must be in (0, 1000]");
        rig.frame_rate_hz = (*v)[0];
        have_rate = true;
      } else if (key == "active_volume") {
        auto v = numbers(p, words, 6);
        if (!v) return v.error();
        rig.active_volume.min = {(*v)[0], (*v)[1], (*v)[2]};
        rig.active_volume.max = {(*v)[3], (*v)[4], (*v)[5]};
        if (!(rig.active_volume.min.array() < rig.active_volume.max.array()).all())
          return p.error("active_volume: every min must be below its max (min x y z  max x y z)");
        have_volume = true;
      } else {
        return p.error("unknown key '" + std::string(key) + "' (expected units, name, frame_rate_hz, active_volume or camera)");
      }
      continue;
    }

    // Camera keys.
    CameraDraft& d = drafts.back();
    Intrinsics& k = d.camera.intrinsics;
    unsigned bit = 0;
    if (key == "size") {
      bit = kSize;
      auto v = numbers(p, words, 2);
      if (!v) return v.error();
      for (double x : *v)
        if (x < 1 || x > 65536 || x != std::floor(x)) return p.error("size: width and height must be whole numbers in [1, 65536]");
      k.width = static_cast<int>((*v)[0]);
      k.height = static_cast<int>((*v)[1]);
    } else if (key == "focal") {
      bit = kFocal;
      auto v = numbers(p, words, 2);
      if (!v) return v.error();
      if ((*v)[0] <= 0 || (*v)[1] <= 0) return p.error("focal: fx and fy must be positive (pixels)");
      k.fx = (*v)[0];
      k.fy = (*v)[1];
    } else if (key == "principal") {
      bit = kPrincipal;
      auto v = numbers(p, words, 2);
      if (!v) return v.error();
      k.cx = (*v)[0];
      k.cy = (*v)[1];
    } else if (key == "distortion") {
      bit = kDistortion;
      auto v = numbers(p, words, 5);
      if (!v) return v.error();
      k.k1 = (*v)[0];
      k.k2 = (*v)[1];
      k.p1 = (*v)[2];
      k.p2 = (*v)[3];
      k.k3 = (*v)[4];
    } else if (key == "position") {
      bit = kPosition;
      auto v = numbers(p, words, 3);
      if (!v) return v.error();
      d.camera.world_T_camera.translation() = Eigen::Vector3d((*v)[0], (*v)[1], (*v)[2]);
    } else if (key == "world_R_camera") {
      bit = kRotation;
      auto v = numbers(p, words, 9);
      if (!v) return v.error();
      Eigen::Matrix3d r;
      for (int i = 0; i < 9; ++i) r(i / 3, i % 3) = (*v)[static_cast<size_t>(i)];
      const double err = (r.transpose() * r - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
      if (err > 1e-6) return p.error("world_R_camera is not a rotation (R^T R differs from I by " + format_number(err) + ")");
      if (r.determinant() < 0) return p.error("world_R_camera is a reflection (determinant -1), not a rotation");
      if (err > 1e-12) {
        // Hand-edited, rounded numbers: use the nearest rotation. (Files we
        // write carry exact doubles and are kept bit for bit.)
        Eigen::JacobiSVD<Eigen::Matrix3d> svd(r, Eigen::ComputeFullU | Eigen::ComputeFullV);
        r = svd.matrixU() * svd.matrixV().transpose();
      }
      d.camera.world_T_camera.linear() = r;
    } else {
      return p.error("unknown camera key '" + std::string(key) +
                     "' (expected size, focal, principal, distortion, position, world_R_camera)");
    }
    if (d.seen & bit) return p.error("camera '" + d.camera.name + "': '" + std::string(key) + "' given twice");
    d.seen |= bit;
  }

  if (!have_header) return make_error(p.source, "", "empty file, expected 'hullcap-rig 1' on the first line");
  if (!drafts.empty())
    if (auto s = finish_camera(p, drafts.back()); !s) return s.error();
  const std::string at_end = "line " + std::to_string(p.line_no);
  if (!have_units) return make_error(p.source, at_end, "no 'units length=m image=px' line");
  if (!have_name) return make_error(p.source, at_end, "no 'name' line");
  if (!have_rate) return make_error(p.source, at_end, "no 'frame_rate_hz' line");
  if (!have_volume) return make_error(p.source, at_end, "no 'active_volume' line");
  if (drafts.empty()) return make_error(p.source, at_end, "no cameras (expected 'camera NAME' sections)");
  for (auto& d : drafts) rig.cameras.push_back(std::move(d.camera));
  return rig;
}

std::string format_rig(const Rig& rig) {
  std::string s;
  // Appending piecewise: "literal" + std::string trips GCC 12's -Wrestrict.
  auto put = [&s](double v) {
    s += ' ';
    s += format_number(v);
  };
  auto line = [&s, &put](std::string_view key, std::initializer_list<double> values) {
    s += key;
    for (double v : values) put(v);
    s += "\n";
  };
  s += "hullcap-rig ";
  s += std::to_string(kRigFormatVersion);
  s += '\n';
  s += "# hullcap rig file (docs/rig-format.md). World frame: right-handed, z up, floor z = 0.\n";
  s += "# Camera frame: OpenCV's (x right, y down, z forward). Distortion: OpenCV k1 k2 p1 p2 k3.\n";
  s += "units length=m image=px\n";
  s += "name ";
  s += rig.name.empty() ? std::string("unnamed") : rig.name;
  s += '\n';
  line("frame_rate_hz", {rig.frame_rate_hz});
  const Box3& b = rig.active_volume;
  s += "active_volume";
  for (int i = 0; i < 3; ++i) put(b.min(i));
  for (int i = 0; i < 3; ++i) put(b.max(i));
  s += "   # min x y z, max x y z\n";
  for (const Camera& c : rig.cameras) {
    const Intrinsics& k = c.intrinsics;
    const Eigen::Matrix3d r = c.world_T_camera.linear();
    const Eigen::Vector3d t = c.world_T_camera.translation();
    s += "\ncamera ";
    s += c.name;
    s += '\n';
    line("  size", {static_cast<double>(k.width), static_cast<double>(k.height)});
    line("  focal", {k.fx, k.fy});
    line("  principal", {k.cx, k.cy});
    line("  distortion", {k.k1, k.k2, k.p1, k.p2, k.k3});
    line("  position", {t.x(), t.y(), t.z()});
    s += "  world_R_camera";
    for (int i = 0; i < 9; ++i) put(r(i / 3, i % 3));
    s += "\n";
  }
  return s;
}

Result<Rig> import_paper_rig_json(std::string_view json_text, std::string_view source_view) {
  const std::string source(source_view);
  auto doc = parse_json(json_text, source);
  if (!doc) return doc.error();
  const JsonValue& root = *doc;
  if (!root.is_object()) return json_error(root, source, "expected a JSON object (the paper rig)");

  auto vec3 = [&](const JsonValue& obj, std::string_view key) -> Result<Eigen::Vector3d> {
    auto m = json_member(obj, key, JsonValue::Type::kArray, source);
    if (!m) return m.error();
    const JsonValue& a = **m;
    if (a.size() != 3) return json_error(a, source, "'" + std::string(key) + "' needs 3 numbers");
    Eigen::Vector3d v;
    for (int i = 0; i < 3; ++i) {
      const JsonValue& item = a.array()[static_cast<size_t>(i)];
      if (!item.is_number()) return json_error(item, source, "'" + std::string(key) + "' needs 3 numbers");
      v(i) = item.number();
    }
    return v;
  };

  Rig rig;
  auto name = json_member(root, "name", JsonValue::Type::kString, source);
  if (!name) return name.error();
  rig.name = (*name)->string();
  for (char& ch : rig.name)
    if (ch == ' ' || ch == '\t') ch = '_';
  if (root.find("frame_rate_hz")) {
    auto rate = json_number(root, "frame_rate_hz", source, 1e-3, 1000);
    if (!rate) return rate.error();
    rig.frame_rate_hz = *rate;
  }
  auto vol = json_member(root, "active_volume", JsonValue::Type::kObject, source);
  if (!vol) return vol.error();
  auto vmin = vec3(**vol, "min");
  if (!vmin) return vmin.error();
  auto vmax = vec3(**vol, "max");
  if (!vmax) return vmax.error();
  rig.active_volume = {*vmin, *vmax};
  if (!(vmin->array() < vmax->array()).all())
    return json_error(**vol, source, "active_volume: every min must be below its max");

  auto cams = json_member(root, "cameras", JsonValue::Type::kArray, source);
  if (!cams) return cams.error();
  if ((*cams)->size() == 0) return json_error(**cams, source, "no cameras");
  for (const JsonValue& jc : (*cams)->array()) {
    if (!jc.is_object()) return json_error(jc, source, "a camera must be a JSON object");
    Camera c;
    auto cname = json_member(jc, "name", JsonValue::Type::kString, source);
    if (!cname) return cname.error();
    c.name = (*cname)->string();
    if (c.name.empty() || c.name.find_first_of(" \t#") != std::string::npos)
      return json_error(jc, source, "camera name '" + c.name + "' must be one word without '#'");
    for (const Camera& other : rig.cameras)
      if (other.name == c.name) return json_error(jc, source, "camera '" + c.name + "' appears twice");
    auto w = json_number(jc, "width", source, 1, 65536);
    if (!w) return w.error();
    auto h = json_number(jc, "height", source, 1, 65536);
    if (!h) return h.error();
    auto hfov = json_number(jc, "hfov_deg", source, 1, 179);
    if (!hfov) return hfov.error();
    auto position = vec3(jc, "position");
    if (!position) return position.error();
    auto target = vec3(jc, "look_at");
    if (!target) return target.error();
    auto up = vec3(jc, "up");
    if (!up) return up.error();
    if ((*target - *position).norm() < 1e-9) return json_error(jc, source, "camera '" + c.name + "': look_at equals position");
    if ((*target - *position).normalized().cross(up->normalized()).norm() < 1e-6)
      return json_error(jc, source, "camera '" + c.name + "': 'up' is parallel to the viewing direction");
    Intrinsics& k = c.intrinsics;
    k.width = static_cast<int>(*w);
    k.height = static_cast<int>(*h);
    if (k.width != *w || k.height != *h) return json_error(jc, source, "width and height must be whole numbers");
    k.fx = k.fy = (k.width / 2.0) / std::tan(*hfov * kPi / 360.0);
    double dx = 0, dy = 0;
    if (const JsonValue* off = jc.find("principal_offset_px")) {
      if (!off->is_array() || off->size() != 2 || !off->array()[0].is_number() || !off->array()[1].is_number())
        return json_error(*off, source, "'principal_offset_px' needs 2 numbers");
      dx = off->array()[0].number();
      dy = off->array()[1].number();
    }
    k.cx = k.width / 2.0 + dx;
    k.cy = k.height / 2.0 + dy;
    for (auto [key, dst] : {std::pair<const char*, double*>{"k1", &k.k1}, {"k2", &k.k2}, {"p1", &k.p1}, {"p2", &k.p2}, {"k3", &k.k3}}) {
      if (!jc.find(key)) continue;
      auto v = json_number(jc, key, source, -10, 10);
      if (!v) return v.error();
      *dst = *v;
    }
    c.world_T_camera = look_at(*position, *target, *up);
    rig.cameras.push_back(std::move(c));
  }
  return rig;
}

}  // namespace hullcap
