#include "calib_solve.hpp"

#include <Eigen/Eigenvalues>
#include <cmath>
#include <cstdlib>
#include <map>
#include <opencv2/aruco.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <algorithm>
#include <sstream>

namespace hullcap::tools {

namespace {

constexpr double kDeg = 180.0 / 3.14159265358979323846;
constexpr double kMinMarkerSidePx = 6.0;

std::string fmt(double v, int prec = 2) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(prec);
  s << v;
  return s.str();
}

cv::Ptr<cv::aruco::DetectorParameters> detector_parameters() {
  auto p = cv::aruco::DetectorParameters::create();
  // Targets far away (a few metres, 640 px images) are small: accept small
  // markers; ChArUco corners get their own sub-pixel refinement.
  p->minMarkerPerimeterRate = 0.015;
  p->adaptiveThreshWinSizeMin = 3;
  p->adaptiveThreshWinSizeMax = 33;
  p->adaptiveThreshWinSizeStep = 6;
  p->polygonalApproxAccuracyRate = 0.05;
  p->perspectiveRemovePixelPerCell = 8;
  return p;
}

Eigen::Isometry3d from_rvec_tvec(const cv::Mat& rvec, const cv::Mat& tvec) {
  cv::Mat r;
  cv::Rodrigues(rvec, r);
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  for (int i = 0; i < 3; ++i) {
    t.translation()(i) = tvec.at<double>(i);
    for (int j = 0; j < 3; ++j) t.linear()(i, j) = r.at<double>(i, j);
  }
  return t;
}

cv::Mat camera_matrix(const Intrinsics& k) {
  return (cv::Mat_<double>(3, 3) << k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1);
}
cv::Mat dist_coeffs(const Intrinsics& k) { return (cv::Mat_<double>(1, 5) << k.k1, k.k2, k.p1, k.p2, k.k3); }

Eigen::Matrix3d exp_so3(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-15) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

}  // namespace

double rotation_angle_deg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return Eigen::AngleAxisd(a.transpose() * b).angle() * kDeg;
}

Detection detect_target(const cv::Mat& grey, const Target& target) {
  Detection d;
  std::map<std::string, std::pair<std::vector<std::vector<cv::Point2f>>, std::vector<int>>> by_dict;
  const auto params = detector_parameters();
  for (size_t fi = 0; fi < target.faces.size(); ++fi) {
    const TargetFace& face = target.faces[fi];
    auto it = by_dict.find(face.board.dictionary);
    if (it == by_dict.end()) {
      std::vector<std::vector<cv::Point2f>> corners, rejected;
      std::vector<int> ids;
      cv::aruco::detectMarkers(grey, dictionary_by_name(face.board.dictionary), corners, ids, params, rejected);
      it = by_dict.emplace(face.board.dictionary, std::make_pair(corners, ids)).first;
    }
    const auto& [all_corners, all_ids] = it->second;
    // The markers of this face only.
    std::vector<std::vector<cv::Point2f>> corners;
    std::vector<int> ids;
    for (size_t i = 0; i < all_ids.size(); ++i)
      if (all_ids[i] >= face.board.first_marker_id && all_ids[i] < face.board.first_marker_id + face.board.marker_count()) {
        corners.push_back(all_corners[i]);
        ids.push_back(all_ids[i]);
      }
    d.markers += static_cast<int>(ids.size());
    if (ids.empty()) continue;
    // Markers seen smaller than a few pixels across (minor axis of the
    // quadrilateral) give no usable corners.
    std::vector<double> minor_axes;
    for (const auto& m : corners) {
      cv::Point2f c = (m[0] + m[1] + m[2] + m[3]) * 0.25f;
      Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
      for (const auto& q : m) {
        const Eigen::Vector2d e(q.x - c.x, q.y - c.y);
        cov += e * e.transpose() / 4.0;
      }
      minor_axes.push_back(2.0 * std::sqrt(std::max(0.0, Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(cov).eigenvalues()(0))));
    }
    std::nth_element(minor_axes.begin(), minor_axes.begin() + static_cast<long>(minor_axes.size() / 2), minor_axes.end());
    if (minor_axes[minor_axes.size() / 2] < kMinMarkerSidePx) {
      ++d.faces_too_small;
      continue;
    }
    std::vector<cv::Point2f> cc;
    std::vector<int> cid;
    cv::aruco::interpolateCornersCharuco(corners, ids, grey, make_charuco(face.board), cc, cid, cv::noArray(),
                                         cv::noArray(), 2);
    if (!cc.empty()) {
      // Sub-pixel refinement with a window sized to the squares as they
      // appear (OpenCV's default window is small for large squares).
      double side = 1e9;
      for (const auto& m : corners) side = std::min(side, cv::norm(m[0] - m[1]) * face.board.square_m / face.board.marker_m);
      // Half-window about a tenth of a square: inside the square's corner
      // region, clear of the marker (measured in the studio: OpenCV's own
      // refinement left a +0.5 px bias, windows of 0.2 squares a bias from
      // the markers).
      const int win = std::clamp(static_cast<int>(side * 0.1), 2, 12);
      cv::cornerSubPix(grey, cc, cv::Size(win, win), cv::Size(-1, -1),
                       cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-4));
    }
    for (size_t i = 0; i < cid.size(); ++i) {
      // A corner too near the image border has part of its window cut off:
      // the corner finder is biased there.
      constexpr float kBorder = 6.0f;
      if (cc[i].x < kBorder || cc[i].y < kBorder || cc[i].x > grey.cols - 1 - kBorder || cc[i].y > grey.rows - 1 - kBorder)
        continue;
      d.point_index.push_back(target.point_index(static_cast<int>(fi), cid[i]));
      d.face.push_back(static_cast<int>(fi));
      d.corner_id.push_back(cid[i]);
      d.px.emplace_back(cc[i].x, cc[i].y);
    }
  }
  return d;
}

Result<IntrinsicsResult> calibrate_intrinsics(const std::string& camera_name, const Intrinsics& guess,
                                              const Target& board, const std::vector<Detection>& views,
                                              const IntrinsicsOptions& options) {
  IntrinsicsResult res;
  res.views_total = static_cast<int>(views.size());
  std::vector<std::vector<cv::Point3f>> obj;
  std::vector<std::vector<cv::Point2f>> img;
  constexpr int kGx = 8, kGy = 6;
  std::vector<bool> cells(kGx * kGy, false);
  for (const Detection& v : views) {
    if (static_cast<int>(v.px.size()) < options.min_corners) continue;
    std::vector<cv::Point3f> o;
    std::vector<cv::Point2f> i;
    for (size_t k = 0; k < v.px.size(); ++k) {
      const Eigen::Vector3d p = board.point(v.point_index[k]);
      o.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z()));
      i.emplace_back(static_cast<float>(v.px[k].x()), static_cast<float>(v.px[k].y()));
      const int cx = std::clamp(static_cast<int>(v.px[k].x() * kGx / guess.width), 0, kGx - 1);
      const int cy = std::clamp(static_cast<int>(v.px[k].y() * kGy / guess.height), 0, kGy - 1);
      cells[static_cast<size_t>(cy * kGx + cx)] = true;
    }
    obj.push_back(std::move(o));
    img.push_back(std::move(i));
  }
  res.views_used = static_cast<int>(obj.size());
  int covered = 0;
  for (bool c : cells) covered += c;
  res.coverage = static_cast<double>(covered) / cells.size();
  if (res.views_used < 3)
    return make_error(camera_name, "intrinsics",
                      "only " + std::to_string(res.views_used) + " of " + std::to_string(res.views_total) +
                          " views show the board with at least " + std::to_string(options.min_corners) +
                          " corners (3 needed)");
  if (res.views_used < options.recommended_views)
    res.warnings.push_back(camera_name + ": only " + std::to_string(res.views_used) + " usable views (" +
                           std::to_string(options.recommended_views) + " or more recommended)");
  if (res.coverage < options.min_coverage)
    res.warnings.push_back(camera_name + ": board corners cover only " + fmt(100 * res.coverage, 0) +
                           "% of the image (8 x 6 cells); add views near the edges and corners");
  int flags = 0;
  if (options.fix_k3) flags |= cv::CALIB_FIX_K3;
  if (options.fix_tangential) flags |= cv::CALIB_ZERO_TANGENT_DIST;
  cv::Mat k = camera_matrix(guess), dist = dist_coeffs(guess);
  if (!board.coplanar()) flags |= cv::CALIB_USE_INTRINSIC_GUESS;  // non-planar object: needs the guess
  std::vector<cv::Mat> rvecs, tvecs;
  const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 200, 1e-12);
  cv::Mat std_intr, std_extr, per_view_err;
  res.rms_px = cv::calibrateCamera(obj, img, cv::Size(guess.width, guess.height), k, dist, rvecs, tvecs, std_intr,
                                   std_extr, per_view_err, flags, criteria);
  // One round of outlier rejection: corners the detector misplaced (a
  // square cut by an edge, a blurred corner) would pull the lens model.
  std::vector<double> errs;
  std::vector<std::vector<double>> per_view(obj.size());
  for (size_t v = 0; v < obj.size(); ++v) {
    std::vector<cv::Point2f> proj;
    cv::projectPoints(obj[v], rvecs[v], tvecs[v], k, dist, proj);
    for (size_t i = 0; i < proj.size(); ++i) {
      per_view[v].push_back(cv::norm(proj[i] - img[v][i]));
      errs.push_back(per_view[v].back());
    }
  }
  std::vector<double> sorted = errs;
  std::nth_element(sorted.begin(), sorted.begin() + static_cast<long>(sorted.size() / 2), sorted.end());
  const double limit = std::max(0.3, 4.0 * sorted[sorted.size() / 2]);
  int dropped = 0;
  for (size_t v = 0; v < obj.size(); ++v) {
    std::vector<cv::Point3f> o;
    std::vector<cv::Point2f> i2;
    for (size_t i = 0; i < obj[v].size(); ++i) {
      if (per_view[v][i] > limit) {
        ++dropped;
        continue;
      }
      o.push_back(obj[v][i]);
      i2.push_back(img[v][i]);
    }
    obj[v] = std::move(o);
    img[v] = std::move(i2);
  }
  if (dropped > 0) {
    // Views that lost too much go.
    std::vector<std::vector<cv::Point3f>> o2;
    std::vector<std::vector<cv::Point2f>> i3;
    for (size_t v = 0; v < obj.size(); ++v)
      if (static_cast<int>(obj[v].size()) >= options.min_corners) {
        o2.push_back(obj[v]);
        i3.push_back(img[v]);
      }
    obj = std::move(o2);
    img = std::move(i3);
    res.views_used = static_cast<int>(obj.size());
    if (res.views_used < 3) return make_error(camera_name, "intrinsics", "too few consistent views after outlier rejection");
    res.rms_px = cv::calibrateCamera(obj, img, cv::Size(guess.width, guess.height), k, dist, rvecs, tvecs, std_intr,
                                     std_extr, per_view_err, flags | cv::CALIB_USE_INTRINSIC_GUESS, criteria);
  }
  res.outliers = dropped;
  if (std_intr.total() >= 4)
    res.sigma = Eigen::Vector4d(std_intr.at<double>(0), std_intr.at<double>(1), std_intr.at<double>(2), std_intr.at<double>(3));
  Intrinsics& out = res.intrinsics;
  out = guess;
  out.fx = k.at<double>(0, 0);
  out.fy = k.at<double>(1, 1);
  out.cx = k.at<double>(0, 2);
  out.cy = k.at<double>(1, 2);
  out.k1 = dist.at<double>(0);
  out.k2 = dist.at<double>(1);
  out.p1 = dist.at<double>(2);
  out.p2 = dist.at<double>(3);
  out.k3 = dist.at<double>(4);
  if (!std::isfinite(res.rms_px) || res.rms_px > 2.0)
    res.warnings.push_back(camera_name + ": intrinsics reprojection error " + fmt(res.rms_px, 3) +
                           " px is high (blur, a bent board, or a wrong board description?)");
  return res;
}

Result<ExtrinsicsResult> calibrate_extrinsics(const std::vector<Camera>& cameras, const std::vector<Shot>& shots,
                                              const ExtrinsicsOptions& options) {
  const int nc = static_cast<int>(cameras.size()), ns = static_cast<int>(shots.size());
  ExtrinsicsResult res;
  // Usable views and their PnP poses camera_T_target.
  struct View {
    int cam, shot;
    std::vector<Eigen::Vector3d> p_target;
    std::vector<Eigen::Vector2d> px;
    Eigen::Isometry3d camera_T_target;
  };
  std::vector<View> views;
  std::vector<int> seen_by(static_cast<size_t>(nc), 0);
  for (int s = 0; s < ns; ++s) {
    for (int c = 0; c < nc && c < static_cast<int>(shots[static_cast<size_t>(s)].per_camera.size()); ++c) {
      const Detection& d = shots[static_cast<size_t>(s)].per_camera[static_cast<size_t>(c)];
      if (d.px.empty()) continue;
      View v;
      v.cam = c;
      v.shot = s;
      std::vector<cv::Point3d> o;
      std::vector<cv::Point2d> i;
      const Camera& camera = cameras[static_cast<size_t>(c)];
      const Target& target = shots[static_cast<size_t>(s)].target;
      // Each face's corners must fit a plane-to-image homography (after
      // undistortion) to within options.face_fit_px: corners of boards seen
      // at grazing angles scatter by up to 2 px and would pull the poses.
      std::vector<bool> keep(d.px.size(), true);
      for (size_t fi = 0; fi < target.faces.size(); ++fi) {
        std::vector<cv::Point2d> plane, image;
        std::vector<size_t> idx;
        const auto bc = board_corners(target.faces[fi].board);
        for (size_t k = 0; k < d.px.size(); ++k)
          if (d.face[k] == static_cast<int>(fi)) {
            const Eigen::Vector3d& b = bc[static_cast<size_t>(d.corner_id[k])];
            plane.emplace_back(b.x(), b.y());
            const Eigen::Vector2d xy = camera.normalized_from_pixel(d.px[k]);
            image.emplace_back(xy.x(), xy.y());
            idx.push_back(k);
          }
        if (idx.empty()) continue;
        bool ok = idx.size() >= 6;
        double rms = 0;
        if (ok) {
          const cv::Mat h = cv::findHomography(plane, image, 0);
          ok = !h.empty();
          if (ok) {
            std::vector<cv::Point2d> mapped;
            cv::perspectiveTransform(plane, mapped, h);
            for (size_t k = 0; k < mapped.size(); ++k) rms += std::pow(cv::norm(mapped[k] - image[k]) * camera.intrinsics.fx, 2);
            rms = std::sqrt(rms / mapped.size());
            ok = rms <= options.face_fit_px;
          }
        }
        if (!ok) {
          for (size_t k : idx) keep[k] = false;
          res.warnings.push_back(camera.name + ": face '" + target.faces[fi].name + "' of shot '" +
                                 shots[static_cast<size_t>(s)].name + "' not used (" +
                                 (idx.size() < 6 ? std::to_string(idx.size()) + " corners, 6 needed"
                                                 : "corners off a plane by " + fmt(rms, 2) + " px rms") + ")");
        }
      }
      for (size_t k = 0; k < d.px.size(); ++k) {
        if (!keep[k]) continue;
        v.p_target.push_back(shots[static_cast<size_t>(s)].target.point(d.point_index[k]));
        v.px.push_back(d.px[k]);
        o.emplace_back(v.p_target.back().x(), v.p_target.back().y(), v.p_target.back().z());
        i.emplace_back(d.px[k].x(), d.px[k].y());
      }
      if (static_cast<int>(v.px.size()) < options.min_points) continue;
      const Intrinsics& k = cameras[static_cast<size_t>(c)].intrinsics;
      cv::Mat rvec, tvec;
      if (!cv::solvePnP(o, i, camera_matrix(k), dist_coeffs(k), rvec, tvec, false, cv::SOLVEPNP_ITERATIVE)) continue;
      v.camera_T_target = from_rvec_tvec(rvec, tvec);
      ++seen_by[static_cast<size_t>(c)];
      views.push_back(std::move(v));
    }
  }
  for (int c = 0; c < nc; ++c)
    if (!seen_by[static_cast<size_t>(c)])
      return make_error(cameras[static_cast<size_t>(c)].name, "extrinsics",
                        "the camera sees no calibration target in any shot (at least " +
                            std::to_string(options.min_points) + " corners needed)");

  // Chain the poses: world-placed targets are known; then alternate.
  std::vector<bool> cam_known(static_cast<size_t>(nc), false), shot_known(static_cast<size_t>(ns), false);
  res.world_T_camera.assign(static_cast<size_t>(nc), Eigen::Isometry3d::Identity());
  res.world_T_target.assign(static_cast<size_t>(ns), Eigen::Isometry3d::Identity());
  bool any_world = false;
  for (int s = 0; s < ns; ++s)
    if (shots[static_cast<size_t>(s)].target.world_placed) {
      shot_known[static_cast<size_t>(s)] = true;
      for (const View& v : views) any_world |= v.shot == s;
    }
  if (!any_world)
    return make_error("calibration", "extrinsics",
                      "no camera sees a world-placed target (placement world, e.g. the floor board): the world frame is undefined");
  for (bool changed = true; changed;) {
    changed = false;
    // Prefer the view with most points for each unknown.
    for (int c = 0; c < nc; ++c) {
      if (cam_known[static_cast<size_t>(c)]) continue;
      const View* best = nullptr;
      for (const View& v : views)
        if (v.cam == c && shot_known[static_cast<size_t>(v.shot)] && (!best || v.px.size() > best->px.size())) best = &v;
      if (best) {
        res.world_T_camera[static_cast<size_t>(c)] =
            res.world_T_target[static_cast<size_t>(best->shot)] * best->camera_T_target.inverse(Eigen::Isometry);
        cam_known[static_cast<size_t>(c)] = changed = true;
      }
    }
    for (int s = 0; s < ns; ++s) {
      if (shot_known[static_cast<size_t>(s)]) continue;
      const View* best = nullptr;
      for (const View& v : views)
        if (v.shot == s && cam_known[static_cast<size_t>(v.cam)] && (!best || v.px.size() > best->px.size())) best = &v;
      if (best) {
        res.world_T_target[static_cast<size_t>(s)] = res.world_T_camera[static_cast<size_t>(best->cam)] * best->camera_T_target;
        shot_known[static_cast<size_t>(s)] = changed = true;
      }
    }
  }
  for (int c = 0; c < nc; ++c)
    if (!cam_known[static_cast<size_t>(c)])
      return make_error(cameras[static_cast<size_t>(c)].name, "extrinsics",
                        "no chain of shared targets links this camera to the world-placed target");

  // Objects standing on the floor: keep only their heading and place.
  for (int s = 0; s < ns; ++s)
    if (shots[static_cast<size_t>(s)].target.on_floor) {
      Eigen::Isometry3d& t = res.world_T_target[static_cast<size_t>(s)];
      const double yaw = std::atan2(t.linear()(1, 0), t.linear()(0, 0));
      t.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
      t.translation().z() = 0;
    }

  // Joint refinement. Parameters: 6 per camera pose, 4 per camera for fx fy
  // cx cy (with the intrinsics calibration as a prior: a camera's focal
  // length and its distance trade off in one view, the object's known
  // heights across many places pin it, as in Tsai's non-coplanar method),
  // 6 per free shot, 3 per floor-standing shot (heading, x, y). Rotation
  // increments are left-multiplied (world axes), translations added.
  std::vector<int> cam_block(static_cast<size_t>(nc)), intr_block(static_cast<size_t>(nc), -1),
      shot_block(static_cast<size_t>(ns), -1);
  int np = 0;
  for (int c = 0; c < nc; ++c) cam_block[static_cast<size_t>(c)] = (np += 6) - 6;
  if (options.refine_intrinsics)
    for (int c = 0; c < nc; ++c) intr_block[static_cast<size_t>(c)] = (np += 4) - 4;
  for (int s = 0; s < ns; ++s)
    if (!shots[static_cast<size_t>(s)].target.world_placed && shot_known[static_cast<size_t>(s)])
      shot_block[static_cast<size_t>(s)] = (np += 6) - 6;
  std::vector<bool> frozen(static_cast<size_t>(np), false);
  for (int s = 0; s < ns; ++s)
    if (shot_block[static_cast<size_t>(s)] >= 0 && shots[static_cast<size_t>(s)].target.on_floor)
      for (int j : {0, 1, 5}) frozen[static_cast<size_t>(shot_block[static_cast<size_t>(s)] + j)] = true;
  std::vector<Eigen::Vector4d> sigma(static_cast<size_t>(nc));
  for (int c = 0; c < nc; ++c) {
    const Intrinsics& k = cameras[static_cast<size_t>(c)].intrinsics;
    sigma[static_cast<size_t>(c)] = static_cast<size_t>(c) < options.intrinsics_sigma.size()
                                        ? options.intrinsics_sigma[static_cast<size_t>(c)]
                                        : Eigen::Vector4d(0.02 * k.fx, 0.02 * k.fy, 10, 10);
    sigma[static_cast<size_t>(c)] = sigma[static_cast<size_t>(c)].cwiseMax(1e-6);
  }
  constexpr double kObservationSigmaPx = 0.1;  // corner accuracy measured in the studio
  auto apply_intrinsics = [](Camera cam, const double* d) {
    cam.intrinsics.fx += d[0];
    cam.intrinsics.fy += d[1];
    cam.intrinsics.cx += d[2];
    cam.intrinsics.cy += d[3];
    return cam;
  };
  std::vector<Camera> cams = cameras;
  for (int c = 0; c < nc; ++c) cams[static_cast<size_t>(c)].world_T_camera = res.world_T_camera[static_cast<size_t>(c)];
  std::vector<Eigen::Isometry3d> targets = res.world_T_target;

  auto apply = [](Eigen::Isometry3d pose, const double* delta) {
    pose.linear() = exp_so3({delta[0], delta[1], delta[2]}) * pose.linear();
    pose.translation() += Eigen::Vector3d(delta[3], delta[4], delta[5]);
    return pose;
  };
  // Residual of one view (2 per point) under given poses.
  auto view_residual = [&](const View& v, const Camera& cam, const Eigen::Isometry3d& world_T_target, double* r) {
    for (size_t k = 0; k < v.px.size(); ++k) {
      Eigen::Vector2d px;
      if (!cam.project(world_T_target * v.p_target[k], px)) px = v.px[k] + Eigen::Vector2d(1e3, 1e3);
      r[2 * k] = px.x() - v.px[k].x();
      r[2 * k + 1] = px.y() - v.px[k].y();
    }
  };
  size_t nr = 0;
  std::vector<size_t> offset;
  for (const View& v : views) {
    offset.push_back(nr);
    nr += 2 * v.px.size();
  }
  const size_t n_obs = nr;
  if (options.refine_intrinsics) nr += 4 * static_cast<size_t>(nc);  // the priors
  auto residuals = [&](const std::vector<Camera>& cs, const std::vector<Eigen::Isometry3d>& ts, Eigen::VectorXd& r) {
    r.resize(static_cast<Eigen::Index>(nr));
    for (size_t i = 0; i < views.size(); ++i)
      view_residual(views[i], cs[static_cast<size_t>(views[i].cam)], ts[static_cast<size_t>(views[i].shot)], r.data() + offset[i]);
    if (options.refine_intrinsics)
      for (int c = 0; c < nc; ++c) {
        const Intrinsics& a = cs[static_cast<size_t>(c)].intrinsics;
        const Intrinsics& b = cameras[static_cast<size_t>(c)].intrinsics;
        const Eigen::Vector4d d(a.fx - b.fx, a.fy - b.fy, a.cx - b.cx, a.cy - b.cy);
        for (int j = 0; j < 4; ++j)
          r(static_cast<Eigen::Index>(n_obs + 4 * static_cast<size_t>(c) + static_cast<size_t>(j))) =
              kObservationSigmaPx * d(j) / sigma[static_cast<size_t>(c)](j);
      }
  };
  auto weights = [&](const Eigen::VectorXd& r) {
    Eigen::VectorXd w(r.size());
    for (Eigen::Index i = 0; i < r.size(); i += 2) {
      const double n = std::hypot(r(i), r(i + 1));
      w(i) = w(i + 1) = n <= options.huber_px ? 1.0 : options.huber_px / n;
    }
    return w;
  };
  auto robust_cost = [&](const Eigen::VectorXd& r) {
    double c = 0;
    for (Eigen::Index i = 0; i < r.size(); i += 2) {
      const double n = std::hypot(r(i), r(i + 1));
      c += n <= options.huber_px ? 0.5 * n * n : options.huber_px * (n - 0.5 * options.huber_px);
    }
    return c;
  };
  auto rms_of = [&](const Eigen::VectorXd& r) {
    const Eigen::Index n = static_cast<Eigen::Index>(n_obs);
    return n ? std::sqrt(r.head(n).squaredNorm() / static_cast<double>(n / 2)) : 0.0;
  };

  Eigen::VectorXd r;
  residuals(cams, targets, r);
  res.initial_rms_px = rms_of(r);
  double cost = robust_cost(r);
  double lambda = 1e-3;
  for (int iter = 0; iter < options.max_iterations; ++iter) {
    res.iterations = iter + 1;
    // Numeric Jacobian, block by block (a view depends on its camera and its shot only).
    Eigen::MatrixXd jac = Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(nr), np);
    for (size_t i = 0; i < views.size(); ++i) {
      const View& v = views[i];
      const int blocks[3] = {cam_block[static_cast<size_t>(v.cam)], shot_block[static_cast<size_t>(v.shot)],
                             intr_block[static_cast<size_t>(v.cam)]};
      std::vector<double> rp(2 * v.px.size()), rm(2 * v.px.size());
      for (int b = 0; b < 3; ++b) {
        if (blocks[b] < 0) continue;
        for (int j = 0; j < (b == 2 ? 4 : 6); ++j) {
          if (frozen[static_cast<size_t>(blocks[b] + j)]) continue;
          const double h = b == 2 ? 1e-4 : 1e-6;
          double delta[6] = {0, 0, 0, 0, 0, 0};
          for (int sign = 0; sign < 2; ++sign) {
            delta[j] = sign == 0 ? h : -h;
            Camera cam = cams[static_cast<size_t>(v.cam)];
            Eigen::Isometry3d tgt = targets[static_cast<size_t>(v.shot)];
            if (b == 0)
              cam.world_T_camera = apply(cam.world_T_camera, delta);
            else if (b == 1)
              tgt = apply(tgt, delta);
            else
              cam = apply_intrinsics(cam, delta);
            view_residual(v, cam, tgt, sign == 0 ? rp.data() : rm.data());
          }
          for (size_t k = 0; k < rp.size(); ++k)
            jac(static_cast<Eigen::Index>(offset[i] + k), blocks[b] + j) = (rp[k] - rm[k]) / (2 * h);
        }
      }
    }
    if (options.refine_intrinsics)
      for (int c = 0; c < nc; ++c)
        for (int j = 0; j < 4; ++j)
          jac(static_cast<Eigen::Index>(n_obs + 4 * static_cast<size_t>(c) + static_cast<size_t>(j)),
              intr_block[static_cast<size_t>(c)] + j) = kObservationSigmaPx / sigma[static_cast<size_t>(c)](j);
    const Eigen::VectorXd w = weights(r);
    const Eigen::MatrixXd jtw = jac.transpose() * w.asDiagonal();
    Eigen::MatrixXd h = jtw * jac;
    Eigen::VectorXd g = jtw * r;
    for (int j = 0; j < np; ++j)
      if (frozen[static_cast<size_t>(j)]) {
        h(j, j) = 1.0;
        g(j) = 0.0;
      }
    bool improved = false;
    for (int tries = 0; tries < 10 && !improved; ++tries) {
      Eigen::MatrixXd a = h;
      a.diagonal() += lambda * h.diagonal().cwiseMax(1e-9);
      const Eigen::VectorXd step = -a.ldlt().solve(g);
      std::vector<Camera> cs = cams;
      std::vector<Eigen::Isometry3d> ts = targets;
      for (int c = 0; c < nc; ++c) {
        cs[static_cast<size_t>(c)].world_T_camera =
            apply(cs[static_cast<size_t>(c)].world_T_camera, step.data() + cam_block[static_cast<size_t>(c)]);
        if (intr_block[static_cast<size_t>(c)] >= 0)
          cs[static_cast<size_t>(c)] = apply_intrinsics(cs[static_cast<size_t>(c)], step.data() + intr_block[static_cast<size_t>(c)]);
      }
      for (int s = 0; s < ns; ++s)
        if (shot_block[static_cast<size_t>(s)] >= 0)
          ts[static_cast<size_t>(s)] = apply(ts[static_cast<size_t>(s)], step.data() + shot_block[static_cast<size_t>(s)]);
      Eigen::VectorXd r2;
      residuals(cs, ts, r2);
      const double cost2 = robust_cost(r2);
      if (cost2 < cost) {
        const double rel = (cost - cost2) / std::max(cost, 1e-30);
        cams = std::move(cs);
        targets = std::move(ts);
        r = std::move(r2);
        cost = cost2;
        lambda = std::max(lambda / 10, 1e-12);
        improved = true;
        if (rel < 1e-12 || step.norm() < 1e-12) iter = options.max_iterations;  // converged
      } else {
        lambda *= 10;
      }
    }
    if (!improved) break;
  }
  for (int c = 0; c < nc; ++c) {
    // Re-orthonormalise against drift from the many small rotations.
    Eigen::Isometry3d& p = cams[static_cast<size_t>(c)].world_T_camera;
    p.linear() = Eigen::Quaterniond(p.linear()).normalized().toRotationMatrix();
    res.world_T_camera[static_cast<size_t>(c)] = p;
  }
  res.intrinsics.clear();
  for (const auto& c : cams) res.intrinsics.push_back(c.intrinsics);
  res.world_T_target = targets;
  res.rms_px.assign(static_cast<size_t>(nc), 0.0);
  res.points.assign(static_cast<size_t>(nc), 0);
  std::vector<double> sq(static_cast<size_t>(nc), 0.0);
  for (size_t i = 0; i < views.size(); ++i) {
    const View& v = views[i];
    for (size_t k = 0; k < 2 * v.px.size(); ++k) sq[static_cast<size_t>(v.cam)] += r(static_cast<Eigen::Index>(offset[i] + k)) * r(static_cast<Eigen::Index>(offset[i] + k));
    res.points[static_cast<size_t>(v.cam)] += static_cast<int>(v.px.size());
  }
  for (int c = 0; c < nc; ++c) {
    res.rms_px[static_cast<size_t>(c)] = std::sqrt(sq[static_cast<size_t>(c)] / std::max(1, res.points[static_cast<size_t>(c)]));
    if (res.rms_px[static_cast<size_t>(c)] > 1.0)
      res.warnings.push_back(cameras[static_cast<size_t>(c)].name + ": extrinsics reprojection error " +
                             fmt(res.rms_px[static_cast<size_t>(c)], 3) + " px is high (moved target or camera between shots?)");
    if (res.points[static_cast<size_t>(c)] < 20)
      res.warnings.push_back(cameras[static_cast<size_t>(c)].name + ": only " + std::to_string(res.points[static_cast<size_t>(c)]) +
                             " target corners seen for the extrinsics (20 or more recommended)");
  }
  res.rms_px_overall = rms_of(r);
  return res;
}

}  // namespace hullcap::tools
