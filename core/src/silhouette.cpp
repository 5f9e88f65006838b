// Per-pixel YUV background model and silhouette post-processing
// (silhouette.hpp; paper section 3.2).
#include "hullcap/core/silhouette.hpp"

#include "local_util.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>

namespace hullcap {

namespace {

constexpr const char* kSource = "silhouette";

using detail::load64;
using detail::num;

static_assert(std::endian::native == std::endian::little,
              "the row kernels read YUYV pairs and write mask pairs as little-endian words");

#if defined(__GNUC__)
#define HULLCAP_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define HULLCAP_ALWAYS_INLINE inline
#endif

// floor(|256 p - mu| / 64): the difference of test (1) in Q2, as it is
// compared with T_c (Q2).
inline std::uint16_t q2_diff(std::uint8_t p, std::uint16_t mu) {
  const std::uint16_t pq = static_cast<std::uint16_t>(p << 8);
  return static_cast<std::uint16_t>(static_cast<std::uint16_t>(pq > mu ? pq - mu : mu - pq) >> 6);
}

// One row of the classification, branch-free so that the compiler
// vectorizes its three loops (SSE2 / AVX2 / AVX-512 on x86, NEON on aarch64):
// 1. per YUYV byte, 16-bit lanes: bit0 = test (1) fails (d >= T), bit1 = it
//    fails by the luma-only factor (16 d >= lf T; lf in Q4), bit2 = darker
//    than the mean;
// 2. per pixel pair, one 32-bit word Y0 U Y1 V of those flags, in place: the
//    paper's rule with the 4:2:2 attribution computed for both pixels at
//    once (Y0's result in byte 0, Y1's in byte 2): 0, 0xFF, or 0xFE for a
//    foreground pixel darker than the mean when dark_mask is set (a shadow
//    candidate; classify() resolves those to 0 or 0xFF);
// 3. the low byte of each 16-bit word to the mask row (one pack).
// Returns 0 when no pixel of the row is foreground, else bit 0 or 16 set,
// and bit 1 or 17 when some pixel is a shadow candidate.
template <bool kUnsignedMinMax>
HULLCAP_ALWAYS_INLINE std::uint32_t classify_row_impl(const std::uint8_t* __restrict p, const std::uint16_t* __restrict mu,
                                                      const std::uint8_t* __restrict t, std::uint8_t* __restrict flags,
                                                      std::uint8_t* __restrict mrow, int n, std::int16_t lf,
                                                      std::uint32_t big_mask, std::uint32_t weak_mask,
                                                      std::uint32_t dark_mask) {
  for (int i = 0; i < n; ++i) {
    // |256 p - mu|: with unsigned 16-bit min/max where the instruction set
    // has them (AVX2, AVX-512, NEON), else with signed ones on values offset
    // by 2^15 (same order, same difference; SSE2 has only signed min/max).
    std::uint16_t diff;
    bool darker;
    if constexpr (kUnsignedMinMax) {
      const std::uint16_t pq = static_cast<std::uint16_t>(p[i] << 8), m = mu[i];
      diff = static_cast<std::uint16_t>(std::max(pq, m) - std::min(pq, m));
      darker = pq < m;
    } else {
      const std::int16_t a = static_cast<std::int16_t>(static_cast<std::uint16_t>((p[i] ^ 0x80u) << 8));
      const std::int16_t b = static_cast<std::int16_t>(mu[i] ^ 0x8000u);
      const std::int16_t hi = std::max(a, b), lo = std::min(a, b);
      diff = static_cast<std::uint16_t>(static_cast<std::uint16_t>(hi) - static_cast<std::uint16_t>(lo));
      darker = b > a;
    }
    const std::int16_t d = static_cast<std::int16_t>(diff >> 6);  // Q2, <= 1023
    const std::int16_t ti = t[i];
    const std::int16_t big_t = static_cast<std::int16_t>(ti * lf);  // <= 255 * 128
    const std::int16_t d16 = static_cast<std::int16_t>(d * 16);     // <= 16368
    // bit0: (1) fails; bit1: fails by the luma factor; bit2: darker than the mean.
    flags[i] = static_cast<std::uint8_t>((d >= ti ? 1 : 0) | (d16 >= big_t ? 2 : 0) | (darker ? 4 : 0));
  }
  // Per pair, in place: the mask value of Y0 in byte 0 and of Y1 in byte 2.
  std::uint32_t any = 0;
  const int pairs = n / 4;
  for (int j = 0; j < pairs; ++j) {
    std::uint32_t w;
    std::memcpy(&w, flags + 4 * j, 4);
    const std::uint32_t big = (w >> 1) & big_mask;
    // weak_mask (BackgroundConfig::pair_luma_attribution): a Y that fails by
    // less than the luma factor beside one that fails by more counts as
    // passing. At an edge that is a background pixel whose Y noise crossed
    // T while the pair's chroma carries its body partner's colour.
    const std::uint32_t big_other = (big >> 16) | (big << 16);
    const std::uint32_t fail = w & 0x01010101u & ~(big_other & ~big & weak_mask);
    // In byte 0 (Y0's result) and byte 2 (Y1's): the pixel's own Y, the
    // other pixel's Y, and the pair's two chroma flags.
    const std::uint32_t other_y = (fail >> 16) | (fail << 16);
    const std::uint32_t chroma_a = fail >> 8;                   // U for byte 0, V for byte 2
    const std::uint32_t chroma_b = (fail >> 24) | (fail << 8);  // V for byte 0, U for byte 2
    const std::uint32_t uv_both = chroma_a & chroma_b, uv_any = chroma_a | chroma_b;
    // 4:2:2: the pair shares U and V. When only one pixel's Y fails, a
    // chroma difference is that pixel's (the camera averaged it in), so the
    // other, whose Y matches the background, is not made foreground by it.
    const std::uint32_t fg =
        ((uv_both & (fail | (other_y ^ 0x01010101u))) | (fail & uv_any) | big) & 0x00010001u;
    // Foreground pixels darker than the mean are shadow candidates: 0xFE
    // (the shadow pass turns them to 0 or 0xFF), the others 0xFF.
    const std::uint32_t cand = fg & (w >> 2) & dark_mask;
    const std::uint32_t value = fg * 0xFFu - cand;
    std::memcpy(flags + 4 * j, &value, 4);
    any |= fg | (cand << 1);
  }
  // The low byte of each 16-bit word is one pixel's mask value.
  for (int i = 0; i < n / 2; ++i) {
    std::uint16_t v;
    std::memcpy(&v, flags + 2 * i, 2);
    mrow[i] = static_cast<std::uint8_t>(v);
  }
  return any;
}

// One row of the adaptive update mu += alpha (256 p - mu) (Q16 alpha,
// rounded) on the YUYV bytes of background pixels: Y of a background pixel,
// U and V when both pixels of the pair are background; shadow marks
// (`shadow`, per pixel, may be null) count as not background.
HULLCAP_ALWAYS_INLINE void adapt_row_impl(const std::uint8_t* __restrict p, std::uint16_t* __restrict mu,
                                          const std::uint8_t* __restrict mask, const std::uint8_t* __restrict shadow,
                                          std::uint8_t* __restrict upd, int n, std::uint16_t alpha_q16) {
  const int pairs = n / 4;
  if (shadow) {
    for (int j = 0; j < pairs; ++j) {
      std::uint16_t mm, ss;
      std::memcpy(&mm, mask + 2 * j, 2);
      std::memcpy(&ss, shadow + 2 * j, 2);
      const std::uint32_t busy = static_cast<std::uint32_t>(mm | static_cast<std::uint16_t>(ss * 0xFF));
      // kDoubtful (bit 0 alone) is background: a removed speck adapts.
      const std::uint32_t b0 = (busy & 0xFEu) ? 0u : 1u, b1 = (busy & 0xFE00u) ? 0u : 1u;
      const std::uint32_t both = b0 & b1;
      const std::uint32_t word = b0 | both << 8 | b1 << 16 | both << 24;
      std::memcpy(upd + 4 * j, &word, 4);
    }
  } else {
    for (int j = 0; j < pairs; ++j) {
      std::uint16_t mm;
      std::memcpy(&mm, mask + 2 * j, 2);
      const std::uint32_t b0 = (mm & 0xFEu) ? 0u : 1u, b1 = (mm & 0xFE00u) ? 0u : 1u;
      const std::uint32_t both = b0 & b1;
      const std::uint32_t word = b0 | both << 8 | b1 << 16 | both << 24;
      std::memcpy(upd + 4 * j, &word, 4);
    }
  }
  for (int i = 0; i < n; ++i) {
    // step = (alpha (256 p - mu) + 2^15) >> 16 exactly, in 16-bit lanes:
    // both products as high and low halves (x a = h 2^16 + l), then
    // step = ph - mh + carry(pl + 2^15) - borrow(pl + 2^15 - ml).
    const std::uint16_t pq = static_cast<std::uint16_t>(p[i] << 8);
    const std::uint16_t m = mu[i];
    const std::uint16_t ph = static_cast<std::uint16_t>((static_cast<std::uint32_t>(pq) * alpha_q16) >> 16);
    const std::uint16_t pl = static_cast<std::uint16_t>(pq * alpha_q16);
    const std::uint16_t mh = static_cast<std::uint16_t>((static_cast<std::uint32_t>(m) * alpha_q16) >> 16);
    const std::uint16_t ml = static_cast<std::uint16_t>(m * alpha_q16);
    const std::uint16_t pl_half = static_cast<std::uint16_t>(pl + 0x8000u);
    const std::uint16_t carry = static_cast<std::uint16_t>(pl >> 15);
    const std::uint16_t borrow = pl_half < ml ? 1 : 0;
    const std::uint16_t step = static_cast<std::uint16_t>(ph - mh + carry - borrow);  // two's complement
    mu[i] = static_cast<std::uint16_t>(m + (step & static_cast<std::uint16_t>(0u - upd[i])));
  }
}

// Baseline: x86-64 without SSE4.1 lacks unsigned 16-bit min/max.
#if defined(__x86_64__) && !defined(__SSE4_1__)
constexpr bool kBaselineUnsignedMinMax = false;
#else
constexpr bool kBaselineUnsignedMinMax = true;
#endif
std::uint32_t classify_row_baseline(const std::uint8_t* p, const std::uint16_t* mu, const std::uint8_t* t, std::uint8_t* flags,
                                    std::uint8_t* mrow, int n, std::int16_t lf, std::uint32_t big_mask,
                                    std::uint32_t weak_mask, std::uint32_t dark_mask) {
  return classify_row_impl<kBaselineUnsignedMinMax>(p, mu, t, flags, mrow, n, lf, big_mask, weak_mask, dark_mask);
}
void adapt_row_baseline(const std::uint8_t* p, std::uint16_t* mu, const std::uint8_t* mask, const std::uint8_t* shadow,
                        std::uint8_t* upd, int n, std::uint16_t alpha_q16) {
  adapt_row_impl(p, mu, mask, shadow, upd, n, alpha_q16);
}

// x86-64 with GCC or Clang: the same kernels compiled for AVX2 and for
// AVX-512 (BW + VL, 512-bit vectors) as well, chosen at init() by what the
// CPU has (BackgroundConfig::simd). The build stays baseline x86-64 (SSE2);
// -DHULLCAP_SILHOUETTE_NO_WIDE removes the extra builds.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(HULLCAP_SILHOUETTE_NO_WIDE)
#define HULLCAP_SILHOUETTE_WIDE 1
#define HULLCAP_TARGET_AVX2 __attribute__((target("avx2")))
#define HULLCAP_TARGET_AVX512 __attribute__((target("avx512bw,avx512vl,prefer-vector-width=512")))
HULLCAP_TARGET_AVX2 std::uint32_t classify_row_avx2(const std::uint8_t* p, const std::uint16_t* mu, const std::uint8_t* t,
                                                    std::uint8_t* flags, std::uint8_t* mrow, int n, std::int16_t lf,
                                                    std::uint32_t big_mask, std::uint32_t weak_mask, std::uint32_t dark_mask) {
  return classify_row_impl<true>(p, mu, t, flags, mrow, n, lf, big_mask, weak_mask, dark_mask);
}
HULLCAP_TARGET_AVX2 void adapt_row_avx2(const std::uint8_t* p, std::uint16_t* mu, const std::uint8_t* mask,
                                        const std::uint8_t* shadow, std::uint8_t* upd, int n, std::uint16_t alpha_q16) {
  adapt_row_impl(p, mu, mask, shadow, upd, n, alpha_q16);
}
HULLCAP_TARGET_AVX512 std::uint32_t classify_row_avx512(const std::uint8_t* p, const std::uint16_t* mu,
                                                        const std::uint8_t* t, std::uint8_t* flags, std::uint8_t* mrow,
                                                        int n, std::int16_t lf, std::uint32_t big_mask,
                                                        std::uint32_t weak_mask, std::uint32_t dark_mask) {
  return classify_row_impl<true>(p, mu, t, flags, mrow, n, lf, big_mask, weak_mask, dark_mask);
}
HULLCAP_TARGET_AVX512 void adapt_row_avx512(const std::uint8_t* p, std::uint16_t* mu, const std::uint8_t* mask,
                                            const std::uint8_t* shadow, std::uint8_t* upd, int n,
                                            std::uint16_t alpha_q16) {
  adapt_row_impl(p, mu, mask, shadow, upd, n, alpha_q16);
}
bool cpu_has_avx2() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx2");
}
bool cpu_has_avx512() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512vl");
}
#endif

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

// Every run of [begin, end) pointed at its root. A parent index is never
// above its own (unite() makes the smaller root the parent), so one
// ascending pass suffices.
void MaskPostProcessor::flatten(int begin, int end) {
  for (int i = begin; i < end; ++i) runs_[i].parent = runs_[runs_[i].parent].parent;
}

void MaskPostProcessor::unite(int a, int b) {
  a = find(a);
  b = find(b);
  if (a == b) return;
  if (a < b) std::swap(a, b);
  runs_[a].parent = b;  // the smaller index is the root: deterministic
}

void MaskPostProcessor::apply(MaskView mask, int min_blob_area, int max_hole_area, SilhouetteStats& stats,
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
      // Skip background (32 bytes at a time: most of a row is empty).
      while (x + 32 <= w && (load64(row + x) | load64(row + x + 8) | load64(row + x + 16) | load64(row + x + 24)) == 0)
        x += 32;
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
    flatten(0, fg_runs);
    for (int i = 0; i < fg_runs; ++i) area_[i] = 0;
    for (int i = 0; i < fg_runs; ++i) area_[fg[i].parent] += fg[i].x1 - fg[i].x0;
    int removed = 0;
    for (int i = 0; i < fg_runs; ++i) {
      const int r = fg[i].parent;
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
    flatten(base, base + m);
    for (int i = 0; i < m; ++i) {
      area_[base + i] = 0;
      touches_border_[base + i] = 0;
    }
    for (int i = 0; i < m; ++i) {
      const int r = bg[i].parent;
      area_[r] += bg[i].x1 - bg[i].x0;
      if (bg[i].y == 0 || bg[i].y == h - 1 || bg[i].x0 == 0 || bg[i].x1 == w) touches_border_[r] = 1;
    }
    for (int i = 0; i < m; ++i) {
      const int r = bg[i].parent;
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
    for (int i = 0; i < m; ++i) {
      const int r = bg[i].parent;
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
  if (config.reference_frames < 0 || config.reference_frames > 65535)
    return make_error(kSource, "reference_frames",
                      "must be 0 (the paper's rule) or in [1, 65535], got " + std::to_string(config.reference_frames));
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
  shadow_region_.assign(static_cast<std::size_t>(width) * height, 1);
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
  classify_row_ = classify_row_baseline;
  adapt_row_ = adapt_row_baseline;
  kernel_name_ = "baseline";
#if defined(HULLCAP_SILHOUETTE_WIDE)
  if (config.simd == SimdLevel::kAuto && cpu_has_avx512()) {
    classify_row_ = classify_row_avx512;
    adapt_row_ = adapt_row_avx512;
    kernel_name_ = "avx512";
  } else if ((config.simd == SimdLevel::kAuto || config.simd == SimdLevel::kAvx2) && cpu_has_avx2()) {
    classify_row_ = classify_row_avx2;
    adapt_row_ = adapt_row_avx2;
    kernel_name_ = "avx2";
  }
#endif
  deferred_.assign(2 * static_cast<std::size_t>(height), 0);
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

namespace {
// E[max of n |z|], z standard normal: the integral of P(max > x) =
// 1 - (2 Phi(x) - 1)^n = 1 - erf(x / sqrt 2)^n over x >= 0 (midpoint rule;
// the integrand is below 1e-12 past x = 8 for n <= 65535).
double expected_max_abs_normal(int n) {
  const int steps = 4000;
  const double h = 8.0 / steps;
  double sum = 0;
  for (int i = 0; i < steps; ++i) {
    const double x = (i + 0.5) * h;
    sum += 1.0 - std::pow(std::erf(x / std::sqrt(2.0)), n);
  }
  return sum * h;
}
}  // namespace

double learning_threshold_scale(int learned, int reference) {
  if (reference <= 0 || learned <= 0 || learned == reference) return 1.0;
  return expected_max_abs_normal(reference) / expected_max_abs_normal(learned);
}

Status BackgroundModel::finish_learning() {
  if (learned_ == 0) return make_error(kSource, "learn", "no empty-scene frame learned");
  const std::uint32_t nframes = static_cast<std::uint32_t>(learned_);
  const double floor_q8 = config_.min_threshold * 256.0;
  const double tol = config_.alpha_tol * learning_threshold_scale(learned_, config_.reference_frames);
  for (std::size_t i = 0; i < sum_.size(); ++i) {
    const std::uint32_t mu = (sum_[i] * 256u + nframes / 2) / nframes;  // Q8
    const std::int32_t up = static_cast<std::int32_t>(max_[i]) * 256 - static_cast<std::int32_t>(mu);
    const std::int32_t down = static_cast<std::int32_t>(mu) - static_cast<std::int32_t>(min_[i]) * 256;
    double t = tol * std::max(up, down);
    t = std::max(t, floor_q8);
    mean_q8_[i] = static_cast<std::uint16_t>(std::min<std::uint32_t>(mu, 65535u));
    thr_q2_[i] = static_cast<std::uint8_t>(std::min(255.0, std::round(t / 64.0)));  // Q8 -> Q2
  }
  ready_ = true;
  return {};
}

bool BackgroundModel::chromatic_shadow(const std::uint8_t* pp, const std::uint16_t* mp, const std::uint8_t* tp,
                                       int yi) const {
  // Darkening by r = (pY - 16) / (muY - 16) in [min_ratio, max_ratio]; then
  // each chroma offset pc must lie within tol = T_c (+ slack) of the interval
  // between r mc and mc (mc = mu_c - 128; Q8): the distance of pc from
  // [min(D, mc), max(D, mc)], D = trunc(a 256 mc / b), below tol. As r <= 1,
  // D lies between 0 and mc, so for mc >= 0 the test is D < pc + tol and
  // pc < mc + tol, for mc < 0 it is pc - tol < D and pc > mc - tol; and
  // D < k <=> a 256 mc < k b (D = floor, mc >= 0), k < D <=> k b < a 256 mc
  // (D = ceil, mc < 0), exact with 64-bit products and no division. Branch
  // free; the result is only used where b > 0.
  const std::int64_t a = static_cast<std::int64_t>(pp[yi]) - 16;        // levels
  const std::int64_t b = static_cast<std::int64_t>(mp[yi]) - 16 * 256;  // Q8
  bool ok = (a >= 0) & (b > 0) & (a * 65536 >= min_ratio_q8_ * b) & (a * 65536 <= max_ratio_q8_ * b);
  for (int c : {1, 3}) {
    const std::int64_t pc = (static_cast<std::int64_t>(pp[c]) - 128) * 256;  // Q8
    const std::int64_t mc = static_cast<std::int64_t>(mp[c]) - 128 * 256;    // Q8
    const std::int64_t tol = static_cast<std::int64_t>(tp[c]) * 64 + slack_q8_;
    const std::int64_t x = a * 256 * mc;  // D = x / b
    const bool inside = mc >= 0 ? (x < (pc + tol) * b) & (pc < mc + tol) : ((pc - tol) * b < x) & (pc > mc - tol);
    ok = ok & (tol > 0) & inside;
  }
  return ok;
}

void BackgroundModel::resolve_shadows(int y, const std::uint8_t* p, const std::uint16_t* mu, const std::uint8_t* t,
                                      std::uint8_t* mrow, std::uint8_t* sh, int pairs, int& shadow_count) {
  const ShadowRule rule = config_.shadow_rule;
  const std::uint16_t ash = alpha_shadow_q4_;
  // Shadow test on the candidates (0xFE: foreground, darker than the mean),
  // 4 pairs (8 mask bytes) at a time, skipping words without one.
  // Branch-free per pair (the outcome is data-dependent, mispredicted
  // branches cost more than computing both pixels' tests).
  const bool chromatic = rule == ShadowRule::kChromatic;
  const std::uint8_t* region = shadow_region_.data() + static_cast<std::size_t>(y) * width_;
  int found = 0;
  auto resolve_pair = [&](int j) {
    std::uint8_t* mp2 = mrow + 2 * j;
    const bool dark0 = mp2[0] == 0xFE, dark1 = mp2[1] == 0xFE;
    if (!(dark0 | dark1)) return;
    const std::uint8_t* pp = p + 4 * j;
    const std::uint16_t* mp = mu + 4 * j;
    const std::uint8_t* tp = t + 4 * j;
    // Test (1) with alpha_shadow * T (Q4 factor), as in the classification.
    auto fails_widened = [&](int k) {
      const std::uint16_t d16 = static_cast<std::uint16_t>(q2_diff(pp[k], mp[k]) << 4);
      return d16 >= static_cast<std::uint16_t>(tp[k] * ash);
    };
    // Paper: similar colour = U and V within alpha_shadow * T; then the T_s
    // test on Y.
    const bool chroma_close = !fails_widened(1) & !fails_widened(3);
    const bool s0 = dark0 & (region[2 * j] != 0) &
                    ((chroma_close & !fails_widened(0)) | (chromatic & chromatic_shadow(pp, mp, tp, 0)));
    const bool s1 = dark1 & (region[2 * j + 1] != 0) &
                    ((chroma_close & !fails_widened(2)) | (chromatic & chromatic_shadow(pp, mp, tp, 2)));
    if (dark0) mp2[0] = s0 ? kBackground : kForeground;
    if (dark1) mp2[1] = s1 ? kBackground : kForeground;
    sh[2 * j] = static_cast<std::uint8_t>(sh[2 * j] | s0);
    sh[2 * j + 1] = static_cast<std::uint8_t>(sh[2 * j + 1] | s1);
    found += s0 + s1;
  };
  // Bytes are 0, 0xFE or 0xFF: a candidate has bit 7 set and bit 0 clear.
  auto candidates = [](std::uint64_t w) { return (w >> 7) & ~w & 0x0101010101010101ull; };
  const int blocks = pairs / 8;
  for (int b = 0; b < blocks; ++b) {
    const std::uint64_t w0 = load64(mrow + 16 * b), w1 = load64(mrow + 16 * b + 8);
    if ((candidates(w0) | candidates(w1)) == 0) continue;
    for (int j = 8 * b; j < 8 * b + 8; ++j) resolve_pair(j);
  }
  for (int j = 8 * blocks; j < pairs; ++j) resolve_pair(j);
  if (found) shadow_rows_[y] = 1;
  shadow_count += found;
}

// Adaptation of an update row right after its classification, while the
// row is in cache: every pair outside [first, last] foreground pair, whose
// pixels are background in the final mask too (a background run that
// reaches the image border is never a filled hole, and the post-processing
// only removes foreground). The pairs in between wait in deferred_ for the
// post-processed mask (end of classify()). Each byte is updated once either
// way, from the same mean, so the result is the same as one pass after the
// post-processing.
void BackgroundModel::adapt_early(int y, const std::uint8_t* p, const std::uint8_t* mrow, const std::uint8_t* sh,
                                  int pairs, bool any_foreground) {
  const std::uint16_t a = static_cast<std::uint16_t>(alpha_q16_);
  std::uint16_t* mu = mean_q8_.data() + static_cast<std::size_t>(y) * 2 * width_;
  const std::uint8_t* shadow = shadow_rows_[y] ? sh : nullptr;
  int first = pairs, last = pairs;
  if (any_foreground) {
    first = 0;
    while (first + 4 <= pairs && load64(mrow + 2 * first) == 0) first += 4;
    while (first < pairs && (mrow[2 * first] | mrow[2 * first + 1]) == 0) ++first;
    last = pairs;
    while (last - 4 >= first && load64(mrow + 2 * (last - 4)) == 0) last -= 4;
    while (last > first && (mrow[2 * last - 2] | mrow[2 * last - 1]) == 0) --last;
  }
  if (first > 0) adapt_row_(p, mu, mrow, shadow, update_.data(), 4 * first, a);
  if (last < pairs)
    adapt_row_(p + 4 * last, mu + 4 * last, mrow + 2 * last, shadow ? shadow + 2 * last : nullptr, update_.data(),
               4 * (pairs - last), a);
  deferred_[2 * static_cast<std::size_t>(y)] = first;
  deferred_[2 * static_cast<std::size_t>(y) + 1] = last;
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
  const std::int16_t lf = static_cast<std::int16_t>(luma_factor_q4_ ? luma_factor_q4_ : 1);
  const std::uint32_t big_mask = luma_factor_q4_ ? 0x01010101u : 0u;
  const std::uint32_t weak_mask = luma_factor_q4_ && config_.pair_luma_attribution ? 0x00010001u : 0u;
  const std::uint32_t dark_mask = rule == ShadowRule::kOff ? 0u : 0x00010001u;
  int shadow_count = 0;
  // Adaptation of one row in update_interval per frame (rows taken in turn).
  const bool adapting = config_.adapt && alpha_q16_ > 0;
  const int k = update_interval_;
  const int phase = static_cast<int>(frame_counter_ % static_cast<std::uint32_t>(k));

  for (int y = 0; y < height_; ++y) {
    const std::uint8_t* p = frame.row(y);
    const std::size_t off = static_cast<std::size_t>(y) * n;
    const std::uint16_t* mu = mean_q8_.data() + off;
    const std::uint8_t* t = thr_q2_.data() + off;
    std::uint8_t* mrow = mask.row(y);
    // The row kernels wait on memory more than they compute (5 cameras'
    // models, ~13 MB, stream from L3 every frame): the frame, mean and
    // threshold rows kPrefetchRows ahead are requested now (measured: 12-28 %
    // off classify() on the bench recording; no effect on the results).
#if defined(__GNUC__)
    if (y + kPrefetchRows < height_) {
      const char* pn = reinterpret_cast<const char*>(frame.row(y + kPrefetchRows));
      const char* mn = reinterpret_cast<const char*>(mu + static_cast<std::size_t>(kPrefetchRows) * n);
      const char* tn = reinterpret_cast<const char*>(t + static_cast<std::size_t>(kPrefetchRows) * n);
      for (int b = 0; b < n; b += 64) {
        __builtin_prefetch(pn + b);
        __builtin_prefetch(tn + b);
        __builtin_prefetch(mn + 2 * b);
        __builtin_prefetch(mn + 2 * b + 64);
      }
    }
#endif
    const std::uint32_t any_foreground = classify_row_(p, mu, t, flags_.data(), mrow, n, lf, big_mask, weak_mask, dark_mask);
    std::uint8_t* sh = shadow_.data() + static_cast<std::size_t>(y) * width_;
    if (shadow_rows_[y]) {
      std::memset(sh, 0, static_cast<std::size_t>(width_));
      shadow_rows_[y] = 0;
    }
    if ((any_foreground & 0x00020002u) != 0) resolve_shadows(y, p, mu, t, mrow, sh, pairs, shadow_count);
    if (adapting && y % k == phase) adapt_early(y, p, mrow, sh, pairs, any_foreground != 0);
  }
  stats.shadow_pixels = shadow_count;

  if (config_.min_blob_area > 1 || config_.max_hole_area > 0) {
    post_.apply(mask, config_.min_blob_area, config_.max_hole_area, stats, kDoubtful);
  } else {
    SilhouetteStats tmp;
    post_.apply(mask, 0, 0, tmp);  // statistics only
    stats.foreground_pixels = tmp.foreground_pixels;
    stats.raw_foreground = tmp.raw_foreground;
    stats.x0 = tmp.x0, stats.y0 = tmp.y0, stats.x1 = tmp.x1, stats.y1 = tmp.y1;
  }

  // The rest of the adaptive update (background pixels: not shadows, not
  // foreground), now that the mask is final.
  if (adapting) {
    const std::uint16_t a = static_cast<std::uint16_t>(alpha_q16_);
    for (int y = phase; y < height_; y += k) {
      const int first = deferred_[2 * static_cast<std::size_t>(y)], last = deferred_[2 * static_cast<std::size_t>(y) + 1];
      if (first >= last) continue;
      const std::uint8_t* sh = shadow_.data() + static_cast<std::size_t>(y) * width_;
      adapt_row_(frame.row(y) + 4 * first, mean_q8_.data() + static_cast<std::size_t>(y) * n + 4 * first,
                 mask.row(y) + 2 * first, shadow_rows_[y] ? sh + 2 * first : nullptr, update_.data(), 4 * (last - first), a);
    }
  }
  mark_doubtful_shadows(mask);
  ++frame_counter_;
  if (stats_out) *stats_out = stats;
  return {};
}

void BackgroundModel::mark_doubtful_shadows(MaskView mask) const {
  for (int y = 0; y < height_; ++y) {
    if (!shadow_rows_[y]) continue;
    const std::uint8_t* sh = shadow_.data() + static_cast<std::size_t>(y) * width_;
    std::uint8_t* m = mask.row(y);
    // Shadow marks are sparse: skip 8 unmarked pixels at a time.
    int x = 0;
    for (; x + 8 <= width_; x += 8) {
      std::uint64_t word;
      std::memcpy(&word, sh + x, sizeof word);
      if (word == 0) continue;
      for (int k = x; k < x + 8; ++k)
        if (sh[k] && m[k] == kBackground) m[k] = kDoubtful;
    }
    for (; x < width_; ++x)
      if (sh[x] && m[x] == kBackground) m[x] = kDoubtful;
  }
}

Status BackgroundModel::set_shadow_region(ConstMaskView region) {
  if (region.data == nullptr || region.width != width_ || region.height != height_)
    return make_error(kSource, "shadow region",
                      "region " + std::to_string(region.width) + "x" + std::to_string(region.height) +
                          " differs from the model's " + std::to_string(width_) + "x" + std::to_string(height_));
  for (int y = 0; y < height_; ++y) {
    const std::uint8_t* r = region.row(y);
    std::uint8_t* out = shadow_region_.data() + static_cast<std::size_t>(y) * width_;
    for (int x = 0; x < width_; ++x) out[x] = r[x] != 0 ? 1 : 0;
  }
  return {};
}

Status floor_shadow_region(const Camera& camera, const Box3& area, double margin_m, MaskView out) {
  const int w = camera.intrinsics.width, h = camera.intrinsics.height;
  if (out.data == nullptr || out.width != w || out.height != h)
    return make_error(kSource, "shadow region",
                      "output " + std::to_string(out.width) + "x" + std::to_string(out.height) + " differs from camera " +
                          camera.name + "'s " + std::to_string(w) + "x" + std::to_string(h));
  const double floor_z = area.min.z();
  for (int y = 0; y < h; ++y) {
    std::uint8_t* row = out.row(y);
    for (int x = 0; x < w; ++x) {
      const Ray r = camera.ray(Eigen::Vector2d(x, y));
      bool on_floor = false;
      if (r.direction.z() < -1e-9) {
        const double t = (floor_z - r.origin.z()) / r.direction.z();
        const Eigen::Vector3d p = r.origin + t * r.direction;
        on_floor = t > 0 && p.x() >= area.min.x() - margin_m && p.x() <= area.max.x() + margin_m &&
                   p.y() >= area.min.y() - margin_m && p.y() <= area.max.y() + margin_m;
      }
      row[x] = on_floor ? 1 : 0;
    }
  }
  return {};
}

Status use_floor_shadow_region(BackgroundModel& model, const Camera& camera, const Box3& area, double margin_m) {
  if (margin_m < 0) return {};
  Image<std::uint8_t> region(camera.intrinsics.width, camera.intrinsics.height);
  if (auto st = floor_shadow_region(camera, area, margin_m, region.view()); !st) return st;
  return model.set_shadow_region(ConstMaskView{region.data(), region.width(), region.height(), region.width()});
}

const char* BackgroundModel::kernel_name() const { return kernel_name_; }

}  // namespace hullcap
