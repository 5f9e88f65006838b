// Per-pixel YUV background model and silhouette post-processing
// (silhouette.hpp; paper section 3.2).
#include "hullcap/core/silhouette.hpp"

#include "local_util.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>

namespace hullcap {

namespace {

constexpr const char* kSource = "silhouette";

using detail::load64;
using detail::num;

}  // namespace

// ---------------------------------------------------------------------------
// Post-processing: run-length connected components.

Status MaskPostProcessor::init(int width, int height) {
  if (width <= 0 || height <= 0) return make_error(kSource, "post-processing", "image size must be positive");
  width_ = width;
  height_ = height;
  // Worst case: alternating pixels, (width / 2 + 1) runs per row, for the
  // foreground and for the background labelling (two halves of runs_).
  const std::size_t per_row = static_cast<std::size_t>(width) / 2 + 2;
  runs_.assign(2 * per_row * static_cast<std::size_t>(height), Run{});
  area_.assign(runs_.size(), 0);
  touches_border_.assign(runs_.size(), 0);
  row_start_.assign(2 * (static_cast<std::size_t>(height) + 1), 0);
  return {};
}

int MaskPostProcessor::find(int i) {
  while (runs_[i].parent != i) {
    runs_[i].parent = runs_[runs_[i].parent].parent;  // path halving
    i = runs_[i].parent;
  }
  return i;
}

void MaskPostProcessor::unite(int a, int b) {
  a = find(a);
  b = find(b);
  if (a == b) return;
  if (a < b) std::swap(a, b);
  runs_[a].parent = b;  // the smaller index is the root: deterministic
}

void MaskPostProcessor::apply(MaskView mask, int min_blob_area, int max_hole_area, SilhouetteStats& stats) {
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
        std::memset(mask.row(fg[i].y) + fg[i].x0, kBackground, static_cast<std::size_t>(fg[i].x1 - fg[i].x0));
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
        std::memset(mask.row(bg[i].y) + bg[i].x0, kForeground, static_cast<std::size_t>(bg[i].x1 - bg[i].x0));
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

// ---------------------------------------------------------------------------
// Background model.

Status BackgroundModel::init(int width, int height, const BackgroundConfig& config) {
  ready_ = false;
  learned_ = 0;
  if (width <= 0 || height <= 0 || width % 2 != 0)
    return make_error(kSource, "size", "frame size " + std::to_string(width) + "x" + std::to_string(height) +
                                           " invalid (YUYV needs a positive, even width)");
  if (width > 8192 || height > 8192) return make_error(kSource, "size", "frame larger than 8192 x 8192");
  if (!(config.alpha_tol > 0 && config.alpha_tol <= 4))
    return make_error(kSource, "alpha_tol", "must be in (0, 4], got " + num(config.alpha_tol));
  if (!(config.alpha_shadow >= 1 && config.alpha_shadow <= 8))
    return make_error(kSource, "alpha_shadow", "must be in [1, 8], got " + num(config.alpha_shadow));
  if (!(config.adaptation_alpha >= 0 && config.adaptation_alpha <= 0.5))
    return make_error(kSource, "adaptation_alpha", "must be in [0, 0.5], got " + num(config.adaptation_alpha));
  if (config.learning_frames < 1 || config.learning_frames > 65535)
    return make_error(kSource, "learning_frames", "must be in [1, 65535], got " + std::to_string(config.learning_frames));
  if (!(config.min_threshold >= 0 && config.min_threshold <= 64))
    return make_error(kSource, "min_threshold", "must be in [0, 64] levels, got " + num(config.min_threshold));
  if (!(config.shadow_min_ratio >= 0 && config.shadow_min_ratio < 1))
    return make_error(kSource, "shadow_min_ratio", "must be in [0, 1), got " + num(config.shadow_min_ratio));
  if (!(config.shadow_max_ratio > config.shadow_min_ratio && config.shadow_max_ratio <= 1))
    return make_error(kSource, "shadow_max_ratio", "must be in (shadow_min_ratio, 1], got " + num(config.shadow_max_ratio));
  if (!(config.shadow_chroma_slack >= 0 && config.shadow_chroma_slack <= 64))
    return make_error(kSource, "shadow_chroma_slack", "must be in [0, 64] levels, got " + num(config.shadow_chroma_slack));
  if (!(config.luma_only_factor == 0 || (config.luma_only_factor >= 1 && config.luma_only_factor <= 8)))
    return make_error(kSource, "luma_only_factor", "must be 0 (off) or in [1, 8], got " + num(config.luma_only_factor));
  if (config.update_interval < 1 || config.update_interval > 16)
    return make_error(kSource, "update_interval", "must be in [1, 16], got " + std::to_string(config.update_interval));
  if (config.min_blob_area < 0 || config.max_hole_area < 0)
    return make_error(kSource, "post-processing", "areas must not be negative");
  config_ = config;
  width_ = width;
  height_ = height;
  const std::size_t bytes = static_cast<std::size_t>(width) * height * 2;
  mean_q8_.assign(bytes, 0);
  cand_.assign(static_cast<std::size_t>(width) / 2 + 8, 0);
  frame_counter_ = 0;
  thr_q2_.assign(bytes, 0);
  sum_.assign(bytes, 0);
  min_.assign(bytes, 255);
  max_.assign(bytes, 0);
  flags_.assign(static_cast<std::size_t>(width) * 2, 0);
  shadow_.assign(static_cast<std::size_t>(width) * height, 0);
  shadow_rows_.assign(static_cast<std::size_t>(height), 0);
  alpha_shadow_q4_ = static_cast<std::uint16_t>(std::lround(config.alpha_shadow * 16.0));
  luma_factor_q4_ = static_cast<std::uint16_t>(std::lround(config.luma_only_factor * 16.0));
  update_.assign(static_cast<std::size_t>(width) * 2, 0);
  // Per-update alpha for an update every update_interval frames (the
  // interval shrinks until that alpha stays <= 0.5, the fixed-point limit).
  update_interval_ = config.update_interval;
  while (update_interval_ > 1 && 1.0 - std::pow(1.0 - config.adaptation_alpha, update_interval_) > 0.5) --update_interval_;
  alpha_q16_ = static_cast<std::int32_t>(
      std::lround((1.0 - std::pow(1.0 - config.adaptation_alpha, update_interval_)) * 65536.0));
  alpha_q16_ = std::min(alpha_q16_, 32767);
  min_ratio_q8_ = static_cast<std::int32_t>(std::lround(config.shadow_min_ratio * 256.0));
  max_ratio_q8_ = static_cast<std::int32_t>(std::lround(config.shadow_max_ratio * 256.0));
  slack_q8_ = static_cast<std::int32_t>(std::lround(config.shadow_chroma_slack * 256.0));
  return post_.init(width, height);
}

Status BackgroundModel::check_format(std::string_view fourcc, int width, int height, int expected_width,
                                     int expected_height) {
  if (fourcc != "YUYV")
    return make_error(kSource, "format", "pixel format " + std::string(fourcc) + " not supported (need YUYV)");
  if (width != expected_width || height != expected_height)
    return make_error(kSource, "format",
                      "frame size " + std::to_string(width) + "x" + std::to_string(height) + " differs from the model's " +
                          std::to_string(expected_width) + "x" + std::to_string(expected_height));
  return {};
}

Status BackgroundModel::check_frame(const YuyvView& frame) const {
  if (width_ == 0) return make_error(kSource, "frame", "background model not initialised");
  if (frame.data == nullptr) return make_error(kSource, "frame", "no frame data");
  if (frame.width != width_ || frame.height != height_)
    return make_error(kSource, "frame",
                      "frame size " + std::to_string(frame.width) + "x" + std::to_string(frame.height) +
                          " differs from the model's " + std::to_string(width_) + "x" + std::to_string(height_));
  if (frame.stride_bytes < 2 * static_cast<std::ptrdiff_t>(width_))
    return make_error(kSource, "frame", "row stride " + std::to_string(frame.stride_bytes) +
                                            " bytes is less than 2 * width (not YUYV 4:2:2)");
  return {};
}

void BackgroundModel::begin_learning() {
  learned_ = 0;
  ready_ = false;
  std::fill(sum_.begin(), sum_.end(), 0u);
  std::fill(min_.begin(), min_.end(), std::uint8_t{255});
  std::fill(max_.begin(), max_.end(), std::uint8_t{0});
}

Status BackgroundModel::learn(const YuyvView& frame) {
  if (auto st = check_frame(frame); !st) return st;
  if (learned_ >= 65535) return make_error(kSource, "learn", "more than 65535 learning frames");
  const int n = 2 * width_;
  for (int y = 0; y < height_; ++y) {
    const std::uint8_t* p = frame.row(y);
    const std::size_t off = static_cast<std::size_t>(y) * n;
    std::uint32_t* s = sum_.data() + off;
    std::uint8_t* lo = min_.data() + off;
    std::uint8_t* hi = max_.data() + off;
    for (int i = 0; i < n; ++i) {
      s[i] += p[i];
      lo[i] = std::min(lo[i], p[i]);
      hi[i] = std::max(hi[i], p[i]);
    }
  }
  ++learned_;
  ready_ = false;
  return {};
}

Status BackgroundModel::finish_learning() {
  if (learned_ == 0) return make_error(kSource, "learn", "no empty-scene frame learned");
  const std::uint32_t nframes = static_cast<std::uint32_t>(learned_);
  const double floor_q8 = config_.min_threshold * 256.0;
  for (std::size_t i = 0; i < sum_.size(); ++i) {
    const std::uint32_t mu = (sum_[i] * 256u + nframes / 2) / nframes;  // Q8
    const std::int32_t up = static_cast<std::int32_t>(max_[i]) * 256 - static_cast<std::int32_t>(mu);
    const std::int32_t down = static_cast<std::int32_t>(mu) - static_cast<std::int32_t>(min_[i]) * 256;
    double t = config_.alpha_tol * std::max(up, down);
    t = std::max(t, floor_q8);
    mean_q8_[i] = static_cast<std::uint16_t>(std::min<std::uint32_t>(mu, 65535u));
    thr_q2_[i] = static_cast<std::uint8_t>(std::min(255.0, std::round(t / 64.0)));  // Q8 -> Q2
  }
  ready_ = true;
  return {};
}

Status BackgroundModel::classify(const YuyvView& frame, MaskView mask, SilhouetteStats* stats_out) {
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
      const std::uint8_t fy0 = y0 & 1u, fu = u & 1u, fy1 = y1 & 1u, fv = v & 1u;
      const std::uint8_t uv_any = fu | fv;
      const std::uint8_t big0 = (y0 & bigm) ? 1u : 0u, big1 = (y1 & bigm) ? 1u : 0u;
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
    post_.apply(mask, config_.min_blob_area, config_.max_hole_area, stats);
  } else {
    SilhouetteStats tmp;
    post_.apply(mask, 0, 0, tmp);  // statistics only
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
        const std::uint32_t b0 = (busy & 0xFFu) ? 0u : 0xFFu, b1 = (busy & 0xFF00u) ? 0u : 0xFFu;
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
  ++frame_counter_;
  if (stats_out) *stats_out = stats;
  return {};
}

}  // namespace hullcap
