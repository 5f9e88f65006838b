// The virtual studio's renderer. Design (docs/studio.md):
// - At init, per camera and per pixel: the ray through the pixel centre with
//   the rig's lens distortion, the room surface it meets, the noise-free
//   background (2 x 2 supersampled) as YUYV, and whether it sees the floor.
// - Per frame only the performer and its shadow are rasterized. Triangles are
//   rasterized in the ideal (undistorted pinhole) image plane, where a
//   triangle stays a triangle, but they are sampled at the exact undistorted
//   positions of the real pixel centres (a grid of 1-ideal-pixel cells holds
//   the pixels falling in it). A pixel is foreground exactly when its
//   distorted viewing ray hits the mesh.
// - The cast shadow is the mesh projected along the key light onto the floor
//   (z = 0), rasterized the same way into floor pixels: luminance down to the
//   ambient share, chroma nearly kept.
// - Noise is counter-based (a hash of seed, camera, frame, pixel pair), so any
//   frame can be rendered alone and equal every time.

#include "hullcap/sim/studio.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "scene.hpp"

namespace hullcap::sim {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr float kNear = 0.05f;  // metres in front of a camera

std::uint64_t mix64(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

// Standard normal quantile by Newton steps on the CDF (init only).
double normal_quantile(double p, double start) {
  double x = start;
  for (int i = 0; i < 50; ++i) {
    const double cdf = 0.5 * std::erfc(-x / std::sqrt(2.0));
    const double pdf = std::exp(-0.5 * x * x) / std::sqrt(2.0 * kPi);
    const double step = (cdf - p) / std::max(pdf, 1e-300);
    x -= step;
    if (std::abs(step) < 1e-10) break;
  }
  return x;
}

// 16-bit uniform -> quantized Gaussian noise of the given sigma.
void build_noise_table(double sigma, std::vector<std::int8_t>& table) {
  table.assign(65536, 0);
  double x = -4.5;
  for (int k = 0; k < 65536; ++k) {
    x = normal_quantile((k + 0.5) / 65536.0, x);
    table[k] = static_cast<std::int8_t>(std::clamp(std::lround(sigma * x), -127l, 127l));
  }
}

std::uint8_t clamp_byte(int v) { return static_cast<std::uint8_t>(v < 0 ? 0 : (v > 255 ? 255 : v)); }

// Clothing (albedo RGB) per segment. The sleeves are close to one wall's
// sage plaster (the wall at y = -half_size), so
// that silhouettes are not trivial against it;
// the denim trousers differ from the beige floor in chroma (a colour that is
// only a darker floor would be, to any per-pixel rule, a shadow).
constexpr std::array<std::array<double, 3>, body::kSegments> kClothing = {{
    {66, 76, 104},    // pelvis: denim trousers
    {150, 72, 62},    // trunk: muted red shirt
    {205, 165, 135},  // head: skin
    {164, 180, 158},  // upper arm l: sage sleeve (close to one wall)
    {200, 160, 130},  // forearm l: skin
    {205, 165, 135},  // hand l
    {164, 180, 158},  // upper arm r
    {200, 160, 130},  // forearm r
    {205, 165, 135},  // hand r
    {66, 76, 104},    // thigh l
    {66, 76, 104},    // shin l
    {56, 48, 42},     // foot l: shoes
    {66, 76, 104},    // thigh r
    {66, 76, 104},    // shin r
    {56, 48, 42},     // foot r
}};
constexpr float kPersonAmbient = 0.50f;
constexpr float kPersonKey = 0.60f;

struct CameraTables {
  int width = 0, height = 0;
  Eigen::Matrix3f camera_R_world;
  Eigen::Vector3f camera_t_world;
  float fx = 0, fy = 0, cx = 0, cy = 0;
  // Raster grid over ideal pixel coordinates (fx * x_u + cx, fy * y_u + cy).
  float grid_u0 = 0, grid_v0 = 0;
  int grid_w = 0, grid_h = 0;
  std::vector<std::int32_t> cell_start;  // grid_w * grid_h + 1
  std::vector<float> entry_u, entry_v;   // sorted by cell
  std::vector<std::int32_t> entry_pixel;
  std::vector<std::uint8_t> floor_pixel;  // 1 where the pixel sees the floor
  std::vector<std::uint8_t> background;   // noise-free YUYV
};

struct Bounds {
  int x0, y0, x1, y1;
  void reset() { x0 = y0 = 1 << 30; x1 = y1 = -1; }
  void add(int x, int y) {
    x0 = std::min(x0, x); x1 = std::max(x1, x);
    y0 = std::min(y0, y); y1 = std::max(y1, y);
  }
  void add(const Bounds& b) {
    if (b.x1 < 0) return;
    add(b.x0, b.y0);
    add(b.x1, b.y1);
  }
  bool empty() const { return x1 < 0; }
};

}  // namespace

struct Studio::Impl {
  Rig rig;
  StudioOptions options;
  body::BodyShape shape;
  body::BodyMesh mesh;
  Room room;
  std::vector<CameraTables> cameras;
  std::vector<std::int8_t> noise_y, noise_c;
  std::uint64_t key = 0;
  double drift_phase = 0;
  float shadow_luma = 0.7f, shadow_chroma = 0.9f;
  std::array<std::array<float, 3>, body::kSegments> segment_yuv{};  // Y-16, U-128, V-128 at full light

  // Pose state (cached per pose).
  bool have_pose = false;
  body::Pose pose = body::Pose::Zero();
  body::Skeleton skeleton;
  std::vector<Eigen::Vector3d> vertices, normals, shadow_vertices;
  std::vector<float> intensity;

  // Raster scratch (the largest camera), kept clean between frames.
  std::vector<float> inv_depth;  // 0 = no performer
  std::vector<std::uint8_t> person_y, person_u, person_v, shadow_flag;
  std::vector<Eigen::Vector3f> screen, shadow_screen;  // (u, v, 1/z); z <= 0: behind
  Bounds person_bounds, shadow_bounds;

  Status build_camera(int index, CameraTables& ct);
  void compose(int camera, int frame_index, std::uint8_t* out, bool with_person);
};

Studio::Studio() : impl_(std::make_unique<Impl>()) {}
Studio::~Studio() = default;

int Studio::camera_count() const { return static_cast<int>(impl_->cameras.size()); }
int Studio::width(int camera) const { return impl_->cameras[camera].width; }
int Studio::height(int camera) const { return impl_->cameras[camera].height; }
const Rig& Studio::rig() const { return impl_->rig; }
const StudioOptions& Studio::options() const { return impl_->options; }
const body::BodyShape& Studio::shape() const { return impl_->shape; }
const body::BodyMesh& Studio::mesh() const { return impl_->mesh; }
std::span<const Eigen::Vector3d> Studio::posed_vertices() const {
  return {impl_->vertices.data(), static_cast<std::size_t>(impl_->have_pose ? impl_->mesh.vertex_count : 0)};
}
const body::Skeleton& Studio::skeleton() const { return impl_->skeleton; }
std::span<const std::uint8_t> Studio::clean_background(int camera) const { return impl_->cameras[camera].background; }

void rgb_to_yuv(double r, double g, double b, double& y, double& u, double& v) {
  y = 16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0;
  u = 128.0 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0;
  v = 128.0 + (112.0 * r - 93.786 * g - 18.214 * b) / 255.0;
}

void yuyv_to_rgb(const std::uint8_t* yuyv, int width, int height, std::uint8_t* rgb) {
  for (int y = 0; y < height; ++y) {
    const std::uint8_t* in = yuyv + static_cast<std::ptrdiff_t>(y) * width * 2;
    std::uint8_t* out = rgb + static_cast<std::ptrdiff_t>(y) * width * 3;
    for (int x = 0; x < width; x += 2, in += 4, out += 6) {
      const double u = in[1] - 128.0, v = in[3] - 128.0;
      for (int k = 0; k < 2; ++k) {
        const double l = 1.164383 * (in[2 * k] - 16.0);
        out[3 * k + 0] = clamp_byte(static_cast<int>(std::lround(l + 1.596027 * v)));
        out[3 * k + 1] = clamp_byte(static_cast<int>(std::lround(l - 0.391762 * u - 0.812968 * v)));
        out[3 * k + 2] = clamp_byte(static_cast<int>(std::lround(l + 2.017232 * u)));
      }
    }
  }
}

Status Studio::Impl::build_camera(int index, CameraTables& ct) {
  const Camera& cam = rig.cameras[index];
  const Intrinsics& in = cam.intrinsics;
  ct.width = in.width;
  ct.height = in.height;
  const Eigen::Isometry3d camera_T_world = cam.world_T_camera.inverse();
  ct.camera_R_world = camera_T_world.linear().cast<float>();
  ct.camera_t_world = camera_T_world.translation().cast<float>();
  ct.fx = static_cast<float>(in.fx);
  ct.fy = static_cast<float>(in.fy);
  ct.cx = static_cast<float>(in.cx);
  ct.cy = static_cast<float>(in.cy);

  const int w = in.width, h = in.height;
  const std::size_t n = static_cast<std::size_t>(w) * h;
  std::vector<float> pu(n), pv(n);
  ct.floor_pixel.assign(n, 0);
  ct.background.assign(n * 2, 0);
  std::vector<double> luma(n), cb(n), cr(n);
  const Eigen::Vector3d origin = cam.center_world();
  const Eigen::Matrix3d world_R_camera = cam.world_T_camera.linear();
  // Pixel centres through the lens model once; the 2 x 2 supersamples of
  // the background use the local derivative of that map (central
  // differences), far below 0.01 px off and 5 times cheaper than unproject().
  std::vector<Eigen::Vector2d> xy(n);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * w + x;
      const Eigen::Vector3d xy1 = cam.unproject(Eigen::Vector2d(x, y));
      xy[i] = xy1.head<2>();
      pu[i] = static_cast<float>(in.fx * xy1.x() + in.cx);
      pv[i] = static_cast<float>(in.fy * xy1.y() + in.cy);
    }
  }
  constexpr int kSuper = 2;
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * w + x;
      const int xl = std::max(0, x - 1), xr = std::min(w - 1, x + 1);
      const int yu = std::max(0, y - 1), yd = std::min(h - 1, y + 1);
      const Eigen::Vector2d dx = (xy[static_cast<std::size_t>(y) * w + xr] - xy[static_cast<std::size_t>(y) * w + xl]) / (xr - xl);
      const Eigen::Vector2d dy = (xy[static_cast<std::size_t>(yd) * w + x] - xy[static_cast<std::size_t>(yu) * w + x]) / (yd - yu);
      const RoomHit centre = room.intersect(origin, (world_R_camera * xy[i].homogeneous()).normalized());
      ct.floor_pixel[i] = centre.surface == Surface::kFloor;
      Eigen::Vector3d rgb = Eigen::Vector3d::Zero();
      for (int sy = 0; sy < kSuper; ++sy) {
        for (int sx = 0; sx < kSuper; ++sx) {
          const double ox = (sx + 0.5) / kSuper - 0.5, oy = (sy + 0.5) / kSuper - 0.5;
          const Eigen::Vector2d sample = xy[i] + ox * dx + oy * dy;
          const Eigen::Vector3d d = (world_R_camera * sample.homogeneous()).normalized();
          rgb += room.shade(room.intersect(origin, d));
        }
      }
      rgb /= kSuper * kSuper;
      rgb_to_yuv(std::clamp(rgb.x(), 0.0, 255.0), std::clamp(rgb.y(), 0.0, 255.0), std::clamp(rgb.z(), 0.0, 255.0),
                 luma[i], cb[i], cr[i]);
    }
  }
  for (std::size_t i = 0; i < n; i += 2) {
    std::uint8_t* q = &ct.background[i * 2];
    q[0] = clamp_byte(static_cast<int>(std::lround(luma[i])));
    q[1] = clamp_byte(static_cast<int>(std::lround(0.5 * (cb[i] + cb[i + 1]))));
    q[2] = clamp_byte(static_cast<int>(std::lround(luma[i + 1])));
    q[3] = clamp_byte(static_cast<int>(std::lround(0.5 * (cr[i] + cr[i + 1]))));
  }

  // The raster grid: pixels bucketed by their ideal position.
  const float umin = *std::min_element(pu.begin(), pu.end()), umax = *std::max_element(pu.begin(), pu.end());
  const float vmin = *std::min_element(pv.begin(), pv.end()), vmax = *std::max_element(pv.begin(), pv.end());
  ct.grid_u0 = std::floor(umin);
  ct.grid_v0 = std::floor(vmin);
  ct.grid_w = static_cast<int>(std::floor(umax) - ct.grid_u0) + 1;
  ct.grid_h = static_cast<int>(std::floor(vmax) - ct.grid_v0) + 1;
  if (ct.grid_w > 16 * w || ct.grid_h > 16 * h)
    return make_error("rig", "camera " + cam.name, "lens distortion folds the image (field of view too wide)");
  const std::size_t cells = static_cast<std::size_t>(ct.grid_w) * ct.grid_h;
  ct.cell_start.assign(cells + 1, 0);
  std::vector<std::int32_t> cell_of(n);
  for (std::size_t i = 0; i < n; ++i) {
    const int c = static_cast<int>(pu[i] - ct.grid_u0), r = static_cast<int>(pv[i] - ct.grid_v0);
    cell_of[i] = r * ct.grid_w + c;
    ++ct.cell_start[cell_of[i] + 1];
  }
  for (std::size_t c = 0; c < cells; ++c) ct.cell_start[c + 1] += ct.cell_start[c];
  std::vector<std::int32_t> fill(ct.cell_start.begin(), ct.cell_start.end() - 1);
  ct.entry_u.resize(n);
  ct.entry_v.resize(n);
  ct.entry_pixel.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    const std::int32_t k = fill[cell_of[i]]++;
    ct.entry_u[k] = pu[i];
    ct.entry_v[k] = pv[i];
    ct.entry_pixel[k] = static_cast<std::int32_t>(i);
  }
  return {};
}

Status Studio::init(const Rig& rig, const body::BodyShape& shape, const StudioOptions& options) {
  auto fresh = std::make_unique<Impl>();
  Impl& s = *fresh;
  s.rig = rig;
  s.options = options;
  s.shape = shape;
  if (rig.cameras.empty()) return make_error("studio", "rig " + rig.name, "the rig has no cameras");
  if (options.light_direction.z() <= 0.05 * options.light_direction.norm())
    return make_error("studio", "options.light_direction", "the key light must shine from above (z > 0)");
  if (!(options.ambient > 0 && options.ambient <= 1))
    return make_error("studio", "options.ambient", "must be in (0, 1]");
  if (!(options.noise_sigma >= 0 && options.noise_sigma < 40 && options.chroma_noise_sigma >= 0 &&
        options.chroma_noise_sigma < 40))
    return make_error("studio", "options.noise_sigma", "must be in [0, 40)");
  s.room.half_size = options.room_half_size;
  s.room.height = options.room_height;
  s.room.to_light = options.light_direction.normalized();
  s.room.ambient = options.ambient;
  std::size_t max_pixels = 0;
  for (const Camera& cam : rig.cameras) {
    const Intrinsics& in = cam.intrinsics;
    if (in.width <= 0 || in.height <= 0 || in.width % 2 != 0 || in.width > 8192 || in.height > 8192)
      return make_error("rig", "camera " + cam.name,
                        "image size " + std::to_string(in.width) + "x" + std::to_string(in.height) +
                            " is not a YUYV size (even width, 2..8192)");
    if (!(in.fx > 0 && in.fy > 0)) return make_error("rig", "camera " + cam.name, "focal length must be positive");
    // The room grows to hold every camera (0.5 m clear of walls and ceiling).
    const Eigen::Vector3d c = cam.center_world();
    if (!(c.z() > 0.05 && c.allFinite()))
      return make_error("studio", "camera " + cam.name, "must be above the floor (z > 0)");
    s.room.half_size = std::max({s.room.half_size, std::abs(c.x()) + 0.5, std::abs(c.y()) + 0.5});
    s.room.height = std::max(s.room.height, c.z() + 0.5);
    max_pixels = std::max(max_pixels, static_cast<std::size_t>(in.width) * in.height);
  }
  body::build_mesh(shape, s.mesh);
  if (s.mesh.vertex_count <= 0 || s.mesh.triangle_count <= 0 || s.mesh.vertex_count > body::kMaxMeshVertices)
    return make_error("studio", "body shape", "the shape builds no mesh");

  s.cameras.resize(rig.cameras.size());
  for (std::size_t i = 0; i < rig.cameras.size(); ++i)
    if (auto st = s.build_camera(static_cast<int>(i), s.cameras[i]); !st) return st;

  build_noise_table(options.noise_sigma, s.noise_y);
  build_noise_table(options.chroma_noise_sigma, s.noise_c);
  s.key = mix64(options.seed ^ 0x53545544494full);
  s.drift_phase = 2 * kPi * ((mix64(s.key + 7) >> 11) * (1.0 / 9007199254740992.0));
  s.shadow_luma = static_cast<float>(options.ambient);
  s.shadow_chroma = static_cast<float>(1.0 - 0.3 * (1.0 - options.ambient));
  for (int seg = 0; seg < body::kSegments; ++seg) {
    double y, u, v;
    rgb_to_yuv(kClothing[seg][0], kClothing[seg][1], kClothing[seg][2], y, u, v);
    s.segment_yuv[seg] = {static_cast<float>(y - 16), static_cast<float>(u - 128), static_cast<float>(v - 128)};
  }

  const std::size_t nv = body::kMaxMeshVertices;
  s.vertices.assign(nv, Eigen::Vector3d::Zero());
  s.normals.assign(nv, Eigen::Vector3d::Zero());
  s.shadow_vertices.assign(nv, Eigen::Vector3d::Zero());
  s.intensity.assign(nv, 0.f);
  s.screen.assign(nv, Eigen::Vector3f::Zero());
  s.shadow_screen.assign(nv, Eigen::Vector3f::Zero());
  s.inv_depth.assign(max_pixels, 0.f);
  s.person_y.assign(max_pixels, 0);
  s.person_u.assign(max_pixels, 0);
  s.person_v.assign(max_pixels, 0);
  s.shadow_flag.assign(max_pixels, 0);
  impl_ = std::move(fresh);
  return {};
}

void Studio::set_pose(const body::Pose& pose) {
  Impl& s = *impl_;
  if (s.have_pose && s.pose == pose) return;
  s.pose = pose;
  s.have_pose = true;
  body::forward_kinematics(s.shape, pose, s.skeleton);
  const int nv = s.mesh.vertex_count;
  body::pose_mesh(s.mesh, s.skeleton, std::span<Eigen::Vector3d>(s.vertices.data(), nv));
  for (int v = 0; v < nv; ++v) s.normals[v].setZero();
  for (int t = 0; t < s.mesh.triangle_count; ++t) {
    const auto& tri = s.mesh.triangles[t];
    const Eigen::Vector3d n = (s.vertices[tri[1]] - s.vertices[tri[0]]).cross(s.vertices[tri[2]] - s.vertices[tri[0]]);
    for (int k = 0; k < 3; ++k) s.normals[tri[k]] += n;
  }
  const Eigen::Vector3d& l = s.room.to_light;
  for (int v = 0; v < nv; ++v) {
    const double len = s.normals[v].norm();
    const double lambert = len > 0 ? std::max(0.0, s.normals[v].dot(l) / len) : 0.0;
    s.intensity[v] = kPersonAmbient + kPersonKey * static_cast<float>(lambert);
    // Along the light onto the floor; points below the floor touch it.
    const Eigen::Vector3d& p = s.vertices[v];
    s.shadow_vertices[v] = p - (std::max(0.0, p.z()) / l.z()) * l;
    s.shadow_vertices[v].z() = 0;
  }
}

namespace {

// Visits the pixels whose exact (undistorted) centre lies in the triangle
// a, b, c (ideal pixel coordinates; z holds 1/depth) with barycentrics.
template <class Fn>
inline void raster_triangle(const CameraTables& ct, const Eigen::Vector3f& a, const Eigen::Vector3f& b,
                            const Eigen::Vector3f& c, Fn&& fn) {
  const float area = (b.x() - a.x()) * (c.y() - a.y()) - (b.y() - a.y()) * (c.x() - a.x());
  if (std::abs(area) < 1e-12f) return;
  const float inv_area = 1.0f / area;
  const float umin = std::min({a.x(), b.x(), c.x()}) - ct.grid_u0;
  const float umax = std::max({a.x(), b.x(), c.x()}) - ct.grid_u0;
  const float vmin = std::min({a.y(), b.y(), c.y()}) - ct.grid_v0;
  const float vmax = std::max({a.y(), b.y(), c.y()}) - ct.grid_v0;
  if (umax < 0 || vmax < 0 || umin >= ct.grid_w || vmin >= ct.grid_h) return;
  const int c0 = std::max(0, static_cast<int>(umin)), c1 = std::min(ct.grid_w - 1, static_cast<int>(umax));
  const int r0 = std::max(0, static_cast<int>(vmin)), r1 = std::min(ct.grid_h - 1, static_cast<int>(vmax));
  for (int r = r0; r <= r1; ++r) {
    const std::int32_t kbeg = ct.cell_start[r * ct.grid_w + c0], kend = ct.cell_start[r * ct.grid_w + c1 + 1];
    for (std::int32_t k = kbeg; k < kend; ++k) {
      const float u = ct.entry_u[k], v = ct.entry_v[k];
      const float w0 = ((b.x() - u) * (c.y() - v) - (b.y() - v) * (c.x() - u)) * inv_area;
      const float w1 = ((c.x() - u) * (a.y() - v) - (c.y() - v) * (a.x() - u)) * inv_area;
      const float w2 = 1.0f - w0 - w1;
      if (w0 < 0 || w1 < 0 || w2 < 0) continue;
      fn(ct.entry_pixel[k], w0, w1, w2);
    }
  }
}

inline Eigen::Vector3f to_screen(const CameraTables& ct, const Eigen::Vector3d& p_world) {
  const Eigen::Vector3f p = ct.camera_R_world * p_world.cast<float>() + ct.camera_t_world;
  if (p.z() < kNear) return Eigen::Vector3f(0, 0, -1);
  const float iz = 1.0f / p.z();
  return Eigen::Vector3f(ct.fx * p.x() * iz + ct.cx, ct.fy * p.y() * iz + ct.cy, iz);
}

}  // namespace

void Studio::Impl::compose(int camera, int frame_index, std::uint8_t* out, bool with_person) {
  const CameraTables& ct = cameras[camera];
  const int w = ct.width, h = ct.height;
  const std::uint64_t frame_key =
      mix64(key ^ (static_cast<std::uint64_t>(camera) << 40) ^ static_cast<std::uint64_t>(static_cast<std::uint32_t>(frame_index)));
  int gain_q10 = 1024;
  if (options.illumination_drift) {
    const double t = frame_index / options.frame_rate_hz;
    const double g = 1.0 + options.drift_amplitude * std::sin(2 * kPi * t / options.drift_period_s + drift_phase);
    gain_q10 = static_cast<int>(std::lround(g * 1024));
  }
  const std::int8_t* ny = noise_y.data();
  const std::int8_t* nc = noise_c.data();
  const std::uint8_t* bg = ct.background.data();
  auto emit = [&](std::size_t pair, int y0, int u, int y1, int v) {
    const std::uint64_t r = mix64(frame_key + pair * 0x9e3779b97f4a7c15ull);
    std::uint8_t* q = out + pair * 4;
    q[0] = clamp_byte(16 + (((y0 - 16) * gain_q10) >> 10) + ny[r & 0xffff]);
    q[1] = clamp_byte(128 + (((u - 128) * gain_q10) >> 10) + nc[(r >> 16) & 0xffff]);
    q[2] = clamp_byte(16 + (((y1 - 16) * gain_q10) >> 10) + ny[(r >> 32) & 0xffff]);
    q[3] = clamp_byte(128 + (((v - 128) * gain_q10) >> 10) + nc[r >> 48]);
  };
  const std::size_t pairs = static_cast<std::size_t>(w) * h / 2;
  for (std::size_t p = 0; p < pairs; ++p) emit(p, bg[4 * p], bg[4 * p + 1], bg[4 * p + 2], bg[4 * p + 3]);
  if (!with_person) return;
  Bounds region = person_bounds;
  region.add(shadow_bounds);
  if (region.empty()) return;
  const int sl = static_cast<int>(std::lround(shadow_luma * 1024));
  const int sc = static_cast<int>(std::lround(shadow_chroma * 1024));
  for (int y = region.y0; y <= region.y1; ++y) {
    for (int x = region.x0 & ~1; x <= region.x1; x += 2) {
      const std::size_t i = static_cast<std::size_t>(y) * w + x;
      const bool p0 = inv_depth[i] > 0, p1 = inv_depth[i + 1] > 0;
      const bool s0 = shadow_flag[i] != 0, s1 = shadow_flag[i + 1] != 0;
      if (!(p0 || p1 || s0 || s1)) continue;
      const std::uint8_t* b = bg + 2 * i;
      int ys[2], us[2], vs[2];
      const bool person[2] = {p0, p1}, shadow[2] = {s0, s1};
      for (int k = 0; k < 2; ++k) {
        if (person[k]) {
          ys[k] = person_y[i + k];
          us[k] = person_u[i + k];
          vs[k] = person_v[i + k];
        } else if (shadow[k]) {
          ys[k] = 16 + (((b[2 * k] - 16) * sl) >> 10);
          us[k] = 128 + (((b[1] - 128) * sc) >> 10);
          vs[k] = 128 + (((b[3] - 128) * sc) >> 10);
        } else {
          ys[k] = b[2 * k];
          us[k] = b[1];
          vs[k] = b[3];
        }
      }
      emit(i / 2, ys[0], (us[0] + us[1] + 1) >> 1, ys[1], (vs[0] + vs[1] + 1) >> 1);
    }
  }
}

void Studio::render_empty(int camera, int frame_index, std::uint8_t* yuyv_out) {
  impl_->compose(camera, frame_index, yuyv_out, false);
}

RenderStats Studio::render(int camera, const body::Pose& pose, int frame_index, std::uint8_t* yuyv_out,
                           MaskView silhouette_out, MaskView shadow_out) {
  set_pose(pose);
  Impl& s = *impl_;
  const CameraTables& ct = s.cameras[camera];
  const int w = ct.width, h = ct.height;
  RenderStats stats;
  const int nv = s.mesh.vertex_count;
  for (int v = 0; v < nv; ++v) s.screen[v] = to_screen(ct, s.vertices[v]);
  s.person_bounds.reset();
  s.shadow_bounds.reset();
  for (int t = 0; t < s.mesh.triangle_count; ++t) {
    const auto& tri = s.mesh.triangles[t];
    const Eigen::Vector3f &a = s.screen[tri[0]], &b = s.screen[tri[1]], &c = s.screen[tri[2]];
    if (a.z() <= 0 || b.z() <= 0 || c.z() <= 0) continue;
    ++stats.triangles_drawn;
    const auto& col = s.segment_yuv[s.mesh.triangle_segment[t]];
    const float ia = s.intensity[tri[0]], ib = s.intensity[tri[1]], ic = s.intensity[tri[2]];
    raster_triangle(ct, a, b, c, [&](std::int32_t p, float w0, float w1, float w2) {
      const float iz = w0 * a.z() + w1 * b.z() + w2 * c.z();
      if (iz <= s.inv_depth[p]) return;
      if (s.inv_depth[p] == 0) s.person_bounds.add(p % w, p / w);
      s.inv_depth[p] = iz;
      const float light = w0 * ia + w1 * ib + w2 * ic;
      s.person_y[p] = clamp_byte(static_cast<int>(16.5f + light * col[0]));
      s.person_u[p] = clamp_byte(static_cast<int>(128.5f + light * col[1]));
      s.person_v[p] = clamp_byte(static_cast<int>(128.5f + light * col[2]));
    });
  }
  if (s.options.shadows) {
    for (int v = 0; v < nv; ++v) s.shadow_screen[v] = to_screen(ct, s.shadow_vertices[v]);
    const std::uint8_t* floor = ct.floor_pixel.data();
    for (int t = 0; t < s.mesh.triangle_count; ++t) {
      const auto& tri = s.mesh.triangles[t];
      const Eigen::Vector3f &a = s.shadow_screen[tri[0]], &b = s.shadow_screen[tri[1]], &c = s.shadow_screen[tri[2]];
      if (a.z() <= 0 || b.z() <= 0 || c.z() <= 0) continue;
      raster_triangle(ct, a, b, c, [&](std::int32_t p, float, float, float) {
        if (!floor[p] || s.shadow_flag[p]) return;
        s.shadow_flag[p] = 1;
        s.shadow_bounds.add(p % w, p / w);
      });
    }
  }
  s.compose(camera, frame_index, yuyv_out, true);

  // Masks, then leave the scratch clean for the next frame.
  if (!silhouette_out.empty())
    for (int y = 0; y < h; ++y) std::memset(silhouette_out.row(y), 0, static_cast<std::size_t>(w));
  if (!shadow_out.empty())
    for (int y = 0; y < h; ++y) std::memset(shadow_out.row(y), 0, static_cast<std::size_t>(w));
  Bounds region = s.person_bounds;
  region.add(s.shadow_bounds);
  if (!region.empty()) {
    for (int y = region.y0; y <= region.y1; ++y) {
      for (int x = region.x0; x <= region.x1; ++x) {
        const std::size_t i = static_cast<std::size_t>(y) * w + x;
        const bool person = s.inv_depth[i] > 0;
        const bool shadow = s.shadow_flag[i] != 0 && !person;
        stats.silhouette_pixels += person;
        stats.shadow_pixels += shadow;
        if (!silhouette_out.empty()) silhouette_out.at(x, y) = person ? kForeground : kBackground;
        if (!shadow_out.empty()) shadow_out.at(x, y) = shadow ? kForeground : kBackground;
        s.inv_depth[i] = 0;
        s.shadow_flag[i] = 0;
      }
    }
  }
  return stats;
}

}  // namespace hullcap::sim
