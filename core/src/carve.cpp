// Volume intersection over a voxel grid (carve.hpp; paper section 3.3).
#include "hullcap/core/carve.hpp"

#include "local_util.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>

namespace hullcap {

namespace {

constexpr const char* kSource = "carve";
constexpr int kTile = 8;  // pixels per tile edge (tile summaries for the block test)
constexpr int kSubpixel = 16;  // surface points: vertex projections in 1/16 pixel
constexpr std::int16_t kNoSubpixel = INT16_MIN;

// Vertex bit order inside a voxel: bit (dx + 2 dy + 4 dz).
constexpr std::uint8_t kFaceBits[6] = {
    0x55,  // -x (dx = 0)
    0xAA,  // +x
    0x33,  // -y
    0xCC,  // +y
    0x0F,  // -z
    0xF0,  // +z
};

std::string mb(std::size_t bytes) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f MiB", static_cast<double>(bytes) / (1024.0 * 1024.0));
  return buf;
}

using detail::load64;
using detail::num;

// True when no byte of w is zero.
inline bool all_bytes_nonzero(std::uint64_t w) {
  const std::uint64_t lo = 0x0101010101010101ull, hi = 0x8080808080808080ull;
  return ((w - lo) & ~w & hi) == 0;
}

int grid_cells(double extent, double voxel) {
  return std::max(1, static_cast<int>(std::ceil(extent / voxel - 1e-6)));
}

}  // namespace

// ---------------------------------------------------------------------------
// VoxelSet

Status VoxelSet::init(std::size_t capacity) {
  if (capacity == 0 || capacity > (std::size_t{1} << 26))
    return make_error(kSource, "voxel set", "capacity must be in [1, 67108864], got " + std::to_string(capacity));
  centers_.assign(capacity, Eigen::Vector3f::Zero());
  points_.assign(capacity, Eigen::Vector3f::Zero());
  indices_.assign(capacity, GridIndex{});
  kinds_.assign(capacity, 0);
  parts_.assign(capacity, 0);
  part_sizes_.assign(capacity, 0);
  clear();
  return {};
}

void VoxelSet::clear() {
  count_ = 0;
  part_count_ = 0;
  boundary_count_ = 0;
  internal_count_ = 0;
  overflowed_ = false;
  has_surface_points_ = false;
}

bool VoxelSet::push(const Eigen::Vector3f& center, GridIndex index, std::uint8_t kind) {
  if (count_ >= centers_.size()) {
    overflowed_ = true;
    return false;
  }
  centers_[count_] = center;
  indices_[count_] = index;
  kinds_[count_] = kind;
  parts_[count_] = 0;
  ++count_;
  if (kind == kBoundaryVoxel) ++boundary_count_; else ++internal_count_;
  return true;
}

// ---------------------------------------------------------------------------
// Carver: configuration

std::size_t Carver::estimate_bytes(const Box3& volume, double voxel, int cameras, int block_voxels) {
  const Eigen::Vector3d e = volume.max - volume.min;
  const std::size_t nx = grid_cells(e.x(), voxel), ny = grid_cells(e.y(), voxel), nz = grid_cells(e.z(), voxel);
  const std::size_t vertices = (nx + 1) * (ny + 1) * (nz + 1);
  const std::size_t voxels = nx * ny * nz;
  const std::size_t b = static_cast<std::size_t>(std::max(1, block_voxels));
  const std::size_t blocks = ((nx + b - 1) / b) * ((ny + b - 1) / b) * ((nz + b - 1) / b);
  std::size_t bytes = vertices * 4 * static_cast<std::size_t>(cameras)  // projection tables
                      + vertices * 4                                    // vertex cache
                      + voxels * 8                                      // voxel stamps + slots
                      + blocks * (sizeof(std::int16_t) * 4 + 2) * static_cast<std::size_t>(cameras) + blocks * 8;
  return bytes;
}

Status Carver::init(const Rig& rig, const CarveConfig& config) {
  CarveConfig c = config;
  if (c.volume.min == c.volume.max) c.volume = rig.active_volume;
  return init(std::span<const Camera>(rig.cameras.data(), rig.cameras.size()), c);
}

Status Carver::init(std::span<const Camera> cameras, const CarveConfig& config) {
  initialized_ = false;
  if (cameras.size() < 2) return make_error(kSource, "cameras", "need at least 2 cameras, got " + std::to_string(cameras.size()));
  if (cameras.size() > 32) return make_error(kSource, "cameras", "at most 32 cameras");
  for (std::size_t i = 0; i < cameras.size(); ++i) {
    const Intrinsics& k = cameras[i].intrinsics;
    const std::string name = cameras[i].name.empty() ? "camera " + std::to_string(i) : cameras[i].name;
    if (k.width <= 0 || k.height <= 0 || !(k.fx > 0) || !(k.fy > 0) || !std::isfinite(k.cx) || !std::isfinite(k.cy))
      return make_error(kSource, "cameras[" + std::to_string(i) + "]",
                        name + " has no calibration (image size " + std::to_string(k.width) + "x" +
                            std::to_string(k.height) + ", fx " + num(k.fx) + ", fy " + num(k.fy) + ")");
    if (k.width > 32767 || k.height > 32767) return make_error(kSource, "cameras[" + std::to_string(i) + "]", "image too large");
  }
  const Eigen::Vector3d e = config.volume.max - config.volume.min;
  if (!(e.x() > 0 && e.y() > 0 && e.z() > 0) || !e.allFinite())
    return make_error(kSource, "volume", "the active volume is empty (max must exceed min on every axis)");
  if (!(config.voxel_size_m >= 0.005 && config.voxel_size_m <= 0.5))
    return make_error(kSource, "voxel_size_m", "must be in [0.005, 0.5] m, got " + num(config.voxel_size_m));
  if (config.block_voxels < 2 || config.block_voxels > 32)
    return make_error(kSource, "block_voxels", "must be in [2, 32], got " + std::to_string(config.block_voxels));
  if (config.min_views < 1 || config.min_views > static_cast<int>(cameras.size()))
    return make_error(kSource, "min_views", "must be in [1, cameras], got " + std::to_string(config.min_views));
  if (config.surface_steps < 0 || config.surface_steps > 12)
    return make_error(kSource, "surface_steps", "must be in [0, 12], got " + std::to_string(config.surface_steps));
  if (config.max_voxels < 16 || config.max_voxels > (std::size_t{1} << 26))
    return make_error(kSource, "max_voxels", "must be in [16, 67108864], got " + std::to_string(config.max_voxels));
  const int nx = grid_cells(e.x(), config.voxel_size_m), ny = grid_cells(e.y(), config.voxel_size_m),
            nz = grid_cells(e.z(), config.voxel_size_m);
  if (nx > 4000 || ny > 4000 || nz > 4000)
    return make_error(kSource, "voxel_size_m", "grid of " + std::to_string(nx) + "x" + std::to_string(ny) + "x" +
                                                   std::to_string(nz) + " voxels is too large");
  const std::size_t need = estimate_bytes(config.volume, config.voxel_size_m, static_cast<int>(cameras.size()),
                                          config.block_voxels) +
                           config.max_voxels * 12 +
                           (config.surface_steps > 0 ? static_cast<std::size_t>(nx + 1) * (ny + 1) * (nz + 1) * 4 *
                                                             cameras.size()
                                                     : 0);
  if (need > config.memory_budget_bytes)
    return make_error(kSource, "voxel_size_m",
                      "voxels of " + num(config.voxel_size_m * 1000) + " mm over the volume need " + mb(need) +
                          " of tables, more than the memory budget of " + mb(config.memory_budget_bytes));

  config_ = config;
  cameras_.assign(cameras.begin(), cameras.end());
  voxel_ = config.voxel_size_m;
  origin_ = config.volume.min;
  nx_ = nx;
  ny_ = ny;
  nz_ = nz;
  block_ = config.block_voxels;
  bx_ = (nx_ + block_ - 1) / block_;
  by_ = (ny_ + block_ - 1) / block_;
  bz_ = (nz_ + block_ - 1) / block_;
  const long vertices = static_cast<long>(nx_ + 1) * (ny_ + 1) * (nz_ + 1);
  const long voxels = static_cast<long>(nx_) * ny_ * nz_;
  const int ncam = static_cast<int>(cameras_.size());

  // Projection tables: once, at start-up (cameras are fixed).
  tables_.assign(ncam, CameraTable{});
  for (int c = 0; c < ncam; ++c) {
    CameraTable& t = tables_[c];
    const Camera& cam = cameras_[c];
    t.width = cam.intrinsics.width;
    t.height = cam.intrinsics.height;
    t.tiles_x = (t.width + kTile - 1) / kTile;
    t.tiles_y = (t.height + kTile - 1) / kTile;
    t.pixel.assign(static_cast<std::size_t>(vertices), -1);
    if (config.surface_steps > 0) t.subpixel.assign(static_cast<std::size_t>(vertices), {kNoSubpixel, kNoSubpixel});
    else t.subpixel.clear();
    t.any_sat.assign(static_cast<std::size_t>(t.tiles_x + 1) * (t.tiles_y + 1), 0);
    t.all_sat.assign(t.any_sat.size(), 0);
    long v = 0;
    for (int z = 0; z <= nz_; ++z)
      for (int y = 0; y <= ny_; ++y)
        for (int x = 0; x <= nx_; ++x, ++v) {
          const Eigen::Vector3d p = origin_ + voxel_ * Eigen::Vector3d(x, y, z);
          Eigen::Vector2d px;
          if (!cam.project(p, px) || !px.allFinite()) continue;
          if (!t.subpixel.empty() && std::abs(px.x()) < 2047 && std::abs(px.y()) < 2047)
            t.subpixel[v] = {static_cast<std::int16_t>(std::lround(px.x() * kSubpixel)),
                             static_cast<std::int16_t>(std::lround(px.y() * kSubpixel))};
          const double u = std::round(px.x()), w = std::round(px.y());
          if (u < 0 || w < 0 || u >= t.width || w >= t.height) continue;
          t.pixel[v] = static_cast<std::int32_t>(w) * t.width + static_cast<std::int32_t>(u);
        }
  }

  // Block rectangles (tile range of the block's vertices per camera).
  const int nblocks = bx_ * by_ * bz_;
  block_rects_.assign(static_cast<std::size_t>(nblocks) * ncam, BlockRect{});
  for (int bz = 0; bz < bz_; ++bz)
    for (int by = 0; by < by_; ++by)
      for (int bx = 0; bx < bx_; ++bx) {
        const int b = (bz * by_ + by) * bx_ + bx;
        const int x0 = bx * block_, x1 = std::min(nx_, x0 + block_);
        const int y0 = by * block_, y1 = std::min(ny_, y0 + block_);
        const int z0 = bz * block_, z1 = std::min(nz_, z0 + block_);
        for (int c = 0; c < ncam; ++c) {
          const CameraTable& t = tables_[c];
          int tx0 = t.tiles_x, ty0 = t.tiles_y, tx1 = -1, ty1 = -1;
          bool all_in = true;
          for (int z = z0; z <= z1; ++z)
            for (int y = y0; y <= y1; ++y)
              for (int x = x0; x <= x1; ++x) {
                const std::int32_t pix = t.pixel[vertex_index(x, y, z)];
                if (pix < 0) {
                  all_in = false;
                  continue;
                }
                const int tx = (pix % t.width) / kTile, ty = (pix / t.width) / kTile;
                tx0 = std::min(tx0, tx);
                tx1 = std::max(tx1, tx);
                ty0 = std::min(ty0, ty);
                ty1 = std::max(ty1, ty);
              }
          BlockRect& r = block_rects_[static_cast<std::size_t>(b) * ncam + c];
          r.any_in_image = tx1 >= 0;
          r.all_in_image = all_in && tx1 >= 0;
          r.tx0 = static_cast<std::int16_t>(r.any_in_image ? tx0 : 0);
          r.ty0 = static_cast<std::int16_t>(r.any_in_image ? ty0 : 0);
          r.tx1 = static_cast<std::int16_t>(r.any_in_image ? tx1 : -1);
          r.ty1 = static_cast<std::int16_t>(r.any_in_image ? ty1 : -1);
        }
      }

  vertex_stamp_.assign(static_cast<std::size_t>(vertices), 0);
  voxel_stamp_.assign(static_cast<std::size_t>(voxels), 0);
  voxel_slot_.assign(static_cast<std::size_t>(voxels), -1);
  queue_.assign(config.max_voxels, 0);
  uf_parent_.assign(config.max_voxels, 0);
  part_of_root_.assign(config.max_voxels, 0);
  block_list_.assign(static_cast<std::size_t>(nblocks), 0);
  block_cams_.assign(static_cast<std::size_t>(nblocks), 0);
  epoch_ = 0;
  memory_bytes_ = need;
  initialized_ = true;
  return {};
}

Eigen::Vector3f Carver::voxel_center(int x, int y, int z) const {
  return (origin_ + voxel_ * Eigen::Vector3d(x + 0.5, y + 0.5, z + 0.5)).cast<float>();
}

// ---------------------------------------------------------------------------
// Per frame

Status Carver::validate_masks(std::span<const ConstMaskView> masks, std::uint32_t enabled) const {
  if (!initialized_) return make_error(kSource, "carve", "carver not initialised");
  const int ncam = camera_count();
  if (static_cast<int>(masks.size()) != ncam)
    return make_error(kSource, "carve", std::to_string(masks.size()) + " masks for " + std::to_string(ncam) + " cameras");
  if (ncam < 32) enabled &= (1u << ncam) - 1u;
  int count = 0;
  for (int c = 0; c < ncam; ++c) {
    if (!(enabled & (1u << c))) continue;
    ++count;
    const ConstMaskView& m = masks[c];
    if (m.data == nullptr || m.width != tables_[c].width || m.height != tables_[c].height || m.stride != m.width)
      return make_error(kSource, "mask " + std::to_string(c),
                        "mask " + std::to_string(m.width) + "x" + std::to_string(m.height) + " (stride " +
                            std::to_string(m.stride) + ") does not match camera " + cameras_[c].name + " (" +
                            std::to_string(tables_[c].width) + "x" + std::to_string(tables_[c].height) +
                            ", unpadded rows)");
  }
  if (count < 2) return make_error(kSource, "carve", "need at least 2 enabled cameras, got " + std::to_string(count));
  if (config_.out_of_image == OutOfImagePolicy::kAbstain && count < config_.min_views)
    return make_error(kSource, "carve", std::to_string(count) + " enabled cameras, fewer than min_views " +
                                            std::to_string(config_.min_views));
  return {};
}

void Carver::prepare_tiles(std::span<const ConstMaskView> masks, std::uint32_t enabled) {
  for (int c = 0; c < camera_count(); ++c) {
    if (!(enabled & (1u << c))) continue;
    CameraTable& t = tables_[c];
    const ConstMaskView& m = masks[c];
    const int sw = t.tiles_x + 1;
    for (int ty = 0; ty < t.tiles_y; ++ty) {
      std::int32_t* any_row = t.any_sat.data() + static_cast<std::size_t>(ty + 1) * sw;
      std::int32_t* all_row = t.all_sat.data() + static_cast<std::size_t>(ty + 1) * sw;
      const std::int32_t* any_up = any_row - sw;
      const std::int32_t* all_up = all_row - sw;
      const int y0 = ty * kTile, y1 = std::min(t.height, y0 + kTile);
      std::int32_t any_run = 0, all_run = 0;
      any_row[0] = 0;
      all_row[0] = 0;
      for (int tx = 0; tx < t.tiles_x; ++tx) {
        const int x0 = tx * kTile, x1 = std::min(t.width, x0 + kTile);
        bool any = false, all = true;
        if (x1 - x0 == kTile && y1 - y0 == kTile) {
          std::uint64_t or_acc = 0;
          for (int y = y0; y < y1; ++y) {
            // Bit 0 off: kDoubtful (1) is background, 128 and 255 stay non-zero.
            const std::uint64_t w = load64(m.row(y) + x0) & 0xFEFEFEFEFEFEFEFEull;
            or_acc |= w;
            all = all && all_bytes_nonzero(w);
          }
          any = or_acc != 0;
        } else {
          for (int y = y0; y < y1; ++y)
            for (int x = x0; x < x1; ++x) {
              const bool f = is_foreground(m.row(y)[x]);
              any = any || f;
              all = all && f;
            }
        }
        any_run += any;
        all_run += all;
        any_row[tx + 1] = any_up[tx + 1] + any_run;
        all_row[tx + 1] = all_up[tx + 1] + all_run;
      }
    }
  }
}

// 0: every vertex of the block is outside; 1: every vertex inside; 2: mixed
// (test_cameras: the cameras whose masks must be looked up per vertex).
int Carver::classify_block(int block, std::uint32_t enabled, std::uint32_t& test_cameras) const {
  const int ncam = camera_count();
  const bool abstain = config_.out_of_image == OutOfImagePolicy::kAbstain;
  bool all_full = true;
  test_cameras = 0;
  for (int c = 0; c < ncam; ++c) {
    if (!(enabled & (1u << c))) continue;
    const BlockRect& r = block_rects_[static_cast<std::size_t>(block) * ncam + c];
    const CameraTable& t = tables_[c];
    if (!r.any_in_image) {
      if (!abstain) return 0;  // every vertex outside this image: outside R
      all_full = false;        // the camera abstains for the whole block
      continue;
    }
    const int sw = t.tiles_x + 1;
    auto sat = [&](const std::vector<std::int32_t>& s) {
      return s[static_cast<std::size_t>(r.ty1 + 1) * sw + r.tx1 + 1] - s[static_cast<std::size_t>(r.ty0) * sw + r.tx1 + 1] -
             s[static_cast<std::size_t>(r.ty1 + 1) * sw + r.tx0] + s[static_cast<std::size_t>(r.ty0) * sw + r.tx0];
    };
    const int any = sat(t.any_sat);
    if (any == 0 && (r.all_in_image || !abstain)) return 0;
    const int area = (r.tx1 - r.tx0 + 1) * (r.ty1 - r.ty0 + 1);
    if (r.all_in_image && sat(t.all_sat) == area) continue;  // this camera passes every vertex
    all_full = false;
    test_cameras |= 1u << c;
  }
  return all_full ? 1 : 2;
}

bool Carver::vertex_inside(long v, std::span<const ConstMaskView> masks, std::uint32_t enabled,
                           std::uint32_t lookup) const {
  int views = 0;
  const bool abstain = config_.out_of_image == OutOfImagePolicy::kAbstain;
  for (int c = 0; c < camera_count(); ++c) {
    if (!(enabled & (1u << c))) continue;
    const std::int32_t pix = tables_[c].pixel[static_cast<std::size_t>(v)];
    if (pix < 0) {
      if (!abstain) return false;
      continue;
    }
    ++views;
    if ((lookup & (1u << c)) && !is_foreground(masks[c].data[pix])) return false;
  }
  return abstain ? views >= config_.min_views : true;
}

bool Carver::cached_inside(long v, std::span<const ConstMaskView> masks, std::uint32_t enabled, std::uint32_t lookup) {
  std::uint32_t& s = vertex_stamp_[static_cast<std::size_t>(v)];
  if ((s >> 1) == epoch_) return s & 1u;
  const bool in = vertex_inside(v, masks, enabled, lookup);
  s = (epoch_ << 1) | static_cast<std::uint32_t>(in);
  return in;
}

std::uint8_t Carver::voxel_mask(int x, int y, int z) const {
  const long v0 = vertex_index(x, y, z);
  const long sx = 1, sy = nx_ + 1, sz = static_cast<long>(nx_ + 1) * (ny_ + 1);
  const std::uint32_t* s = vertex_stamp_.data();
  return static_cast<std::uint8_t>((s[v0] & 1u) | (s[v0 + sx] & 1u) << 1 | (s[v0 + sy] & 1u) << 2 |
                                   (s[v0 + sx + sy] & 1u) << 3 | (s[v0 + sz] & 1u) << 4 | (s[v0 + sx + sz] & 1u) << 5 |
                                   (s[v0 + sy + sz] & 1u) << 6 | (s[v0 + sx + sy + sz] & 1u) << 7);
}

void Carver::evaluate_block(int block, std::span<const ConstMaskView> masks, std::uint32_t enabled,
                            std::uint32_t lookup, long& evaluated) {
  const int bx = block % bx_, by = (block / bx_) % by_, bz = block / (bx_ * by_);
  const int x0 = bx * block_, x1 = std::min(nx_, x0 + block_);
  const int y0 = by * block_, y1 = std::min(ny_, y0 + block_);
  const int z0 = bz * block_, z1 = std::min(nz_, z0 + block_);
  const std::uint32_t stamp_hi = epoch_ << 1;
  const bool abstain = config_.out_of_image == OutOfImagePolicy::kAbstain;
  const int ncam = camera_count();
  // Cameras to look up, as a short list (usually 1..5).
  int cams[32];
  int ncams = 0;
  for (int c = 0; c < ncam; ++c)
    if (lookup & (1u << c)) cams[ncams++] = c;
  for (int z = z0; z <= z1; ++z)
    for (int y = y0; y <= y1; ++y) {
      const long row = vertex_index(0, y, z);
      std::uint32_t* stamp = vertex_stamp_.data() + row;
      for (int x = x0; x <= x1; ++x) {
        if ((stamp[x] >> 1) == epoch_) continue;
        bool in;
        if (abstain) {
          in = vertex_inside(row + x, masks, enabled, lookup);
        } else {
          in = true;
          for (int k = 0; k < ncams && in; ++k) {
            const std::int32_t pix = tables_[cams[k]].pixel[static_cast<std::size_t>(row + x)];
            in = pix >= 0 && is_foreground(masks[cams[k]].data[pix]);
          }
        }
        stamp[x] = stamp_hi | static_cast<std::uint32_t>(in);
        ++evaluated;
      }
    }
}

bool Carver::emit_voxel(long voxel, int x, int y, int z, std::uint8_t kind, VoxelSet& out) {
  voxel_stamp_[static_cast<std::size_t>(voxel)] = epoch_;
  if (!out.push(voxel_center(x, y, z),
                GridIndex{static_cast<std::int16_t>(x), static_cast<std::int16_t>(y), static_cast<std::int16_t>(z)},
                kind))
    return false;
  voxel_slot_[static_cast<std::size_t>(voxel)] = static_cast<std::int32_t>(out.size() - 1);
  return true;
}

void Carver::emit_block_voxels(int block, bool all_inside, bool boundary, bool internal, VoxelSet& out) {
  const int bx = block % bx_, by = (block / bx_) % by_, bz = block / (bx_ * by_);
  const int x0 = bx * block_, x1 = std::min(nx_, x0 + block_);
  const int y0 = by * block_, y1 = std::min(ny_, y0 + block_);
  const int z0 = bz * block_, z1 = std::min(nz_, z0 + block_);
  for (int z = z0; z < z1; ++z)
    for (int y = y0; y < y1; ++y)
      for (int x = x0; x < x1; ++x) {
        if (all_inside) {
          if (internal) emit_voxel(voxel_index(x, y, z), x, y, z, VoxelSet::kInternalVoxel, out);
          continue;
        }
        const std::uint8_t m = voxel_mask(x, y, z);
        if (m == 0) continue;
        if (m == 0xFF) {
          if (internal) emit_voxel(voxel_index(x, y, z), x, y, z, VoxelSet::kInternalVoxel, out);
        } else if (boundary && voxel_stamp_[static_cast<std::size_t>(voxel_index(x, y, z))] != epoch_) {
          emit_voxel(voxel_index(x, y, z), x, y, z, VoxelSet::kBoundaryVoxel, out);
        }
      }
}

int Carver::candidate_blocks(std::uint32_t enabled, CarveStats& stats, int& inside_count) {
  const int nblocks = bx_ * by_ * bz_;
  int n = 0;
  inside_count = 0;
  // Candidate (mixed) blocks first in block_list_, inside blocks from the end.
  int back = nblocks;
  for (int b = 0; b < nblocks; ++b) {
    std::uint32_t cams = 0;
    const int k = classify_block(b, enabled, cams);
    if (k == 2) {
      block_list_[n] = b;
      block_cams_[n] = cams;
      ++n;
    } else if (k == 1) {
      block_list_[--back] = b;
      ++inside_count;
    }
  }
  stats.candidate_blocks = n;
  stats.inside_blocks = inside_count;
  return n;
}

void Carver::carve_blocks(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out,
                          CarveStats& stats) {
  int inside = 0;
  const int n = candidate_blocks(enabled, stats, inside);
  const bool internal = config_.output == VoxelOutput::kBoundaryAndInternal;
  const int nblocks = bx_ * by_ * bz_;
  for (int i = 0; i < n; ++i) {
    const int b = block_list_[i];
    // A block's vertex range is [x0, x0 + block]: its voxels need nothing else.
    evaluate_block(b, masks, enabled, block_cams_[i], stats.vertices_evaluated);
    emit_block_voxels(b, false, true, internal, out);
  }
  if (internal)
    for (int i = nblocks - inside; i < nblocks; ++i) emit_block_voxels(block_list_[i], true, false, true, out);
}

void Carver::carve_tracking(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out,
                            CarveStats& stats) {
  int inside = 0;
  const int n = candidate_blocks(enabled, stats, inside);
  const bool internal = config_.output == VoxelOutput::kBoundaryAndInternal;
  const int nblocks = bx_ * by_ * bz_;
  const long sx = 1, sy = nx_ + 1, sz = static_cast<long>(nx_ + 1) * (ny_ + 1);
  const std::size_t qcap = queue_.size();
  const std::uint32_t all_cams = enabled;

  // Breadth-first boundary tracking from one seed over boundary faces.
  auto track = [&](int x, int y, int z) {
    std::size_t head = 0, tail = 0;
    const long seed = voxel_index(x, y, z);
    voxel_stamp_[static_cast<std::size_t>(seed)] = epoch_;
    queue_[tail++] = static_cast<std::int32_t>(seed);
    while (head < tail) {
      const long vox = queue_[head++];
      const int vx = static_cast<int>(vox % nx_), vy = static_cast<int>((vox / nx_) % ny_),
                vz = static_cast<int>(vox / (static_cast<long>(nx_) * ny_));
      // The voxel's 8 vertices (lazily evaluated with every enabled camera).
      const long v0 = vertex_index(vx, vy, vz);
      const long corner[8] = {v0, v0 + sx, v0 + sy, v0 + sx + sy, v0 + sz, v0 + sx + sz, v0 + sy + sz, v0 + sx + sy + sz};
      std::uint8_t m = 0;
      for (int k = 0; k < 8; ++k) {
        const bool was = (vertex_stamp_[static_cast<std::size_t>(corner[k])] >> 1) == epoch_;
        m |= static_cast<std::uint8_t>(cached_inside(corner[k], masks, all_cams, all_cams) << k);
        if (!was) ++stats.vertices_evaluated;
      }
      if (!out.push(voxel_center(vx, vy, vz),
                    GridIndex{static_cast<std::int16_t>(vx), static_cast<std::int16_t>(vy), static_cast<std::int16_t>(vz)},
                    VoxelSet::kBoundaryVoxel))
        return;
      voxel_slot_[static_cast<std::size_t>(vox)] = static_cast<std::int32_t>(out.size() - 1);
      for (int f = 0; f < 6; ++f) {
        const std::uint8_t fb = m & kFaceBits[f];
        if (fb == 0 || fb == kFaceBits[f]) continue;  // not a boundary face
        const int axis = f / 2, dir = (f % 2) ? 1 : -1;
        int nxv = vx, nyv = vy, nzv = vz;
        if (axis == 0) nxv += dir; else if (axis == 1) nyv += dir; else nzv += dir;
        if (nxv < 0 || nyv < 0 || nzv < 0 || nxv >= nx_ || nyv >= ny_ || nzv >= nz_) continue;
        const long nb = voxel_index(nxv, nyv, nzv);
        if (voxel_stamp_[static_cast<std::size_t>(nb)] == epoch_) continue;
        voxel_stamp_[static_cast<std::size_t>(nb)] = epoch_;
        if (tail >= qcap) {
          out.mark_overflow();
          return;
        }
        queue_[tail++] = static_cast<std::int32_t>(nb);
      }
    }
  };

  // Seeds: in/out transitions along the grid lines of the candidate blocks.
  for (int i = 0; i < n; ++i) {
    const int b = block_list_[i];
    evaluate_block(b, masks, enabled, block_cams_[i], stats.vertices_evaluated);
    const int bx = b % bx_, by = (b / bx_) % by_, bz = b / (bx_ * by_);
    const int x0 = bx * block_, x1 = std::min(nx_, x0 + block_);
    const int y0 = by * block_, y1 = std::min(ny_, y0 + block_);
    const int z0 = bz * block_, z1 = std::min(nz_, z0 + block_);
    for (int z = z0; z <= z1; ++z)
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) {
          const long v = vertex_index(x, y, z);
          const std::uint32_t here = vertex_stamp_[static_cast<std::size_t>(v)] & 1u;
          const long step[3] = {sx, sy, sz};
          const int lim[3] = {x < x1, y < y1, z < z1};
          for (int a = 0; a < 3; ++a) {
            if (!lim[a]) continue;
            if ((vertex_stamp_[static_cast<std::size_t>(v + step[a])] & 1u) == here) continue;
            // The edge's voxel with the lowest corner (clamped into the grid).
            const int vx = std::min(x, nx_ - 1), vy = std::min(y, ny_ - 1), vz = std::min(z, nz_ - 1);
            if (voxel_stamp_[static_cast<std::size_t>(voxel_index(vx, vy, vz))] == epoch_) continue;
            track(vx, vy, vz);
          }
        }
  }
  if (internal) {
    for (int i = 0; i < n; ++i) emit_block_voxels(block_list_[i], false, false, true, out);
    for (int i = nblocks - inside; i < nblocks; ++i) emit_block_voxels(block_list_[i], true, false, true, out);
  }
}

void Carver::carve_brute(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out,
                         CarveStats& stats) {
  const long vertices = static_cast<long>(nx_ + 1) * (ny_ + 1) * (nz_ + 1);
  const bool internal = config_.output == VoxelOutput::kBoundaryAndInternal;
  for (long v = 0; v < vertices; ++v)
    vertex_stamp_[static_cast<std::size_t>(v)] = (epoch_ << 1) | static_cast<std::uint32_t>(vertex_inside(v, masks, enabled, enabled));
  stats.vertices_evaluated = vertices;
  for (int z = 0; z < nz_; ++z)
    for (int y = 0; y < ny_; ++y)
      for (int x = 0; x < nx_; ++x) {
        const std::uint8_t m = voxel_mask(x, y, z);
        if (m == 0) continue;
        if (m == 0xFF) {
          if (internal) emit_voxel(voxel_index(x, y, z), x, y, z, VoxelSet::kInternalVoxel, out);
        } else {
          emit_voxel(voxel_index(x, y, z), x, y, z, VoxelSet::kBoundaryVoxel, out);
        }
      }
}

// Parts: union-find over the output voxels; face neighbours join when their
// common face has an internal vertex. Sorted by size, largest first.
void Carver::label_parts(VoxelSet& out) {
  const int count = static_cast<int>(std::min(out.size(), uf_parent_.size()));
  auto indices = out.indices();
  auto kinds = out.kinds();
  for (int i = 0; i < count; ++i) uf_parent_[i] = i;
  auto find = [&](int i) {
    while (uf_parent_[i] != i) {
      uf_parent_[i] = uf_parent_[uf_parent_[i]];
      i = uf_parent_[i];
    }
    return i;
  };
  for (int i = 0; i < count; ++i) {
    const GridIndex g = indices[i];
    const std::uint8_t mi = kinds[i] == VoxelSet::kInternalVoxel ? 0xFF : voxel_mask(g.x, g.y, g.z);
    for (int axis = 0; axis < 3; ++axis) {
      int x = g.x, y = g.y, z = g.z;
      if (axis == 0) ++x; else if (axis == 1) ++y; else ++z;
      if (x >= nx_ || y >= ny_ || z >= nz_) continue;
      const long nb = voxel_index(x, y, z);
      if (voxel_stamp_[static_cast<std::size_t>(nb)] != epoch_) continue;
      const std::int32_t j = voxel_slot_[static_cast<std::size_t>(nb)];
      if (j < 0 || j >= count) continue;
      // The shared face is voxel i's +axis face.
      if ((mi & kFaceBits[2 * axis + 1]) == 0) continue;
      const int a = find(i), b = find(j);
      if (a != b) uf_parent_[std::max(a, b)] = std::min(a, b);
    }
  }
  // Sizes per root.
  for (int i = 0; i < count; ++i) part_of_root_[i] = 0;
  for (int i = 0; i < count; ++i) ++part_of_root_[find(i)];
  // Roots, sorted by size (descending), then by first voxel.
  auto& sizes = out.mutable_part_sizes();
  int parts = 0;
  for (int i = 0; i < count; ++i)
    if (uf_parent_[i] == i) queue_[parts++] = i;
  std::sort(queue_.begin(), queue_.begin() + parts, [&](std::int32_t a, std::int32_t b) {
    return part_of_root_[a] != part_of_root_[b] ? part_of_root_[a] > part_of_root_[b] : a < b;
  });
  for (int p = 0; p < parts; ++p) {
    sizes[p] = part_of_root_[queue_[p]];
    part_of_root_[queue_[p]] = -(p + 1);  // root -> -(part + 1)
  }
  auto& labels = out.mutable_parts();
  for (int i = 0; i < count; ++i) {
    const int p = -part_of_root_[find(i)] - 1;
    labels[i] = static_cast<std::uint16_t>(std::min(p, 65535));
  }
  out.set_part_count(parts);
  // Reset the slot map for the next frame (only what was written).
  for (int i = 0; i < static_cast<int>(out.size()); ++i) {
    const GridIndex g = indices[i];
    voxel_slot_[static_cast<std::size_t>(voxel_index(g.x, g.y, g.z))] = -1;
  }
}

Status Carver::carve(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out, CarveStats* stats) {
  return carve_with(config_.algorithm, masks, enabled, out, stats);
}

Status Carver::carve_with(CarveAlgorithm algorithm, std::span<const ConstMaskView> masks, std::uint32_t enabled,
                          VoxelSet& out, CarveStats* stats_out) {
  if (auto st = validate_masks(masks, enabled); !st) return st;
  if (out.capacity() == 0) return make_error(kSource, "carve", "voxel set not initialised (VoxelSet::init)");
  if (out.capacity() > config_.max_voxels)
    return make_error(kSource, "carve", "voxel set capacity " + std::to_string(out.capacity()) +
                                            " exceeds the configured max_voxels " + std::to_string(config_.max_voxels));
  if (camera_count() < 32) enabled &= (1u << camera_count()) - 1u;
  // New epoch: every cached vertex and voxel mark becomes stale at once.
  if (++epoch_ >= (1u << 30)) {
    std::fill(vertex_stamp_.begin(), vertex_stamp_.end(), 0u);
    std::fill(voxel_stamp_.begin(), voxel_stamp_.end(), 0u);
    epoch_ = 1;
  }
  out.clear();
  CarveStats stats;
  prepare_tiles(masks, enabled);
  switch (algorithm) {
    case CarveAlgorithm::kBlocks: carve_blocks(masks, enabled, out, stats); break;
    case CarveAlgorithm::kBoundaryTracking: carve_tracking(masks, enabled, out, stats); break;
    case CarveAlgorithm::kBruteForce: carve_brute(masks, enabled, out, stats); break;
  }
  label_parts(out);
  if (config_.surface_steps > 0) surface_points(masks, enabled, out, stats);
  stats.boundary_voxels = out.boundary_count();
  stats.internal_voxels = out.internal_count();
  stats.parts = out.part_count();
  if (stats_out) *stats_out = stats;
  return {};
}

// Where the hull's surface crosses the edge from an internal vertex a to a
// vertex b that is not (fraction of the way from a to b). Fast path (outside
// policy): only the cameras that reject b can end the inside run, and along a
// 1-voxel edge each camera's silhouette is crossed once, so each of them is
// bisected on its own in the image, between the two vertices' sub-pixel
// projections (a voxel edge projects to a few pixels, on which projection and
// lens distortion are linear to well under a pixel); the crossing is the
// first camera's. Otherwise (abstain policy, huge images) the 3-D point is
// bisected against every camera.
double Carver::edge_crossing(long va, long vb, const Eigen::Vector3d& a, const Eigen::Vector3d& b,
                             std::span<const ConstMaskView> masks, std::uint32_t enabled) const {
  const int steps = config_.surface_steps;
  bool fast = config_.out_of_image == OutOfImagePolicy::kOutside;
  for (int c = 0; c < camera_count() && fast; ++c)
    if (enabled & (1u << c))
      fast = tables_[c].subpixel[static_cast<std::size_t>(va)][0] != kNoSubpixel &&
             tables_[c].subpixel[static_cast<std::size_t>(vb)][0] != kNoSubpixel;
  if (!fast) {
    double lo = 0, hi = 1;
    for (int s = 0; s < steps; ++s) {
      const double mid = 0.5 * (lo + hi);
      if (point_internal(a + mid * (b - a), masks, enabled)) lo = mid; else hi = mid;
    }
    return 0.5 * (lo + hi);
  }
  double best_lo = 0, best_hi = 1;
  for (int c = 0; c < camera_count(); ++c) {
    if (!(enabled & (1u << c))) continue;
    const CameraTable& t = tables_[c];
    const std::int32_t pix_b = t.pixel[static_cast<std::size_t>(vb)];
    if (pix_b >= 0 && is_foreground(masks[c].data[pix_b])) continue;  // b is inside this silhouette
    const auto& sa = t.subpixel[static_cast<std::size_t>(va)];
    const auto& sb = t.subpixel[static_cast<std::size_t>(vb)];
    const double ax = sa[0], ay = sa[1], dx = sb[0] - ax, dy = sb[1] - ay;
    const std::uint8_t* mask = masks[c].data;
    auto inside_at = [&](double f) {
      const double x = (ax + f * dx) / kSubpixel, y = (ay + f * dy) / kSubpixel;
      const double u = std::round(x), w = std::round(y);
      if (u < 0 || w < 0 || u >= t.width || w >= t.height) return false;
      return is_foreground(mask[static_cast<std::size_t>(w) * t.width + static_cast<std::size_t>(u)]);
    };
    // A camera whose silhouette still holds at the best crossing so far
    // leaves later: it cannot end the inside run first.
    if (best_hi < 1 && inside_at(best_hi)) continue;
    double lo = 0, hi = best_hi;
    for (int s = 0; s < steps; ++s) {
      const double mid = 0.5 * (lo + hi);
      if (inside_at(mid)) lo = mid; else hi = mid;
    }
    best_lo = lo;
    best_hi = hi;
  }
  return 0.5 * (best_lo + best_hi);
}

// Each boundary voxel's point: of the crossings of its mixed edges (each
// bisected surface_steps times), the one nearest their mean. The mean itself
// (surface nets) lies on a plane but cuts inside a curved surface: on a
// 5 cm sphere at 35 mm it sat 5.6 mm inside (the crossing: 1.8 mm), and the
// fit's floor was 0.3-0.4 mm worse with it (docs/fitting.md). The vertex
// states come from this frame's cache (every output voxel's 8 vertices were
// evaluated).
void Carver::surface_points(std::span<const ConstMaskView> masks, std::uint32_t enabled, VoxelSet& out,
                            CarveStats& stats) {
  // The 12 edges as vertex-bit pairs (bit dx + 2 dy + 4 dz).
  static constexpr std::uint8_t kEdges[12][2] = {{0, 1}, {2, 3}, {4, 5}, {6, 7}, {0, 2}, {1, 3},
                                                 {4, 6}, {5, 7}, {0, 4}, {1, 5}, {2, 6}, {3, 7}};
  auto indices = out.indices();
  auto kinds = out.kinds();
  auto centers = out.centers();
  std::span<Eigen::Vector3f> points = out.mutable_points();
  long edges = 0;
  for (std::size_t i = 0; i < out.size(); ++i) {
    points[i] = centers[i];
    if (kinds[i] != VoxelSet::kBoundaryVoxel) continue;
    const GridIndex g = indices[i];
    const std::uint8_t m = voxel_mask(g.x, g.y, g.z);
    const Eigen::Vector3d corner0 = origin_ + voxel_ * Eigen::Vector3d(g.x, g.y, g.z);
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    Eigen::Vector3d crossing[12];
    int n = 0;
    for (const auto& e : kEdges) {
      const bool in_a = (m >> e[0]) & 1u, in_b = (m >> e[1]) & 1u;
      if (in_a == in_b) continue;
      const int a = in_a ? e[0] : e[1], b = in_a ? e[1] : e[0];
      const Eigen::Vector3d pa = corner0 + voxel_ * Eigen::Vector3d(a & 1, (a >> 1) & 1, (a >> 2) & 1);
      const Eigen::Vector3d pb = corner0 + voxel_ * Eigen::Vector3d(b & 1, (b >> 1) & 1, (b >> 2) & 1);
      const long va = vertex_index(g.x + (a & 1), g.y + ((a >> 1) & 1), g.z + ((a >> 2) & 1));
      const long vb = vertex_index(g.x + (b & 1), g.y + ((b >> 1) & 1), g.z + ((b >> 2) & 1));
      crossing[n] = pa + edge_crossing(va, vb, pa, pb, masks, enabled) * (pb - pa);
      sum += crossing[n];
      ++n;
    }
    edges += n;
    if (n == 0) continue;
    const Eigen::Vector3d mean = sum / n;
    int best = 0;
    for (int k = 1; k < n; ++k)
      if ((crossing[k] - mean).squaredNorm() < (crossing[best] - mean).squaredNorm()) best = k;
    points[i] = crossing[best].cast<float>();
  }
  stats.surface_edges = edges;
  out.set_has_surface_points(true);
}

bool Carver::point_internal(const Eigen::Vector3d& p, std::span<const ConstMaskView> masks, std::uint32_t enabled) const {
  int views = 0;
  const bool abstain = config_.out_of_image == OutOfImagePolicy::kAbstain;
  for (int c = 0; c < camera_count() && c < static_cast<int>(masks.size()); ++c) {
    if (!(enabled & (1u << c))) continue;
    Eigen::Vector2d px;
    const Camera& cam = cameras_[c];
    bool seen = cam.project(p, px) && px.allFinite();
    double u = 0, w = 0;
    if (seen) {
      u = std::round(px.x());
      w = std::round(px.y());
      seen = u >= 0 && w >= 0 && u < cam.intrinsics.width && w < cam.intrinsics.height;
    }
    if (!seen) {
      if (!abstain) return false;
      continue;
    }
    ++views;
    if (!is_foreground(masks[c].row(static_cast<int>(w))[static_cast<int>(u)])) return false;
  }
  return abstain ? views >= config_.min_views : true;
}

}  // namespace hullcap
