#pragma once
// Volume intersection (Bottino & Laurentini 2001, section 3.3): the voxel
// visual hull R of the silhouettes, in fixed memory.
//
// Use:
//   hullcap::CarveConfig cfg;                  // volume: the rig's active volume
//   cfg.voxel_size_m = 0.040;
//   hullcap::Carver carver;
//   if (auto st = carver.init(rig, cfg); !st) fail(st.error());  // builds projection tables
//   hullcap::VoxelSet voxels;
//   voxels.init(carver.recommended_capacity());                  // start-up, once
//   std::array<hullcap::ConstMaskView, 5> masks = ...;           // one per rig camera
//   carver.carve(masks, /*enabled=*/0b11111, voxels);            // per frame, no allocation
//   fit(voxels.centers_span(), ...);                             // std::span<const Eigen::Vector3f>
//
// Definitions (paper): a point is internal (in R) when its projection lies
// in the silhouette of every camera; a voxel is a boundary voxel when some but
// not all of its 8 vertices are internal; an internal voxel has all 8
// vertices internal. The carver evaluates only the grid vertices (one table
// look-up per camera, tables computed once in init()).
//
// Algorithms (same boundary set, tests prove it):
//   kBlocks (default, fast): the grid is cut into blocks of block_voxels^3;
//     each frame every camera's silhouette is reduced to 8 x 8-pixel tiles
//     (any / all foreground) with summed-area tables; a block whose vertices'
//     pixels (bounding rectangle from init()) meet no foreground tile in some
//     camera is all outside, one inside full tiles in every camera all inside;
//     only the remaining blocks are evaluated vertex by vertex.
//   kBoundaryTracking (the paper): seeds are found by scanning the vertex
//     rows of the candidate blocks for in/out transitions (one seed per part,
//     so phantom volumes are found too), then from each seed the 6
//     neighbours across boundary faces (faces whose 4 vertices are mixed) are
//     visited recursively (breadth-first, fixed queue).
//   kBruteForce (reference): every vertex, every voxel.
//
// Out-of-image vertices: kOutside (the point is outside R) or kAbstain (that
// camera does not vote; a point must still be seen by >= min_views enabled
// cameras). Any subset of >= 2 cameras can be enabled per frame.
//
// Sub-voxel surface points (CarveConfig::surface_steps > 0, default off):
// a boundary voxel's centre lies anywhere within half a voxel diagonal of the
// hull's surface, and on a limb of a voxel's radius more of the shell lies
// outside than inside (a bias the fit pays for). With surface_steps = N every
// mixed edge of a boundary voxel (one vertex internal, one not) is bisected
// N times against every enabled mask (in the image, between the vertices'
// sub-pixel projections), and the voxel's point is the crossing nearest the
// mean of its edges' crossings: a point of the hull's surface, central in the
// voxel. VoxelSet::points() gives them (centres for internal voxels,
// and everything when off); centers() keeps the grid centres. Fixed memory:
// the points live in the VoxelSet; nothing is allocated per frame.
//
// Parts: output voxels are grouped into connected parts (face neighbours
// sharing an internal vertex); parts are sorted by size, largest first;
// phantom volumes show up as extra parts.

#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "hullcap/core/camera.hpp"
#include "hullcap/core/image.hpp"
#include "hullcap/core/result.hpp"
#include "hullcap/core/rig.hpp"

namespace hullcap {

enum class OutOfImagePolicy : std::uint8_t { kOutside, kAbstain };
enum class CarveAlgorithm : std::uint8_t { kBlocks, kBoundaryTracking, kBruteForce };
enum class VoxelOutput : std::uint8_t {
  kBoundary,             // the paper: boundary voxels only
  kBoundaryAndInternal,  // every voxel with an internal vertex (boundary + internal)
};

// surface_steps of the full mode in the eval and the box (the mesh stage
// with fit::use_surface_points()); the OBE mode keeps the centres
// (docs/fitting.md, "Sub-voxel surface points, sixth session").
inline constexpr int kFullModeSurfaceSteps = 4;

struct CarveConfig {
  Box3 volume;                    // empty (min == max): the rig's active volume
  double voxel_size_m = 0.040;    // 0.025 .. 0.060 typical; 0.005 .. 0.5 accepted
  OutOfImagePolicy out_of_image = OutOfImagePolicy::kOutside;
  int min_views = 2;              // kAbstain: cameras that must see a point
  CarveAlgorithm algorithm = CarveAlgorithm::kBlocks;
  VoxelOutput output = VoxelOutput::kBoundary;
  int block_voxels = 8;           // kBlocks / seeding block edge, voxels
  std::size_t memory_budget_bytes = std::size_t{256} << 20;  // tables + scratch
  std::size_t max_voxels = 262144;  // capacity of parts labelling / tracking queue
  // Sub-voxel surface points: bisection steps per mixed edge (0: off, 1..12;
  // 4: 1/16 of a voxel). docs/silhouettes-carving.md, "Sub-voxel surface points".
  int surface_steps = 0;
};

// A read-only view of a mask (Image<uint8_t>::view() gives a writable one).
inline ConstMaskView const_view(MaskView m) { return {m.data, m.width, m.height, m.stride}; }

struct GridIndex {
  std::int16_t x = 0, y = 0, z = 0;
  bool operator==(const GridIndex&) const = default;
};

// Caller-owned, fixed-capacity output: sized once by init(), filled by carve().
class VoxelSet {
 public:
  static constexpr std::uint8_t kBoundaryVoxel = 1;
  static constexpr std::uint8_t kInternalVoxel = 2;

  Status init(std::size_t capacity);
  void clear();
  std::size_t capacity() const { return centers_.size(); }
  std::size_t size() const { return count_; }
  bool overflowed() const { return overflowed_; }  // voxels were dropped (capacity)

  std::span<const Eigen::Vector3f> centers() const { return {centers_.data(), count_}; }
  // The points to fit: the sub-voxel surface points when the carver computed
  // them (CarveConfig::surface_steps > 0), else the centres.
  std::span<const Eigen::Vector3f> points() const {
    return has_surface_points_ ? std::span<const Eigen::Vector3f>{points_.data(), count_} : centers();
  }
  bool has_surface_points() const { return has_surface_points_; }
  std::span<const GridIndex> indices() const { return {indices_.data(), count_}; }
  std::span<const std::uint8_t> kinds() const { return {kinds_.data(), count_}; }
  std::span<const std::uint16_t> parts() const { return {parts_.data(), count_}; }  // part of each voxel
  int part_count() const { return part_count_; }
  std::span<const std::int32_t> part_sizes() const { return {part_sizes_.data(), static_cast<std::size_t>(part_count_)}; }
  int boundary_count() const { return boundary_count_; }
  int internal_count() const { return internal_count_; }

  // For the carver.
  bool push(const Eigen::Vector3f& center, GridIndex index, std::uint8_t kind);
  void mark_overflow() { overflowed_ = true; }
  std::vector<std::uint16_t>& mutable_parts() { return parts_; }
  std::vector<std::int32_t>& mutable_part_sizes() { return part_sizes_; }
  void set_part_count(int n) { part_count_ = n; }
  std::span<Eigen::Vector3f> mutable_points() { return {points_.data(), count_}; }
  void set_has_surface_points(bool on) { has_surface_points_ = on; }

 private:
  std::vector<Eigen::Vector3f> centers_;
  std::vector<Eigen::Vector3f> points_;  // surface points (surface_steps > 0)
  std::vector<GridIndex> indices_;
  std::vector<std::uint8_t> kinds_;
  std::vector<std::uint16_t> parts_;
  std::vector<std::int32_t> part_sizes_;
  std::size_t count_ = 0;
  int part_count_ = 0;
  int boundary_count_ = 0;
  int internal_count_ = 0;
  bool overflowed_ = false;
  bool has_surface_points_ = false;
};

// What carve() did (for benchmarks and diagnostics).
struct CarveStats {
  int candidate_blocks = 0;      // blocks evaluated vertex by vertex
  int inside_blocks = 0;         // blocks wholly inside R
  long vertices_evaluated = 0;
  int boundary_voxels = 0;
  int internal_voxels = 0;
  int parts = 0;
  long surface_edges = 0;        // mixed edges bisected (surface_steps > 0)
};

class Carver {
 public:
  // Builds the grid over the volume and one projection table per camera.
  // Errors: fewer than 2 cameras, a camera without calibration (zero size or
  // focal length), an empty volume, a voxel size out of range or whose tables
  // and scratch exceed memory_budget_bytes (the message gives the bytes).
  Status init(const Rig& rig, const CarveConfig& config);
  Status init(std::span<const Camera> cameras, const CarveConfig& config);

  // Carves from one mask per camera (0 = background, non-zero = silhouette;
  // each of that camera's image size). Bit i of enabled_cameras enables
  // camera i; at least 2 must be enabled. Errors: wrong mask count or size,
  // too few cameras. Allocates nothing.
  Status carve(std::span<const ConstMaskView> masks, std::uint32_t enabled_cameras, VoxelSet& out,
               CarveStats* stats = nullptr);
  // Same with another algorithm than the configured one (tests, bench).
  Status carve_with(CarveAlgorithm algorithm, std::span<const ConstMaskView> masks,
                    std::uint32_t enabled_cameras, VoxelSet& out, CarveStats* stats = nullptr);

  // Is world point p internal for these masks (same policy)? Tests, and the
  // surface points' bisection off the fast path.
  bool point_internal(const Eigen::Vector3d& p_world, std::span<const ConstMaskView> masks,
                      std::uint32_t enabled_cameras) const;

  int nx() const { return nx_; }  // voxels per axis
  int ny() const { return ny_; }
  int nz() const { return nz_; }
  double voxel_size() const { return voxel_; }
  const Eigen::Vector3d& origin() const { return origin_; }  // corner of voxel (0,0,0)
  Eigen::Vector3f voxel_center(int x, int y, int z) const;
  std::size_t memory_bytes() const { return memory_bytes_; }
  std::size_t recommended_capacity() const { return config_.max_voxels; }
  int camera_count() const { return static_cast<int>(cameras_.size()); }
  const CarveConfig& config() const { return config_; }

  // Bytes init() would need for this configuration (memory budget check).
  static std::size_t estimate_bytes(const Box3& volume, double voxel_size_m, int cameras,
                                    int block_voxels);

 private:
  struct CameraTable {
    int width = 0, height = 0;
    int tiles_x = 0, tiles_y = 0;
    std::vector<std::int32_t> pixel;  // per vertex: y * width + x, or -1 outside the image
    // surface_steps > 0: per vertex the projection in 1/16 pixel (x, y), or
    // kNoSubpixel when it is not in [-2047, 2047] px.
    std::vector<std::array<std::int16_t, 2>> subpixel;
    // Per frame: summed-area tables of tiles with any / all foreground.
    std::vector<std::int32_t> any_sat, all_sat;
  };
  struct BlockRect {
    std::int16_t tx0, ty0, tx1, ty1;  // inclusive tile range of the block's vertices
    std::uint8_t all_in_image;        // every vertex projects into the image
    std::uint8_t any_in_image;
  };

  Status validate_masks(std::span<const ConstMaskView> masks, std::uint32_t enabled) const;
  void prepare_tiles(std::span<const ConstMaskView> masks, std::uint32_t enabled);
  int classify_block(int block, std::uint32_t enabled, std::uint32_t& test_cameras) const;
  int candidate_blocks(std::uint32_t enabled, CarveStats& stats, int& inside_count);
  bool vertex_inside(long v, std::span<const ConstMaskView> masks, std::uint32_t enabled, std::uint32_t lookup) const;
  bool cached_inside(long v, std::span<const ConstMaskView> masks, std::uint32_t enabled, std::uint32_t lookup);
  void evaluate_block(int block, std::span<const ConstMaskView> masks, std::uint32_t enabled, std::uint32_t lookup,
                      long& evaluated);
  void emit_block_voxels(int block, bool all_inside, bool boundary, bool internal, VoxelSet& out);
  bool emit_voxel(long voxel, int x, int y, int z, std::uint8_t kind, VoxelSet& out);
  void carve_blocks(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out, CarveStats& stats);
  void carve_tracking(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out, CarveStats& stats);
  void carve_brute(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out, CarveStats& stats);
  void label_parts(VoxelSet& out);
  void surface_points(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out, CarveStats& stats);
  double edge_crossing(long inside_vertex, long outside_vertex, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                       std::span<const ConstMaskView> masks, std::uint32_t enabled) const;
  long vertex_index(int x, int y, int z) const { return (static_cast<long>(z) * (ny_ + 1) + y) * (nx_ + 1) + x; }
  long voxel_index(int x, int y, int z) const { return (static_cast<long>(z) * ny_ + y) * nx_ + x; }
  std::uint8_t voxel_mask(int x, int y, int z) const;  // 8 bits from the vertex cache

  CarveConfig config_{};
  std::vector<Camera> cameras_;
  std::vector<CameraTable> tables_;
  Eigen::Vector3d origin_ = Eigen::Vector3d::Zero();
  double voxel_ = 0;
  int nx_ = 0, ny_ = 0, nz_ = 0;
  int bx_ = 0, by_ = 0, bz_ = 0, block_ = 8;
  std::vector<BlockRect> block_rects_;   // per block per camera
  std::vector<std::uint32_t> vertex_stamp_;  // (epoch << 1) | inside
  std::vector<std::uint32_t> voxel_stamp_;   // epoch: emitted / visited
  std::vector<std::int32_t> voxel_slot_;     // voxel -> index in the output (parts)
  std::vector<std::int32_t> queue_;          // tracking queue
  std::vector<std::int32_t> uf_parent_;      // parts union-find
  std::vector<std::int32_t> part_of_root_;
  std::vector<std::int32_t> block_list_;
  std::vector<std::uint32_t> block_cams_;
  std::uint32_t epoch_ = 0;
  std::size_t memory_bytes_ = 0;
  bool initialized_ = false;
};

}  // namespace hullcap
