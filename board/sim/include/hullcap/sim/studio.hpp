#pragma once
// The virtual studio: renders, for every camera of a rig, the YUYV frame a
// real camera would deliver while the body model performs a pose, with exact
// ground truth (silhouette and cast-shadow masks per camera, posed mesh).
//
// Use:
//   hullcap::sim::Studio studio;
//   if (auto st = studio.init(rig, body::default_body_shape(), {}); !st) fail(st.error());
//   std::vector<uint8_t> yuyv(studio.frame_bytes(cam));     // w * h * 2
//   hullcap::Image<uint8_t> sil(w, h), shadow(w, h);
//   studio.render_empty(cam, i, yuyv.data());               // background learning
//   studio.render(cam, pose, i, yuyv.data(), sil.view(), shadow.view());
//
// Contract:
// - init() sizes every buffer (per-camera background, per-pixel rays, noise
//   table, raster scratch); render()/render_empty() allocate nothing.
// - Deterministic: the output depends only on (seed, camera, frame_index,
//   pose), not on the call order or on other cameras.
// - Masks: 255 where the performer's mesh covers the pixel centre (the ray of
//   the pixel through the rig's distorted camera model hits the mesh);
//   shadow mask: 255 where a visible floor pixel is in the key light's cast
//   shadow and not covered by the performer. Pass an empty MaskView to skip.
// - YUYV: BT.601 limited range (Y 16..235, U/V 16..240), the V4L2 default
//   for webcams; yuyv_to_rgb() below converts for PNGs.
// - Not thread-safe per Studio object (shared raster scratch); use one Studio
//   per thread.
// - World: z up, floor at z = 0, metres (camera.hpp). The room is a box
//   around the rig with textured floor and walls (docs/studio.md).

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <memory>
#include <span>

#include "hullcap/core/body_model.hpp"
#include "hullcap/core/image.hpp"
#include "hullcap/core/result.hpp"
#include "hullcap/core/rig.hpp"

namespace hullcap::sim {

struct StudioOptions {
  std::uint64_t seed = 1;
  bool shadows = true;               // cast shadow of the performer on the floor
  double noise_sigma = 2.0;          // sensor noise, std dev of Y in 8-bit units
  double chroma_noise_sigma = 1.5;   // std dev of U and V
  bool illumination_drift = false;   // slow global gain change over frames
  double drift_amplitude = 0.04;     // relative gain amplitude (0.04 = +-4 %)
  double drift_period_s = 20.0;      // period of the drift
  // Direction towards the key light (world, need not be unit; z > 0).
  Eigen::Vector3d light_direction = Eigen::Vector3d(0.45, 0.30, 1.0);
  double ambient = 0.65;             // ambient share of the floor's light: a shadow keeps this (Y x 0.65)
  double frame_rate_hz = 25.0;       // for the drift's time axis
  // The room: walls at x, y = +-room_half_size, ceiling at room_height
  // (metres); both grow to keep every camera 0.5 m inside.
  double room_half_size = 6.5;
  double room_height = 3.6;
};

// What one render() call saw (ground truth beside the masks).
struct RenderStats {
  int silhouette_pixels = 0;
  int shadow_pixels = 0;
  int triangles_drawn = 0;
};

class Studio {
 public:
  Studio();
  ~Studio();
  Studio(const Studio&) = delete;
  Studio& operator=(const Studio&) = delete;

  // Builds the room, the performer's mesh (body::build_mesh) and all
  // per-camera tables. Errors: no cameras, odd or zero image width, a light
  // that does not point upwards, a shape that builds no mesh.
  Status init(const Rig& rig, const body::BodyShape& shape, const StudioOptions& options = {});

  int camera_count() const;
  int width(int camera) const;
  int height(int camera) const;
  std::size_t frame_bytes(int camera) const { return static_cast<std::size_t>(width(camera)) * height(camera) * 2; }
  const Rig& rig() const;
  const StudioOptions& options() const;
  const body::BodyShape& shape() const;
  const body::BodyMesh& mesh() const;

  // The empty scene (with noise and drift): background learning.
  void render_empty(int camera, int frame_index, std::uint8_t* yuyv_out);
  // The scene with the performer in `pose`. Masks may be empty views.
  RenderStats render(int camera, const body::Pose& pose, int frame_index, std::uint8_t* yuyv_out,
                     MaskView silhouette_out, MaskView shadow_out);

  // Ground truth of the last pose given to render() or set_pose(): world
  // positions of the mesh vertices (mesh().vertex_count of them) and the
  // skeleton. set_pose() is what render() calls; it is cached per pose.
  void set_pose(const body::Pose& pose);
  std::span<const Eigen::Vector3d> posed_vertices() const;
  const body::Skeleton& skeleton() const;

  // The noise-free background as the camera would see it (YUYV), for docs
  // and tests.
  std::span<const std::uint8_t> clean_background(int camera) const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

// BT.601 limited range conversions (what V4L2 webcams deliver).
void rgb_to_yuv(double r, double g, double b, double& y, double& u, double& v);  // rgb in 0..255
// YUYV (w*h*2 bytes) -> interleaved RGB (w*h*3 bytes), rows without padding.
void yuyv_to_rgb(const std::uint8_t* yuyv, int width, int height, std::uint8_t* rgb_out);

}  // namespace hullcap::sim
