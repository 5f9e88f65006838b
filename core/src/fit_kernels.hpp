#pragma once
// Private to the fitting code: the vectorised inner loops of the OBE stage
// (core/src/fit_kernels.cpp). Float, structure-of-arrays, every segment
// tested per voxel / ray (no culling, no early exit: 16 lanes of AVX-512 or
// 8 of AVX2 do the 15 segments faster than the scalar culled search), chosen
// at run time like the silhouette classifier (core/src/silhouette.cpp); a
// scalar build of the same code elsewhere (and for tests).
//
//   voxel distance: p = R c + o (the OBE's centred frame), u = p / a,
//     d = (|u| - 1) |u| / |u / a|   (ellipsoid_distance_inv in float);
//     a voxel goes, as in the scalar search it replaces, to the closest
//     segment starting from its previous one, a segment taking it only when
//     its sphere bound |c - centre| - reach does not exceed the best distance
//     so far: far from a flat ellipsoid the first-order d underestimates the
//     distance (by up to 0.4 m), and the bound keeps such a segment away.
//   ray score: e = N (x, y, 1) (the ray's direction in the OBE's normalised
//     frame), m = |u0 x e| / |e| (closest approach of the line to the
//     centre; the cross product keeps float well conditioned where the
//     expanded conic of the scalar code loses 1e-3), score = k (m - 1).
//
// Precision: distances and scores to about 1e-6 m; the costs are summed in
// double; the normal equations' per-segment sums are accumulated in float
// (relative 1e-6) and mapped to the DOFs in double.

#include <cstdint>

namespace hullcap::fit::kernels {

inline constexpr int kPad = 16;        // buffers are padded to a multiple of this
inline constexpr int kSlots = 16;      // segment parameter tables (15 segments + 1 unused)

// Per pose, per segment (world -> the OBE's centred frame).
struct VoxelSegment {
  float r[9];      // segment_R_world, row-major
  float o[3];      // -R t - centre_local
  float inv_a[3];  // 1 / semi-axes
  float min_axis;  // distance at the very centre
  float sqrt_w;    // sqrt of the segment weight
  float centre[3]; // the OBE's centre, world
  float reach;     // |semi-axes| (+ 1 mm): bounds the segment around its centre
};

// Per pose, per camera and segment.
struct RaySegment {
  float n[9];      // N = diag(1/a) segment_R_world world_R_camera, row-major: e = N (x, y, 1)
  float u0[3];     // the camera centre in the OBE's normalised frame
  float scale;     // k_s: metres per unit of normalised miss
};

struct VoxelCost {
  const VoxelSegment* seg = nullptr;  // [kSlots]
  const std::int8_t* list = nullptr;  // segments to test
  int count = 0;
  float inside_weight = 0.5f;
  float inv_sigma = 0.0f;             // 1 / robust scale (0: plain squares)
};

struct RayCost {
  const RaySegment* seg = nullptr;    // [kSlots], this camera's
  const std::int8_t* list = nullptr;
  int count = 0;
  float sqrt_weight = 1.0f;
  float inv_sigma = 0.0f;
};

struct Kernels {
  const char* name;
  // For voxels [0, n): the closest segment of the list (see above), starting
  // from (init_d, init_s) when init_d is not null (partial fits: the best
  // frozen segment), else from `guess` (each voxel's previous segment; may
  // be null, may alias out_s) when listed, else from the first listed.
  // Writes the distance and the segment; returns the sum of the robust
  // residuals squared. x, y, z padded to kPad.
  double (*assign_voxels)(const VoxelCost& p, const float* x, const float* y, const float* z, int n,
                          const std::uint8_t* guess, const float* init_d, const std::uint8_t* init_s, float* out_d,
                          std::uint8_t* out_s);
  // The same for rays (x, y) of one camera: the lowest score k_s (m - 1)
  // (<= 0: the ray hits, no cost); returns the sum of the robust ray
  // residuals squared.
  double (*assign_rays)(const RayCost& p, const float* x, const float* y, int n, const float* init_score,
                        const std::uint8_t* init_s, float* out_score, std::uint8_t* out_s);
  // Voxels [0, n) all assigned to segment `seg`: adds to out[0..21) the
  // lower triangle (column-major) of sum phi phi^T and to out[21..27) sum
  // phi r, phi = -dr/dd [grad; c x grad] (world gradient of the distance).
  void (*accumulate_voxels)(const VoxelSegment& seg, float inside_weight, float inv_sigma, const float* x,
                            const float* y, const float* z, int n, double* out);
};

// The best the CPU runs (AVX-512, AVX2 + FMA, else scalar), chosen once.
const Kernels& best_kernels();
// 0 scalar, 1 AVX2, 2 AVX-512 (null when this build or CPU lacks it): for tests.
const Kernels* kernels_at(int level);

}  // namespace hullcap::fit::kernels
