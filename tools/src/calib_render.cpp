#include "calib_render.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/aruco.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

namespace hullcap::tools {

Result<RenderFace> make_render_face(const BoardSpec& spec, const Eigen::Isometry3d& world_T_board,
                                    int texels_per_square) {
  // Our own drawing of OpenCV's board, so that the geometry is exact by
  // construction: texel = board (x, y) / square * n - 0.5 (texel centres at
  // integers), square (i, j) covers texels [i n, (i+1) n) x [j n, (j+1) n).
  // Markers go where OpenCV's board says (objPoints, corner 0 = the marker
  // image's top-left), squares holding a marker are white, the others black.
  auto board = make_charuco(spec);
  const int n = texels_per_square;
  const double scale = n / spec.square_m;
  cv::Mat tex(spec.squares_y * n, spec.squares_x * n, CV_8U, cv::Scalar(0));
  std::vector<bool> white(static_cast<size_t>(spec.squares_x * spec.squares_y), false);
  for (size_t m = 0; m < board->objPoints.size(); ++m) {
    const auto& q = board->objPoints[m];
    const double mx = (q[0].x + q[2].x) / 2, my = (q[0].y + q[2].y) / 2;
    const int i = static_cast<int>(std::floor(mx / spec.square_m)), j = static_cast<int>(std::floor(my / spec.square_m));
    if (i < 0 || j < 0 || i >= spec.squares_x || j >= spec.squares_y)
      return make_error("calibration target", "", "a marker of OpenCV's board lies outside the board");
    white[static_cast<size_t>(j * spec.squares_x + i)] = true;
  }
  for (int j = 0; j < spec.squares_y; ++j)
    for (int i = 0; i < spec.squares_x; ++i)
      if (white[static_cast<size_t>(j * spec.squares_x + i)]) tex(cv::Rect(i * n, j * n, n, n)).setTo(255);
  for (size_t m = 0; m < board->objPoints.size(); ++m) {
    const auto& q = board->objPoints[m];
    const int side = static_cast<int>(std::lround(cv::norm(q[1] - q[0]) * scale));
    cv::Mat marker;
    cv::aruco::drawMarker(board->dictionary, board->ids[m], side, marker, 1);
    const cv::Point2f src[4] = {{-0.5f, -0.5f}, {side - 0.5f, -0.5f}, {side - 0.5f, side - 0.5f}, {-0.5f, side - 0.5f}};
    cv::Point2f dst[4];
    for (int k = 0; k < 4; ++k)
      dst[k] = cv::Point2f(static_cast<float>(q[static_cast<size_t>(k)].x * scale - 0.5),
                           static_cast<float>(q[static_cast<size_t>(k)].y * scale - 0.5));
    const cv::Mat h = cv::getPerspectiveTransform(src, dst);
    cv::Mat warped, mask;
    cv::warpPerspective(marker, warped, h, tex.size(), cv::INTER_NEAREST, cv::BORDER_CONSTANT, cv::Scalar(0));
    cv::warpPerspective(cv::Mat(marker.size(), CV_8U, cv::Scalar(255)), mask, h, tex.size(), cv::INTER_NEAREST,
                        cv::BORDER_CONSTANT, cv::Scalar(0));
    warped.copyTo(tex, mask);
  }
  RenderFace f;
  f.world_T_board = world_T_board;
  f.texture = tex;
  f.texel_from_board << scale, 0, -0.5, 0, scale, -0.5;
  // Check against the detector: every corner found where the map says.
  const int pad = n;
  cv::Mat padded;
  cv::copyMakeBorder(tex, padded, pad, pad, pad, pad, cv::BORDER_CONSTANT, cv::Scalar(255));
  std::vector<std::vector<cv::Point2f>> corners;
  std::vector<int> ids;
  cv::aruco::detectMarkers(padded, board->dictionary, corners, ids);
  std::vector<cv::Point2f> cc;
  std::vector<int> cid;
  if (!ids.empty()) cv::aruco::interpolateCornersCharuco(corners, ids, padded, board, cc, cid);
  if (static_cast<int>(cid.size()) != spec.corner_count())
    return make_error("calibration target", "", "the drawn ChArUco board is not fully detectable");
  cv::Mat smooth;  // a touch of blur so that the corner finder has a gradient to work with
  cv::GaussianBlur(padded, smooth, cv::Size(0, 0), 1.0);
  cv::cornerSubPix(smooth, cc, cv::Size(n / 4, n / 4), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-4));
  const std::vector<Eigen::Vector3d> bc = board_corners(spec);
  for (size_t i = 0; i < cid.size(); ++i) {
    const Eigen::Vector2d expect = f.texel_from_board * Eigen::Vector3d(bc[static_cast<size_t>(cid[i])].x(), bc[static_cast<size_t>(cid[i])].y(), 1.0);
    if ((expect - Eigen::Vector2d(cc[i].x - pad, cc[i].y - pad)).norm() > 0.1)
      return make_error("calibration target", "", "the drawn ChArUco board disagrees with OpenCV's corner numbering: corner " + std::to_string(cid[i]) + " expected " + std::to_string(expect.x()) + "," + std::to_string(expect.y()) + " found " + std::to_string(cc[i].x - pad) + "," + std::to_string(cc[i].y - pad));
  }
  const double margin = 0.5 * spec.square_m;
  f.lo = {-margin, -margin};
  f.hi = {spec.squares_x * spec.square_m + margin, spec.squares_y * spec.square_m + margin};
  return f;
}

Result<std::vector<RenderFace>> render_faces(const Target& target, const Eigen::Isometry3d& world_T_target,
                                             int texels_per_square) {
  std::vector<RenderFace> out;
  for (const auto& face : target.faces) {
    // Rigid fit (Kabsch) of the board's own corners onto the listed points.
    const auto bc = board_corners(face.board);
    Eigen::Vector3d mb = Eigen::Vector3d::Zero(), mt = Eigen::Vector3d::Zero();
    for (size_t i = 0; i < bc.size(); ++i) {
      mb += bc[i];
      mt += face.p_target[i];
    }
    mb /= static_cast<double>(bc.size());
    mt /= static_cast<double>(bc.size());
    Eigen::Matrix3d h = Eigen::Matrix3d::Zero();
    for (size_t i = 0; i < bc.size(); ++i) h += (bc[i] - mb) * (face.p_target[i] - mt).transpose();
    Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Eigen::Matrix3d r = svd.matrixV() * svd.matrixU().transpose();
    if (r.determinant() < 0) {
      Eigen::Matrix3d v = svd.matrixV();
      v.col(2) *= -1;
      r = v * svd.matrixU().transpose();
    }
    Eigen::Isometry3d target_T_board = Eigen::Isometry3d::Identity();
    target_T_board.linear() = r;
    target_T_board.translation() = mt - r * mb;
    auto f = make_render_face(face.board, world_T_target * target_T_board, texels_per_square);
    if (!f) return f.error();
    out.push_back(std::move(*f));
  }
  return out;
}

RayTable make_ray_table(const Camera& camera, int supersample) {
  RayTable t;
  t.width = camera.intrinsics.width;
  t.height = camera.intrinsics.height;
  t.supersample = supersample;
  t.dirs.resize(static_cast<size_t>(t.width) * t.height * supersample * supersample);
  size_t k = 0;
  for (int v = 0; v < t.height; ++v)
    for (int u = 0; u < t.width; ++u)
      for (int sy = 0; sy < supersample; ++sy)
        for (int sx = 0; sx < supersample; ++sx) {
          const Eigen::Vector2d px(u + (sx + 0.5) / supersample - 0.5, v + (sy + 0.5) / supersample - 0.5);
          t.dirs[k++] = camera.unproject(px).cast<float>();
        }
  return t;
}

namespace {

double sample_texture(const cv::Mat& tex, double x, double y) {
  // Bilinear, white outside the drawing (the board's printed margin).
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const double fx = x - x0, fy = y - y0;
  auto at = [&](int xx, int yy) -> double {
    if (xx < 0 || yy < 0 || xx >= tex.cols || yy >= tex.rows) return 255.0;
    return tex.at<unsigned char>(yy, xx);
  };
  return (1 - fy) * ((1 - fx) * at(x0, y0) + fx * at(x0 + 1, y0)) + fy * ((1 - fx) * at(x0, y0 + 1) + fx * at(x0 + 1, y0 + 1));
}

double background(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, bool floor) {
  if (floor && dir.z() < -1e-9 && origin.z() > 0) {
    const double t = -origin.z() / dir.z();
    const Eigen::Vector3d p = origin + t * dir;
    // 1 m tiles of two close greys plus a smooth variation: texture, but
    // nothing a marker detector would take for a marker.
    const int tile = (static_cast<int>(std::floor(p.x())) + static_cast<int>(std::floor(p.y()))) & 1;
    return 95.0 + 12.0 * tile + 8.0 * std::sin(1.3 * p.x()) * std::cos(0.9 * p.y());
  }
  const Eigen::Vector3d d = dir.normalized();
  return 140.0 + 20.0 * d.z() + 10.0 * std::sin(3.0 * d.x() + 2.0 * d.y());
}

}  // namespace

cv::Mat render_view(const Camera& camera, const RayTable& rays, const std::vector<RenderFace>& faces,
                    const RenderOptions& options) {
  const int w = rays.width, h = rays.height, s2 = rays.supersample * rays.supersample;
  cv::Mat img(h, w, CV_8U);
  // Faces in the camera frame: board_T_camera rotation and camera centre.
  struct FaceCam {
    Eigen::Matrix3d r;  // board_R_camera
    Eigen::Vector3d o;  // camera centre in the board frame
    const RenderFace* face;
  };
  std::vector<FaceCam> fc;
  for (const auto& f : faces) {
    const Eigen::Isometry3d board_T_camera = f.world_T_board.inverse(Eigen::Isometry) * camera.world_T_camera;
    fc.push_back({board_T_camera.linear(), board_T_camera.translation(), &f});
  }
  const Eigen::Matrix3d world_R_camera = camera.world_T_camera.linear();
  const Eigen::Vector3d origin = camera.center_world();
  std::mt19937_64 rng(options.seed);
  std::normal_distribution<double> noise(0.0, options.noise_sigma);
  size_t k = 0;
  for (int v = 0; v < h; ++v) {
    unsigned char* row = img.ptr<unsigned char>(v);
    for (int u = 0; u < w; ++u) {
      double sum = 0;
      for (int s = 0; s < s2; ++s, ++k) {
        const Eigen::Vector3d d = rays.dirs[k].cast<double>();
        double best_t = 1e300, value = -1;
        for (const auto& f : fc) {
          const Eigen::Vector3d db = f.r * d;
          if (std::abs(db.z()) < 1e-12) continue;
          const double t = -f.o.z() / db.z();
          if (t <= 0 || t >= best_t) continue;
          const double x = f.o.x() + t * db.x(), y = f.o.y() + t * db.y();
          const RenderFace& rf = *f.face;
          if (x < rf.lo.x() || y < rf.lo.y() || x > rf.hi.x() || y > rf.hi.y()) continue;
          const Eigen::Vector2d tx = rf.texel_from_board * Eigen::Vector3d(x, y, 1.0);
          best_t = t;
          // Print: black 25, white 225, times the face's shading.
          value = rf.gain * (25.0 + 200.0 / 255.0 * sample_texture(rf.texture, tx.x(), tx.y()));
        }
        if (value < 0) value = background(origin, world_R_camera * d, options.floor);
        sum += value;
      }
      const double g = sum / s2 + (options.noise_sigma > 0 ? noise(rng) : 0.0);
      row[u] = static_cast<unsigned char>(std::clamp(std::lround(g), 0L, 255L));
    }
  }
  return img;
}

}  // namespace hullcap::tools
