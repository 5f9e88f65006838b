// The virtual studio: colour conversion, determinism, exact masks (checked
// by brute-force ray casting through the distorted camera), the cast shadow,
// noise statistics, drift, and no allocation per frame.
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

#include <catch2/catch.hpp>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <random>
#include <vector>

#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/studio.hpp"

using namespace hullcap;

namespace {

Rig paper_rig(std::vector<int> cameras) {
  auto rig = hal::load_rig_file(std::string(HULLCAP_SHARED_DIR) + "/benchmark/paper_rig.json");
  REQUIRE(rig.ok());
  Rig out = *rig;
  out.cameras.clear();
  for (int c : cameras) out.cameras.push_back(rig->cameras[c]);
  return out;
}

body::Pose test_pose() {
  body::Pose p = body::Pose::Zero();
  p[body::kRootX] = 0.3;
  p[body::kRootY] = -0.2;
  p[body::kRootZ] = 1.0;
  p[body::kPelvisRotation] = 0.4;
  p[body::kShoulderLAbduction] = 1.2;
  p[body::kShoulderRFlexion] = 0.7;
  p[body::kElbowRFlexion] = 0.9;
  p[body::kHipLFlexion] = 0.5;
  p[body::kKneeLFlexion] = 0.7;
  return p;
}

// Möller-Trumbore: distance along the ray to the triangle, or -1.
double ray_triangle(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Eigen::Vector3d& a,
                    const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d e1 = b - a, e2 = c - a, p = d.cross(e2);
  const double det = e1.dot(p);
  if (std::abs(det) < 1e-15) return -1;
  const double inv = 1.0 / det;
  const Eigen::Vector3d s = o - a;
  const double u = s.dot(p) * inv;
  if (u < 0 || u > 1) return -1;
  const Eigen::Vector3d q = s.cross(e1);
  const double v = d.dot(q) * inv;
  if (v < 0 || u + v > 1) return -1;
  const double t = e2.dot(q) * inv;
  return t > 0 ? t : -1;
}

bool ray_hits_mesh(const sim::Studio& studio, const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
  const auto verts = studio.posed_vertices();
  const auto& mesh = studio.mesh();
  for (int t = 0; t < mesh.triangle_count; ++t) {
    const auto& tri = mesh.triangles[t];
    if (ray_triangle(o, d, verts[tri[0]], verts[tri[1]], verts[tri[2]]) > 0) return true;
  }
  return false;
}

struct Frame {
  std::vector<std::uint8_t> yuyv;
  Image<std::uint8_t> silhouette, shadow;
  sim::RenderStats stats;
};

Frame render(sim::Studio& studio, int camera, const body::Pose& pose, int frame_index) {
  Frame f;
  const int w = studio.width(camera), h = studio.height(camera);
  f.yuyv.resize(studio.frame_bytes(camera));
  f.silhouette.reset(w, h);
  f.shadow.reset(w, h);
  f.stats = studio.render(camera, pose, frame_index, f.yuyv.data(), f.silhouette.view(), f.shadow.view());
  return f;
}

}  // namespace

TEST_CASE("BT.601 limited-range conversion, and agreement with OpenCV's YUYV decoder") {
  double y, u, v;
  sim::rgb_to_yuv(255, 255, 255, y, u, v);
  CHECK(y == Approx(235).margin(0.01));
  CHECK(u == Approx(128).margin(0.01));
  CHECK(v == Approx(128).margin(0.01));
  sim::rgb_to_yuv(0, 0, 0, y, u, v);
  CHECK(y == Approx(16).margin(0.01));
  sim::rgb_to_yuv(255, 0, 0, y, u, v);
  CHECK(y == Approx(81.48).margin(0.05));
  CHECK(u == Approx(90.22).margin(0.05));
  CHECK(v == Approx(240).margin(0.05));

  // Round trip of grey-free colours through one YUYV pair.
  std::mt19937 rng(5);
  std::uniform_int_distribution<int> byte(20, 235);
  for (int i = 0; i < 200; ++i) {
    const int r = byte(rng), g = byte(rng), b = byte(rng);
    sim::rgb_to_yuv(r, g, b, y, u, v);
    const std::uint8_t pair[4] = {static_cast<std::uint8_t>(std::lround(y)), static_cast<std::uint8_t>(std::lround(u)),
                                  static_cast<std::uint8_t>(std::lround(y)), static_cast<std::uint8_t>(std::lround(v))};
    std::uint8_t rgb[6];
    sim::yuyv_to_rgb(pair, 2, 1, rgb);
    CHECK(std::abs(rgb[0] - r) <= 2);
    CHECK(std::abs(rgb[1] - g) <= 2);
    CHECK(std::abs(rgb[2] - b) <= 2);
  }

  // OpenCV's YUY2 decoder uses the same BT.601 limited-range matrix.
  cv::Mat yuyv(48, 64, CV_8UC2);
  cv::randu(yuyv, 16, 236);
  cv::Mat ours(48, 64, CV_8UC3), theirs;
  sim::yuyv_to_rgb(yuyv.ptr<std::uint8_t>(), 64, 48, ours.ptr<std::uint8_t>());
  cv::cvtColor(yuyv, theirs, cv::COLOR_YUV2RGB_YUY2);
  cv::Mat diff;
  cv::absdiff(ours, theirs, diff);
  double max_diff = 0;
  cv::minMaxLoc(diff.reshape(1), nullptr, &max_diff);
  CHECK(max_diff <= 2);
}

TEST_CASE("init rejects a rig without cameras, odd widths and a light from below") {
  sim::Studio studio;
  Rig empty;
  empty.name = "empty";
  auto st = studio.init(empty, body::default_body_shape());
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().reason.find("no cameras") != std::string::npos);

  Rig odd = paper_rig({0});
  odd.cameras[0].intrinsics.width = 639;
  st = studio.init(odd, body::default_body_shape());
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().where.find("cam0") != std::string::npos);

  sim::StudioOptions below;
  below.light_direction = Eigen::Vector3d(0.3, 0.2, -1.0);
  st = studio.init(paper_rig({0}), body::default_body_shape(), below);
  CHECK_FALSE(st.ok());
}

TEST_CASE("deterministic for (seed, camera, frame): call order does not matter, the seed does") {
  const Rig rig = paper_rig({0, 4});
  sim::Studio a, b, c;
  sim::StudioOptions options;
  options.seed = 42;
  options.illumination_drift = true;
  REQUIRE(a.init(rig, body::default_body_shape(), options).ok());
  REQUIRE(b.init(rig, body::default_body_shape(), options).ok());
  options.seed = 43;
  REQUIRE(c.init(rig, body::default_body_shape(), options).ok());
  const body::Pose pose = test_pose();

  const Frame a3 = render(a, 1, pose, 3);
  // b renders other frames and cameras first.
  (void)render(b, 0, body::Pose::Zero(), 9);
  (void)render(b, 1, pose, 4);
  const Frame b3 = render(b, 1, pose, 3);
  CHECK(a3.yuyv == b3.yuyv);
  CHECK(std::equal(a3.silhouette.data(), a3.silhouette.data() + 640 * 480, b3.silhouette.data()));

  const Frame c3 = render(c, 1, pose, 3);
  CHECK(a3.yuyv != c3.yuyv);  // other noise
  CHECK(std::equal(a3.silhouette.data(), a3.silhouette.data() + 640 * 480, c3.silhouette.data()));  // same truth
  const Frame a4 = render(a, 1, pose, 4);
  CHECK(a3.yuyv != a4.yuyv);  // noise changes from frame to frame

  std::vector<std::uint8_t> e1(a.frame_bytes(0)), e2(a.frame_bytes(0));
  a.render_empty(0, 17, e1.data());
  b.render_empty(0, 17, e2.data());
  CHECK(e1 == e2);
}

TEST_CASE("silhouette mask = pixels whose distorted viewing ray hits the mesh (brute-force ray casting)") {
  const Rig rig = paper_rig({0});
  REQUIRE(rig.cameras[0].intrinsics.k1 != 0);  // the check goes through the lens distortion
  sim::Studio studio;
  REQUIRE(studio.init(rig, body::default_body_shape()).ok());
  const body::Pose pose = test_pose();
  const Frame f = render(studio, 0, pose, 0);
  const Camera& cam = rig.cameras[0];
  REQUIRE(f.stats.silhouette_pixels > 1000);

  int x0 = 640, y0 = 480, x1 = -1, y1 = -1;
  for (int y = 0; y < 480; ++y)
    for (int x = 0; x < 640; ++x)
      if (f.silhouette.at(x, y)) {
        x0 = std::min(x0, x); x1 = std::max(x1, x);
        y0 = std::min(y0, y); y1 = std::max(y1, y);
      }
  REQUIRE(x1 > x0);
  CHECK(x0 > 3);
  CHECK(y0 > 3);
  CHECK(x1 < 636);
  CHECK(y1 < 476);
  int mismatches = 0, checked = 0, foreground = 0;
  for (int y = y0 - 3; y <= y1 + 3; ++y) {
    for (int x = x0 - 3; x <= x1 + 3; ++x) {
      const Ray ray = cam.ray(Eigen::Vector2d(x, y));
      const bool hit = ray_hits_mesh(studio, ray.origin, ray.direction);
      const bool mask = f.silhouette.at(x, y) == kForeground;
      mismatches += hit != mask;
      foreground += mask;
      ++checked;
    }
  }
  INFO("checked " << checked << " pixels, " << foreground << " foreground, " << mismatches << " mismatches");
  CHECK(foreground == f.stats.silhouette_pixels);
  // Only pixel centres within float rounding of a triangle edge may differ.
  CHECK(mismatches <= foreground / 500 + 2);

  // Every mesh vertex projects (with distortion) onto the silhouette.
  int outside = 0;
  for (const Eigen::Vector3d& v : studio.posed_vertices()) {
    Eigen::Vector2d px;
    REQUIRE(cam.project(v, px));
    bool near = false;
    for (int dy = -1; dy <= 1 && !near; ++dy)
      for (int dx = -1; dx <= 1 && !near; ++dx) {
        const int x = static_cast<int>(std::lround(px.x())) + dx, y = static_cast<int>(std::lround(px.y())) + dy;
        near = x >= 0 && y >= 0 && x < 640 && y < 480 && f.silhouette.at(x, y);
      }
    outside += !near;
  }
  CHECK(outside == 0);

  // The performer's pixels differ from the clean background there (it is drawn).
  const auto bg = studio.clean_background(0);
  double diff = 0;
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x)
      if (f.silhouette.at(x, y)) diff += std::abs(f.yuyv[(y * 640 + x) * 2] - bg[(y * 640 + x) * 2]);
  CHECK(diff / foreground > 8);
}

TEST_CASE("cast shadow: on the floor, in the light's shadow of the mesh, darker with chroma kept") {
  const Rig rig = paper_rig({4, 0});  // overhead camera and one side camera
  sim::StudioOptions options;
  options.noise_sigma = 0;
  options.chroma_noise_sigma = 0;
  sim::Studio studio;
  REQUIRE(studio.init(rig, body::default_body_shape(), options).ok());
  const body::Pose pose = test_pose();
  const Eigen::Vector3d to_light = options.light_direction.normalized();
  for (int c = 0; c < 2; ++c) {
    const Frame f = render(studio, c, pose, 0);
    const Camera& cam = rig.cameras[c];
    INFO("camera " << cam.name);
    REQUIRE(f.stats.shadow_pixels > 100);
    const auto bg = studio.clean_background(c);
    int sampled = 0, on_floor = 0, lit_by_mesh = 0, overlap = 0;
    double ratio = 0, chroma_change = 0;
    int k = 0;
    for (int y = 0; y < 480; ++y) {
      for (int x = 0; x < 640; ++x) {
        if (!f.shadow.at(x, y)) continue;
        overlap += f.silhouette.at(x, y) != 0;
        const std::size_t i = (static_cast<std::size_t>(y) * 640 + x) * 2;
        ratio += (f.yuyv[i] - 16.0) / std::max(1.0, bg[i] - 16.0);
        chroma_change += std::abs(f.yuyv[i | 1] - bg[i | 1]);  // U or V of the pair
        if (k++ % 7 != 0) continue;  // brute force on a sample
        ++sampled;
        const Ray ray = cam.ray(Eigen::Vector2d(x, y));
        if (ray.direction.z() >= 0) continue;
        ++on_floor;
        const Eigen::Vector3d p_floor = ray.origin - (ray.origin.z() / ray.direction.z()) * ray.direction;
        lit_by_mesh += ray_hits_mesh(studio, p_floor + 1e-6 * to_light, to_light);
      }
    }
    const int n = f.stats.shadow_pixels;
    CHECK(overlap == 0);
    CHECK(on_floor == sampled);
    CHECK(lit_by_mesh >= sampled * 98 / 100);
    CHECK(ratio / n == Approx(options.ambient).margin(0.03));  // luminance down to the ambient share
    CHECK(chroma_change / n < 4.0);                             // chroma nearly kept
  }
  sim::Studio no_shadow;
  options.shadows = false;
  REQUIRE(no_shadow.init(paper_rig({4}), body::default_body_shape(), options).ok());
  CHECK(render(no_shadow, 0, pose, 0).stats.shadow_pixels == 0);
}

TEST_CASE("empty frames: noise of the asked sigma around the clean background and a slow drift") {
  sim::StudioOptions options;
  options.noise_sigma = 2.5;
  options.chroma_noise_sigma = 1.5;
  sim::Studio studio;
  REQUIRE(studio.init(paper_rig({0}), body::default_body_shape(), options).ok());
  const auto bg = studio.clean_background(0);
  std::vector<std::uint8_t> frame(studio.frame_bytes(0));
  double sum_y = 0, sq_y = 0, sum_c = 0, sq_c = 0;
  long ny = 0, nc = 0;
  for (int f = 0; f < 20; ++f) {
    studio.render_empty(0, f, frame.data());
    for (std::size_t i = 0; i < frame.size(); ++i) {
      if (bg[i] < 30 || bg[i] > 225) continue;  // away from clamping
      const double d = frame[i] - bg[i];
      if (i % 2 == 0) { sum_y += d; sq_y += d * d; ++ny; }
      else { sum_c += d; sq_c += d * d; ++nc; }
    }
  }
  const double mean_y = sum_y / ny, sigma_y = std::sqrt(sq_y / ny - mean_y * mean_y);
  const double mean_c = sum_c / nc, sigma_c = std::sqrt(sq_c / nc - mean_c * mean_c);
  CHECK(std::abs(mean_y) < 0.05);
  CHECK(std::abs(mean_c) < 0.05);
  CHECK(sigma_y == Approx(2.5).epsilon(0.05));  // quantized to whole 8-bit steps
  CHECK(sigma_c == Approx(1.5).epsilon(0.08));

  options.illumination_drift = true;
  options.noise_sigma = 0;
  options.chroma_noise_sigma = 0;
  sim::Studio drifting;
  REQUIRE(drifting.init(paper_rig({0}), body::default_body_shape(), options).ok());
  auto mean_luma = [&](int frame_index) {
    drifting.render_empty(0, frame_index, frame.data());
    double s = 0;
    for (std::size_t i = 0; i < frame.size(); i += 2) s += frame[i];
    return s / (frame.size() / 2);
  };
  double lo = 1e9, hi = 0, max_step = 0, prev = mean_luma(0);
  for (int f = 0; f <= 500; f += 5) {  // 20 s, one drift period
    const double m = mean_luma(f);
    lo = std::min(lo, m);
    hi = std::max(hi, m);
    max_step = std::max(max_step, std::abs(m - prev));
    prev = m;
  }
  CHECK((hi - lo) / lo > 0.04);        // about +-4 % of the gain over a period
  CHECK(max_step / lo < 0.02);         // but slow: under 2 % per 0.2 s
}

TEST_CASE("render and render_empty allocate nothing per frame") {
  sim::Studio studio;
  REQUIRE(studio.init(paper_rig({0}), body::default_body_shape()).ok());
  std::vector<std::uint8_t> frame(studio.frame_bytes(0));
  Image<std::uint8_t> sil(640, 480), shadow(640, 480);
  body::Pose pose = test_pose();
  (void)studio.render(0, pose, 0, frame.data(), sil.view(), shadow.view());
  REQUIRE(alloc::hooks_installed());
  alloc::Scope scope;
  for (int f = 1; f <= 20; ++f) {
    pose[body::kRootX] += 0.02;  // a new pose every frame
    (void)studio.render(0, pose, f, frame.data(), sil.view(), shadow.view());
    studio.render_empty(0, f, frame.data());
  }
  CHECK(scope.count() == 0);
}
