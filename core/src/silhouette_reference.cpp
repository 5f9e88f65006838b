// The silhouette classification and post-processing as first written
// (before the row kernels of silhouette.cpp, 2026-12-12), kept unchanged as
// the reference that tests/core/test_silhouette_reference.cpp compares
// classify() and MaskPostProcessor::apply() with, bit for bit (mask,
// statistics, adapted means), and that `hullcap bench` times side by side.
// Same model state as classify(); the two may be interleaved.
#include "hullcap/core/silhouette.hpp"

#include "local_util.hpp"

#include <algorithm>
#include <cstring>
#include <string>

namespace hullcap {

namespace {
constexpr const char* kSource = "silhouette";
using detail::load64;
}  // namespace

// The post-processing as first written (run-length union-find with find()
// on every use), the reference for MaskPostProcessor::apply().
void MaskPostProcessor::apply_reference(MaskView mask, int min_blob_area, int max_hole_area, SilhouetteStats& stats,
                                        std::uint8_t speck_value) {
  mask_ = mask;
  const int w = width_, h = height_;
  const std::size_t half = runs_.size() / 2;
  std::int32_t* fg_start = row_start_.data();
  std::int32_t* bg_start = row_start_.data() + (h + 1);
  Run* fg = runs_.data();
  Run* bg = runs_.data() + half;

  // 1. Foreground runs, scanning 8 bytes at a time through uniform stretches.
  int n = 0;
  for (int y = 0; y < h; ++y) {
    fg_start[y] = n;
    const std::uint8_t* row = mask.row(y);
    int x = 0;
    while (x < w) {
      // Skip background.
      while (x + 8 <= w && load64(row + x) == 0) x += 8;
      while (x < w && row[x] == 0) ++x;
      if (x >= w) break;
      const int x0 = x;
      while (x + 8 <= w && load64(row + x) == ~std::uint64_t{0}) x += 8;
      while (x < w && row[x] != 0) ++x;
      fg[n] = Run{x0, x, y, n};
      ++n;
    }
  }
  fg_start[h] = n;
  const int fg_runs = n;

  auto connect = [&](Run* runs, const std::int32_t* start, bool eight, std::int32_t base) {
    for (int y = 1; y < h; ++y) {
      int a = start[y - 1], a_end = start[y];
      int b = start[y], b_end = start[y + 1];
      const int d = eight ? 1 : 0;
      while (a < a_end && b < b_end) {
        const Run& ra = runs[a];
        const Run& rb = runs[b];
        if (ra.x0 < rb.x1 + d && rb.x0 < ra.x1 + d) unite(base + a, base + b);
        // Advance the run that ends first.
        if (ra.x1 < rb.x1) ++a; else ++b;
      }
    }
  };

  // 2. Specks: 8-connected foreground components smaller than min_blob_area.
  int raw = 0;
  for (int i = 0; i < fg_runs; ++i) raw += fg[i].x1 - fg[i].x0;
  stats.raw_foreground = raw;
  if (min_blob_area > 1 && fg_runs > 0) {
    connect(fg, fg_start, true, 0);
    for (int i = 0; i < fg_runs; ++i) area_[i] = 0;
    for (int i = 0; i < fg_runs; ++i) area_[find(i)] += fg[i].x1 - fg[i].x0;
    int removed = 0;
    for (int i = 0; i < fg_runs; ++i) {
      const int r = find(i);
      if (area_[r] < min_blob_area) {
        std::memset(mask.row(fg[i].y) + fg[i].x0, speck_value, static_cast<std::size_t>(fg[i].x1 - fg[i].x0));
        if (r == i) ++removed;
        fg[i].x1 = fg[i].x0;  // empty: dropped from the background pass
      }
    }
    stats.specks_removed = removed;
  }

  // 3. Holes: 4-connected background components that do not touch the
  // border, up to max_hole_area. Background runs are the gaps of the rows.
  int m = 0;
  for (int y = 0; y < h; ++y) {
    bg_start[y] = m;
    int x = 0;
    for (int i = fg_start[y]; i < fg_start[y + 1]; ++i) {
      if (fg[i].x1 == fg[i].x0) continue;  // removed speck
      if (fg[i].x0 > x) {
        bg[m] = Run{x, fg[i].x0, y, static_cast<std::int32_t>(half) + m};
        ++m;
      }
      x = fg[i].x1;
    }
    if (x < w) {
      bg[m] = Run{x, w, y, static_cast<std::int32_t>(half) + m};
      ++m;
    }
  }
  bg_start[h] = m;
  stats.holes_filled = 0;
  if (max_hole_area > 0 && m > 0) {
    const std::int32_t base = static_cast<std::int32_t>(half);
    connect(bg, bg_start, false, base);
    for (int i = 0; i < m; ++i) {
      area_[base + i] = 0;
      touches_border_[base + i] = 0;
    }
    for (int i = 0; i < m; ++i) {
      const int r = find(base + i);
      area_[r] += bg[i].x1 - bg[i].x0;
      if (bg[i].y == 0 || bg[i].y == h - 1 || bg[i].x0 == 0 || bg[i].x1 == w) touches_border_[r] = 1;
    }
    for (int i = 0; i < m; ++i) {
      const int r = find(base + i);
      if (!touches_border_[r] && area_[r] <= max_hole_area) {
        std::memset(mask.row(bg[i].y) + bg[i].x0, kFilledHole, static_cast<std::size_t>(bg[i].x1 - bg[i].x0));
        if (r == base + i) ++stats.holes_filled;
      }
    }
  }

  // 4. Final statistics from the mask's runs (foreground minus specks plus holes).
  int area = 0;
  stats.x0 = w;
  stats.y0 = h;
  stats.x1 = -1;
  stats.y1 = -1;
  for (int i = 0; i < fg_runs; ++i) {
    if (fg[i].x1 == fg[i].x0) continue;
    area += fg[i].x1 - fg[i].x0;
    stats.x0 = std::min(stats.x0, fg[i].x0);
    stats.x1 = std::max(stats.x1, fg[i].x1 - 1);
    stats.y0 = std::min(stats.y0, fg[i].y);
    stats.y1 = std::max(stats.y1, fg[i].y);
  }
  if (max_hole_area > 0) {
    const std::int32_t base = static_cast<std::int32_t>(half);
    for (int i = 0; i < m; ++i) {
      const int r = find(base + i);
      if (!touches_border_[r] && area_[r] <= max_hole_area) area += bg[i].x1 - bg[i].x0;
    }
  }
  stats.foreground_pixels = area;
}

Status BackgroundModel::classify_reference(const YuyvView& frame, MaskView mask, SilhouetteStats* stats_out) {
  if (auto st = check_frame(frame); !st) return st;
  if (!ready_) return make_error(kSource, "classify", "background not learned (call learn() and finish_learning())");
  if (mask.data == nullptr || mask.width != width_ || mask.height != height_ || mask.stride < width_)
    return make_error(kSource, "classify", "mask size " + std::to_string(mask.width) + "x" + std::to_string(mask.height) +
                                               " differs from the frame's " + std::to_string(width_) + "x" +
                                               std::to_string(height_));
  SilhouetteStats stats;
  const int n = 2 * width_;
  const int pairs = width_ / 2;
  const ShadowRule rule = config_.shadow_rule;
  int shadow_count = 0;
  std::uint8_t* flags = flags_.data();
  const std::uint16_t ash = alpha_shadow_q4_;
  const std::uint16_t lf = luma_factor_q4_ ? luma_factor_q4_ : 1;
  const std::uint32_t big_mask = luma_factor_q4_ ? 1u : 0u;
  const std::uint8_t attribute = luma_factor_q4_ && config_.pair_luma_attribution ? 1u : 0u;

  for (int y = 0; y < height_; ++y) {
    const std::uint8_t* __restrict p = frame.row(y);
    const std::size_t off = static_cast<std::size_t>(y) * n;
    const std::uint16_t* __restrict mu = mean_q8_.data() + off;
    const std::uint8_t* __restrict t = thr_q2_.data() + off;
    // Pass 1 (16-bit lanes; vectorizes): per YUYV byte, bit0 = (1) fails
    // with T, bit1 = darker than the mean, bit2 = fails with alpha_shadow * T,
    // bit3 = fails with luma_only_factor * T. Differences compared in Q2.
    for (int i = 0; i < n; ++i) {
      const std::uint16_t pq = static_cast<std::uint16_t>(p[i] << 8);
      const std::uint16_t m = mu[i];
      const std::uint16_t hi = pq > m ? pq : m, lo = pq > m ? m : pq;
      const std::uint16_t d = static_cast<std::uint16_t>(static_cast<std::uint16_t>(hi - lo) >> 6);  // Q2
      const std::uint16_t ti = t[i];
      const std::uint16_t d16 = static_cast<std::uint16_t>(d << 4);
      flags[i] = static_cast<std::uint8_t>((d >= ti) | ((pq < m) << 1) | ((d16 >= static_cast<std::uint16_t>(ti * ash)) << 2) |
                                           ((d16 >= static_cast<std::uint16_t>(ti * lf)) << 3));
    }
    // Pass 2: per pixel pair, the paper's rule (byte lanes; vectorizes).
    std::uint8_t* __restrict mrow = mask.row(y);
    std::uint8_t* __restrict cand = cand_.data();
    const std::uint8_t* __restrict fl = flags;
    const std::uint8_t bigm = static_cast<std::uint8_t>(big_mask ? 8u : 0u);
    std::uint8_t candidates = 0;
    for (int j = 0; j < pairs; ++j) {
      const std::uint8_t y0 = fl[4 * j], u = fl[4 * j + 1], y1 = fl[4 * j + 2], v = fl[4 * j + 3];
      const std::uint8_t big0 = (y0 & bigm) ? 1u : 0u, big1 = (y1 & bigm) ? 1u : 0u;
      // pair_luma_attribution: a Y that fails by less than the luma factor
      // beside one that fails by more counts as passing.
      const std::uint8_t weak0 = static_cast<std::uint8_t>(attribute & big1 & (big0 ^ 1u));
      const std::uint8_t weak1 = static_cast<std::uint8_t>(attribute & big0 & (big1 ^ 1u));
      const std::uint8_t fy0 = static_cast<std::uint8_t>(y0 & 1u & (weak0 ^ 1u)), fu = u & 1u;
      const std::uint8_t fy1 = static_cast<std::uint8_t>(y1 & 1u & (weak1 ^ 1u)), fv = v & 1u;
      const std::uint8_t uv_any = fu | fv;
      // 4:2:2: the pair shares U and V. When only one pixel's Y fails, a
      // chroma difference is that pixel's (the camera averaged it in), so the
      // other, whose Y matches the background, is not made foreground by it.
      const std::uint8_t uv_both = fu & fv;
      const std::uint8_t fg0 = static_cast<std::uint8_t>((uv_both & (fy0 | (fy1 ^ 1u))) | (fy0 & uv_any) | big0);
      const std::uint8_t fg1 = static_cast<std::uint8_t>((uv_both & (fy1 | (fy0 ^ 1u))) | (fy1 & uv_any) | big1);
      mrow[2 * j] = static_cast<std::uint8_t>(0u - fg0);
      mrow[2 * j + 1] = static_cast<std::uint8_t>(0u - fg1);
      const std::uint8_t c = static_cast<std::uint8_t>((fg0 & (y0 >> 1)) | (fg1 & (y1 >> 1))) & 1u;
      cand[j] = c;
      candidates |= c;
    }
    std::uint8_t* sh = shadow_.data() + static_cast<std::size_t>(y) * width_;
    if (shadow_rows_[y]) {
      std::memset(sh, 0, static_cast<std::size_t>(width_));
      shadow_rows_[y] = 0;
    }
    if (rule == ShadowRule::kOff || !(candidates & 1u)) continue;
    // Shadow test on the foreground pixels that are darker than expected
    // (skipping 8 pairs at a time where there is none).
    for (int j = 0; j < pairs; ++j) {
      if ((j & 7) == 0 && j + 8 <= pairs && load64(cand + j) == 0) {
        j += 7;
        continue;
      }
      if (!cand[j]) continue;
      std::uint32_t w;
      std::memcpy(&w, flags + 4 * j, 4);
      const bool dark0 = mrow[2 * j] && (w & 2u);
      const bool dark1 = mrow[2 * j + 1] && (w & (2u << 16));
      if (!dark0 && !dark1) continue;
      const std::uint8_t* pp = p + 4 * j;
      const std::uint16_t* mp = mu + 4 * j;
      const std::uint8_t* tp = t + 4 * j;
      // Paper: similar colour = U and V within alpha_shadow * T.
      const bool chroma_close = !(w & (4u << 8)) && !(w & (4u << 24));
      for (int k = 0; k < 2; ++k) {
        if (!(k == 0 ? dark0 : dark1)) continue;
        const int yi = 2 * k;
        bool shadow = false;
        if (chroma_close && !(w & (4u << (8 * yi)))) shadow = true;  // T_s test on Y passes
        if (!shadow && rule == ShadowRule::kChromatic) {
          // Darkening by r = (pY - 16) / (muY - 16): each chroma offset must
          // lie between r (mu_c - 128) and mu_c - 128. Q8, 64-bit products.
          const std::int64_t a = static_cast<std::int64_t>(pp[yi]) - 16;         // levels
          const std::int64_t b = static_cast<std::int64_t>(mp[yi]) - 16 * 256;   // Q8
          if (a >= 0 && b > 0 && a * 65536 >= static_cast<std::int64_t>(min_ratio_q8_) * b &&
              a * 65536 <= static_cast<std::int64_t>(max_ratio_q8_) * b) {
            bool ok = true;
            for (int c : {1, 3}) {
              const std::int64_t pc = (static_cast<std::int64_t>(pp[c]) - 128) * 256;  // Q8
              const std::int64_t mc = static_cast<std::int64_t>(mp[c]) - 128 * 256;    // Q8
              const std::int64_t darkened = (a * 256 * mc) / b;                        // r (mu_c - 128), Q8
              const std::int64_t lo = std::min(darkened, mc), hi = std::max(darkened, mc);
              const std::int64_t dev = pc < lo ? lo - pc : (pc > hi ? pc - hi : 0);
              const std::int64_t tol = static_cast<std::int64_t>(tp[c]) * 64;  // T_c, Q8
              if (dev >= tol + slack_q8_) ok = false;
            }
            shadow = ok;
          }
        }
        if (shadow && !shadow_region_[static_cast<std::size_t>(y) * width_ + 2 * j + k]) shadow = false;  // no shadow here
        if (shadow) {
          mrow[2 * j + k] = kBackground;
          sh[2 * j + k] = 1;
          shadow_rows_[y] = 1;
          ++shadow_count;
        }
      }
    }
  }
  stats.shadow_pixels = shadow_count;

  if (config_.min_blob_area > 1 || config_.max_hole_area > 0) {
    post_.apply_reference(mask, config_.min_blob_area, config_.max_hole_area, stats, kDoubtful);
  } else {
    SilhouetteStats tmp;
    post_.apply_reference(mask, 0, 0, tmp);  // statistics only
    stats.foreground_pixels = tmp.foreground_pixels;
    stats.raw_foreground = tmp.raw_foreground;
    stats.x0 = tmp.x0, stats.y0 = tmp.y0, stats.x1 = tmp.x1, stats.y1 = tmp.y1;
  }

  // Adaptive update of the background pixels (not shadows, not foreground).
  if (config_.adapt && alpha_q16_ > 0) {
    std::uint8_t* __restrict upd = update_.data();
    const std::int32_t a = alpha_q16_;
    const int k = update_interval_;
    for (int y = static_cast<int>(frame_counter_ % static_cast<std::uint32_t>(k)); y < height_; y += k) {
      const std::uint8_t* m = mask.row(y);
      const std::uint8_t* sh = shadow_.data() + static_cast<std::size_t>(y) * width_;
      const bool any_shadow = shadow_rows_[y] != 0;
      // Per pair: 0xFF for the bytes to update (Y of a background pixel, U
      // and V when both pixels of the pair are background).
      for (int j = 0; j < pairs; ++j) {
        std::uint16_t mm, ss = 0;
        std::memcpy(&mm, m + 2 * j, 2);
        if (any_shadow) std::memcpy(&ss, sh + 2 * j, 2);
        const std::uint32_t busy = static_cast<std::uint32_t>(mm | static_cast<std::uint16_t>(ss * 0xFF));
        const std::uint32_t b0 = (busy & 0xFEu) ? 0u : 0xFFu, b1 = (busy & 0xFE00u) ? 0u : 0xFFu;  // kDoubtful: background
        const std::uint32_t both = b0 & b1;
        const std::uint32_t word = b0 | both << 8 | b1 << 16 | both << 24;
        std::memcpy(upd + 4 * j, &word, 4);
      }
      const std::uint8_t* __restrict p = frame.row(y);
      std::uint16_t* __restrict mu = mean_q8_.data() + static_cast<std::size_t>(y) * n;
      for (int i = 0; i < n; ++i) {
        const std::int32_t d = (static_cast<std::int32_t>(p[i]) << 8) - static_cast<std::int32_t>(mu[i]);
        const std::int32_t step = (d * a + (1 << 15)) >> 16;
        const std::int32_t next = static_cast<std::int32_t>(mu[i]) + (step & -static_cast<std::int32_t>(upd[i] & 1u));
        mu[i] = static_cast<std::uint16_t>(next);
      }
    }
  }
  mark_doubtful_shadows(mask);
  ++frame_counter_;
  if (stats_out) *stats_out = stats;
  return {};
}

}  // namespace hullcap
