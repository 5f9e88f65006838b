#include "calib_target.hpp"

#include <Eigen/Eigenvalues>
#include <charconv>
#include <cmath>
#include <map>
#include <sstream>

namespace hullcap::tools {

namespace {

const std::map<std::string, int>& dictionaries() {
  static const std::map<std::string, int> d = {
      {"DICT_4X4_50", cv::aruco::DICT_4X4_50},     {"DICT_4X4_100", cv::aruco::DICT_4X4_100},
      {"DICT_4X4_250", cv::aruco::DICT_4X4_250},   {"DICT_4X4_1000", cv::aruco::DICT_4X4_1000},
      {"DICT_5X5_50", cv::aruco::DICT_5X5_50},     {"DICT_5X5_100", cv::aruco::DICT_5X5_100},
      {"DICT_5X5_250", cv::aruco::DICT_5X5_250},   {"DICT_5X5_1000", cv::aruco::DICT_5X5_1000},
      {"DICT_6X6_50", cv::aruco::DICT_6X6_50},     {"DICT_6X6_100", cv::aruco::DICT_6X6_100},
      {"DICT_6X6_250", cv::aruco::DICT_6X6_250},   {"DICT_6X6_1000", cv::aruco::DICT_6X6_1000},
  };
  return d;
}

int dictionary_size(const std::string& name) {
  const auto pos = name.rfind('_');
  return pos == std::string::npos ? 0 : std::atoi(name.c_str() + pos + 1);
}

std::vector<std::string_view> words_of(std::string_view line) {
  std::vector<std::string_view> w;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    size_t j = i;
    while (j < line.size() && line[j] != ' ' && line[j] != '\t') ++j;
    if (j > i) w.push_back(line.substr(i, j - i));
    i = j;
  }
  return w;
}

bool to_double(std::string_view s, double& out) {
  auto r = std::from_chars(s.data(), s.data() + s.size(), out);
  return r.ec == std::errc() && r.ptr == s.data() + s.size() && std::isfinite(out);
}

bool to_int(std::string_view s, int& out) {
  auto r = std::from_chars(s.data(), s.data() + s.size(), out);
  return r.ec == std::errc() && r.ptr == s.data() + s.size();
}

std::string num(double d) {
  char buf[64];
  auto r = std::to_chars(buf, buf + sizeof buf, d);
  std::string s(buf, r.ptr);
  return s == "-0" ? "0" : s;
}

}  // namespace

int Target::point_count() const {
  int n = 0;
  for (const auto& f : faces) n += static_cast<int>(f.p_target.size());
  return n;
}

int Target::point_index(int face, int corner_id) const {
  int base = 0;
  for (int i = 0; i < face; ++i) base += static_cast<int>(faces[static_cast<size_t>(i)].p_target.size());
  return base + corner_id;
}

Eigen::Vector3d Target::point(int index) const {
  for (const auto& f : faces) {
    if (index < static_cast<int>(f.p_target.size())) return f.p_target[static_cast<size_t>(index)];
    index -= static_cast<int>(f.p_target.size());
  }
  return Eigen::Vector3d::Zero();
}

bool Target::coplanar(double tolerance_m) const {
  std::vector<Eigen::Vector3d> pts;
  for (const auto& f : faces) pts.insert(pts.end(), f.p_target.begin(), f.p_target.end());
  if (pts.size() < 4) return true;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : pts) mean += p;
  mean /= static_cast<double>(pts.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& p : pts) cov += (p - mean) * (p - mean).transpose();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
  const Eigen::Vector3d normal = es.eigenvectors().col(0);
  for (const auto& p : pts)
    if (std::abs((p - mean).dot(normal)) > tolerance_m) return false;
  return true;
}

cv::Ptr<cv::aruco::Dictionary> dictionary_by_name(const std::string& name, bool* ok) {
  const auto it = dictionaries().find(name);
  if (ok) *ok = it != dictionaries().end();
  return cv::aruco::getPredefinedDictionary(it == dictionaries().end() ? cv::aruco::DICT_4X4_250 : it->second);
}

cv::Ptr<cv::aruco::CharucoBoard> make_charuco(const BoardSpec& spec) {
  auto board = cv::aruco::CharucoBoard::create(spec.squares_x, spec.squares_y, static_cast<float>(spec.square_m),
                                               static_cast<float>(spec.marker_m), dictionary_by_name(spec.dictionary));
  std::vector<int> ids(board->ids.size());
  for (size_t i = 0; i < ids.size(); ++i) ids[i] = spec.first_marker_id + static_cast<int>(i);
  board->setIds(ids);
  return board;
}

std::vector<Eigen::Vector3d> board_corners(const BoardSpec& spec) {
  auto board = make_charuco(spec);
  std::vector<Eigen::Vector3d> out;
  for (const auto& p : board->chessboardCorners) out.emplace_back(p.x, p.y, p.z);
  // OpenCV stores float corners; use the exact multiples of the square size.
  for (auto& p : out) {
    p.x() = std::round(p.x() / spec.square_m) * spec.square_m;
    p.y() = std::round(p.y() / spec.square_m) * spec.square_m;
    p.z() = 0;
  }
  return out;
}

TargetFace make_face(const std::string& name, const BoardSpec& spec, const Eigen::Isometry3d& target_T_board) {
  TargetFace f;
  f.name = name;
  f.board = spec;
  for (const auto& c : board_corners(spec)) f.p_target.push_back(target_T_board * c);
  return f;
}

Result<Target> parse_target(std::string_view text, std::string_view source_view) {
  const std::string source(source_view);
  Target t;
  bool header = false, units = false, placement = false;
  int line_no = 0;
  std::vector<int> face_lines;
  std::vector<std::vector<bool>> seen;
  auto err = [&](int line, std::string reason) {
    return make_error(source, "line " + std::to_string(line), std::move(reason));
  };
  auto check_face_complete = [&]() -> Status {
    if (t.faces.empty()) return {};
    const TargetFace& f = t.faces.back();
    int have = 0;
    for (bool b : seen.back()) have += b;
    if (have != f.board.corner_count())
      return err(face_lines.back(), "face '" + f.name + "' lists " + std::to_string(have) + " points, its " +
                                        std::to_string(f.board.squares_x) + "x" + std::to_string(f.board.squares_y) +
                                        " ChArUco board has " + std::to_string(f.board.corner_count()) + " corners");
    return {};
  };
  size_t pos = 0;
  while (pos < text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    std::string_view line = text.substr(pos, end - pos);
    pos = end + 1;
    ++line_no;
    if (auto h = line.find('#'); h != std::string_view::npos) line = line.substr(0, h);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    const auto w = words_of(line);
    if (w.empty()) continue;
    if (!header) {
      if (w.size() != 2 || w[0] != "hullcap-target")
        return err(line_no, "not a hullcap target file: the first line must be 'hullcap-target 1'");
      if (w[1] != "1") return err(line_no, "unsupported target format version " + std::string(w[1]) + " (this build reads 1)");
      header = true;
    } else if (w[0] == "units") {
      if (w.size() != 2 || w[1] != "length=m") return err(line_no, "units must be 'units length=m'");
      units = true;
    } else if (w[0] == "name") {
      if (w.size() != 2) return err(line_no, "'name' needs one word");
      t.name = std::string(w[1]);
    } else if (w[0] == "placement") {
      if (w.size() != 2 || (w[1] != "world" && w[1] != "free" && w[1] != "floor"))
        return err(line_no, "placement must be 'world' (points are world coordinates), 'floor' or 'free'");
      t.world_placed = w[1] == "world";
      t.on_floor = w[1] == "floor";
      placement = true;
    } else if (w[0] == "face") {
      if (!units) return err(line_no, "the 'units length=m' line must come before the first face");
      if (auto s = check_face_complete(); !s) return s.error();
      if (w.size() != 9 || w[2] != "charuco")
        return err(line_no, "expected 'face NAME charuco SQUARES_X SQUARES_Y SQUARE_M MARKER_M DICTIONARY FIRST_ID'");
      TargetFace f;
      f.name = std::string(w[1]);
      BoardSpec& b = f.board;
      b.dictionary = std::string(w[7]);
      if (!to_int(w[3], b.squares_x) || !to_int(w[4], b.squares_y) || b.squares_x < 3 || b.squares_y < 3 ||
          b.squares_x > 64 || b.squares_y > 64)
        return err(line_no, "squares must be whole numbers in [3, 64]");
      if (!to_double(w[5], b.square_m) || !to_double(w[6], b.marker_m) || b.square_m <= 0 || b.marker_m <= 0 ||
          b.marker_m >= b.square_m)
        return err(line_no, "square and marker sizes must be positive metres with marker < square");
      bool known = false;
      dictionary_by_name(b.dictionary, &known);
      if (!known) return err(line_no, "unknown dictionary '" + b.dictionary + "' (DICT_4X4_50 .. DICT_6X6_1000)");
      if (!to_int(w[8], b.first_marker_id) || b.first_marker_id < 0 ||
          b.first_marker_id + b.marker_count() > dictionary_size(b.dictionary))
        return err(line_no, "marker ids " + std::string(w[8]) + ".." + std::to_string(b.first_marker_id + b.marker_count() - 1) +
                                " do not fit in " + b.dictionary);
      for (const auto& other : t.faces) {
        if (other.name == f.name) return err(line_no, "face '" + f.name + "' is defined twice");
        if (other.board.dictionary == b.dictionary &&
            other.board.first_marker_id < b.first_marker_id + b.marker_count() &&
            b.first_marker_id < other.board.first_marker_id + other.board.marker_count())
          return err(line_no, "face '" + f.name + "' shares marker ids with face '" + other.name + "'");
      }
      f.p_target.assign(static_cast<size_t>(b.corner_count()), Eigen::Vector3d::Zero());
      seen.emplace_back(static_cast<size_t>(b.corner_count()), false);
      face_lines.push_back(line_no);
      t.faces.push_back(std::move(f));
    } else if (w[0] == "point") {
      if (t.faces.empty()) return err(line_no, "'point' before the first 'face'");
      TargetFace& f = t.faces.back();
      int id = 0;
      Eigen::Vector3d p;
      if (w.size() != 5 || !to_int(w[1], id) || !to_double(w[2], p.x()) || !to_double(w[3], p.y()) ||
          !to_double(w[4], p.z()))
        return err(line_no, "expected 'point ID X Y Z' (metres)");
      if (id < 0 || id >= f.board.corner_count())
        return err(line_no, "point id " + std::to_string(id) + " is outside face '" + f.name + "' (0.." +
                                std::to_string(f.board.corner_count() - 1) + "); wrong point count for this board?");
      if (seen.back()[static_cast<size_t>(id)]) return err(line_no, "point id " + std::to_string(id) + " given twice");
      seen.back()[static_cast<size_t>(id)] = true;
      f.p_target[static_cast<size_t>(id)] = p;
    } else {
      return err(line_no, "unknown key '" + std::string(w[0]) + "' (expected units, name, placement, face, point)");
    }
  }
  if (!header) return make_error(source, "", "empty file, expected 'hullcap-target 1'");
  if (auto s = check_face_complete(); !s) return s.error();
  if (!placement) return err(line_no, "no 'placement world|free' line");
  if (t.faces.empty()) return err(line_no, "no faces");
  return t;
}

std::string format_target(const Target& t) {
  std::ostringstream s;
  s << "hullcap-target 1\n# calibration target (docs/calibration.md); corner ids in OpenCV's ChArUco order\n"
    << "units length=m\nname " << (t.name.empty() ? "target" : t.name) << "\nplacement "
    << (t.world_placed ? "world" : t.on_floor ? "floor" : "free") << "\n";
  for (const auto& f : t.faces) {
    const BoardSpec& b = f.board;
    s << "\nface " << f.name << " charuco " << b.squares_x << " " << b.squares_y << " " << num(b.square_m) << " "
      << num(b.marker_m) << " " << b.dictionary << " " << b.first_marker_id << "\n";
    for (size_t i = 0; i < f.p_target.size(); ++i)
      s << "point " << i << " " << num(f.p_target[i].x()) << " " << num(f.p_target[i].y()) << " "
        << num(f.p_target[i].z()) << "\n";
  }
  return s.str();
}

}  // namespace hullcap::tools
