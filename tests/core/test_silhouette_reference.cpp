// classify() (the vectorized row kernels, baseline and AVX2 / AVX-512
// builds) gives bit for bit what classify_reference() (the first, simpler
// implementation) gives: the same mask, the same statistics and the same
// adapted means after every frame; MaskPostProcessor::apply() the same as
// apply_reference(). On synthetic frames with every switch of BackgroundConfig
// (odd row lengths, padded strides) and, where the studio is built, on the
// studio's 640 x 480 frames of the paper rig with shadows and noise.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "hullcap/core/silhouette.hpp"

#if __has_include("hullcap/sim/studio.hpp")
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "hullcap/sim/studio.hpp"
#define HAVE_STUDIO 1
#endif

using namespace hullcap;

namespace {

bool same_stats(const SilhouetteStats& a, const SilhouetteStats& b) {
  return a.foreground_pixels == b.foreground_pixels && a.raw_foreground == b.raw_foreground &&
         a.shadow_pixels == b.shadow_pixels && a.specks_removed == b.specks_removed && a.holes_filled == b.holes_filled &&
         a.runs_overflow == b.runs_overflow && a.x0 == b.x0 && a.y0 == b.y0 && a.x1 == b.x1 && a.y1 == b.y1;
}

// Three models learned on the same frames: the reference, the baseline
// kernels and the automatic choice (AVX2 where the CPU has it).
struct Trio {
  BackgroundModel ref, base, fast;
  int w = 0, h = 0;
  Trio(int width, int height, BackgroundConfig cfg) : w(width), h(height) {
    cfg.simd = SimdLevel::kAuto;
    REQUIRE(ref.init(w, h, cfg).ok());
    REQUIRE(fast.init(w, h, cfg).ok());
    cfg.simd = SimdLevel::kBaseline;
    REQUIRE(base.init(w, h, cfg).ok());
    CHECK(std::string(base.kernel_name()) == "baseline");
  }
  void learn(const YuyvView& v) {
    REQUIRE(ref.learn(v).ok());
    REQUIRE(base.learn(v).ok());
    REQUIRE(fast.learn(v).ok());
  }
  void finish() {
    REQUIRE(ref.finish_learning().ok());
    REQUIRE(base.finish_learning().ok());
    REQUIRE(fast.finish_learning().ok());
  }
  // Classifies with all three; false (and a note) at the first difference.
  bool classify(const YuyvView& v, SilhouetteStats* out = nullptr) {
    std::vector<std::uint8_t> m0(static_cast<std::size_t>(w) * h, 7), m1(m0.size(), 9), m2(m0.size(), 11);
    SilhouetteStats s0, s1, s2;
    REQUIRE(ref.classify_reference(v, {m0.data(), w, h, w}, &s0).ok());
    REQUIRE(base.classify(v, {m1.data(), w, h, w}, &s1).ok());
    REQUIRE(fast.classify(v, {m2.data(), w, h, w}, &s2).ok());
    if (out) *out = s0;
    bool ok = true;
    if (m0 != m1 || m0 != m2) {
      UNSCOPED_INFO("masks differ (kernels " << fast.kernel_name() << ")");
      ok = false;
    }
    if (!same_stats(s0, s1) || !same_stats(s0, s2)) {
      UNSCOPED_INFO("statistics differ: fg " << s0.foreground_pixels << " / " << s1.foreground_pixels << " / "
                                             << s2.foreground_pixels << ", shadow " << s0.shadow_pixels << " / "
                                             << s1.shadow_pixels << " / " << s2.shadow_pixels);
      ok = false;
    }
    if (ref.mean_q8() != base.mean_q8() || ref.mean_q8() != fast.mean_q8()) {
      UNSCOPED_INFO("adapted means differ");
      ok = false;
    }
    return ok;
  }
};

// Deterministic synthetic YUYV frames: a textured background with noise,
// a moving block of a foreign colour, a moving shadow (the background
// darkened by 0.5-0.75), a grey block that differs from the floor in luma
// only, and sparse single-pixel outliers (specks).
struct Scene {
  int w, h;
  std::ptrdiff_t stride;
  std::uint32_t state = 12345;
  Scene(int width, int height, std::ptrdiff_t stride_bytes) : w(width), h(height), stride(stride_bytes) {}
  int rnd(int n) {
    state = state * 1664525u + 1013904223u;
    return static_cast<int>((state >> 8) % static_cast<std::uint32_t>(n));
  }
  static std::uint8_t clamp(int v) { return static_cast<std::uint8_t>(v < 0 ? 0 : v > 255 ? 255 : v); }
  std::vector<std::uint8_t> frame(int index, bool people) {
    std::vector<std::uint8_t> f(static_cast<std::size_t>(stride) * h, 0xA5);  // padding bytes must not matter
    const int bx = 4 + (index * 3) % (w / 2 + 1), by = h / 5;
    const int sx = w / 3 + (index * 2) % (w / 3 + 1), sy = h / 2;
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; x += 2) {
        int Y0 = 60 + 70 * (((x / 6) + (y / 5)) % 2) + (x % 17), Y1 = Y0 + 3;
        int U = 112 + (y % 9) * 3, V = 140 - (x % 11) * 2;
        if (y > h - 8) Y0 = Y1 = 250, U = V = 128;  // a bright stripe near the top of the range
        if (people) {
          if (x >= sx && x < sx + w / 4 && y >= sy && y < sy + h / 4) {
            const int r = 50 + (index % 6) * 5;  // luma ratio 0.50-0.75 (percent)
            Y0 = 16 + (Y0 - 16) * r / 100;
            Y1 = 16 + (Y1 - 16) * r / 100;
            U = 128 + (U - 128) * (r + 10) / 100;
            V = 128 + (V - 128) * (r + 10) / 100;
          }
          if (x >= bx && x < bx + w / 5 && y >= by && y < by + h / 3) Y0 = 170, Y1 = 175, U = 80, V = 180;
          if (x >= w - w / 4 && x < w - 2 && y >= 2 && y < h / 4) Y0 += 12, Y1 += 12;  // luma only
          if (x == bx + w / 5) Y1 = 200;  // one pixel of a pair differs on the block's edge
        }
        std::uint8_t* p = f.data() + y * stride + 2 * x;
        p[0] = clamp(Y0 + rnd(7) - 3);
        p[1] = clamp(U + rnd(5) - 2);
        p[2] = clamp(Y1 + rnd(7) - 3);
        p[3] = clamp(V + rnd(5) - 2);
        if (rnd(400) == 0) p[rnd(4)] = static_cast<std::uint8_t>(rnd(256));
      }
    return f;
  }
};

}  // namespace

TEST_CASE("classify() == classify_reference() bit for bit on synthetic frames, every switch") {
  struct Case {
    const char* name;
    int w, h, pad;
    BackgroundConfig cfg;
  };
  std::vector<Case> cases;
  cases.push_back({"defaults", 96, 40, 0, {}});
  {
    BackgroundConfig c;
    c.shadow_rule = ShadowRule::kPaper;
    c.luma_only_factor = 0;
    cases.push_back({"paper's letter", 62, 30, 6, c});
  }
  {
    BackgroundConfig c;
    c.shadow_rule = ShadowRule::kOff;
    c.min_blob_area = 0;
    c.max_hole_area = 0;
    cases.push_back({"no shadow test, no post-processing", 34, 21, 0, c});
  }
  {
    BackgroundConfig c;
    c.min_threshold = 0;
    c.alpha_tol = 0.3;
    c.luma_only_factor = 8;
    c.alpha_shadow = 8;
    c.update_interval = 1;
    c.adaptation_alpha = 0.5;
    c.shadow_chroma_slack = 3;
    cases.push_back({"extremes", 130, 25, 2, c});
  }
  {
    BackgroundConfig c;
    c.adapt = false;
    c.alpha_tol = 4;
    c.luma_only_factor = 1;
    c.shadow_min_ratio = 0;
    c.shadow_max_ratio = 1;
    cases.push_back({"no adaptation, wide tolerances", 64, 33, 0, c});
  }
  {
    BackgroundConfig c;
    c.adaptation_alpha = 0.001;
    c.update_interval = 16;
    c.min_blob_area = 3;
    c.max_hole_area = 5000;
    cases.push_back({"slow adaptation, large holes", 2, 9, 0, c});
  }
  for (const auto& k : cases) {
    INFO(k.name << " " << k.w << "x" << k.h);
    Scene scene(k.w, k.h, 2 * k.w + k.pad);
    Trio trio(k.w, k.h, k.cfg);
    for (int i = 0; i < 25; ++i) {
      auto f = scene.frame(i, false);
      trio.learn({f.data(), k.w, k.h, scene.stride});
    }
    trio.finish();
    long foreground = 0, shadows = 0;
    bool all_same = true;
    for (int i = 0; i < 40 && all_same; ++i) {
      auto f = scene.frame(i, i % 7 != 3);  // now and then an empty frame
      SilhouetteStats st;
      all_same = trio.classify({f.data(), k.w, k.h, scene.stride}, &st);
      INFO("frame " << i);
      CHECK(all_same);
      foreground += st.foreground_pixels;
      shadows += st.shadow_pixels;
    }
    // Not a vacuous comparison: there was foreground (and shadows where tested).
    if (k.w > 8) CHECK(foreground > 0);
    if (k.cfg.shadow_rule != ShadowRule::kOff && k.w > 8) CHECK(shadows > 0);
  }
}

TEST_CASE("MaskPostProcessor::apply() == apply_reference() on random masks (specks, holes, borders)") {
  std::uint32_t state = 99;
  auto rnd = [&](int n) {
    state = state * 1664525u + 1013904223u;
    return static_cast<int>((state >> 8) % static_cast<std::uint32_t>(n));
  };
  long removed = 0, filled = 0;
  for (int trial = 0; trial < 60; ++trial) {
    const int w = 8 + rnd(120), h = 4 + rnd(60);
    std::vector<std::uint8_t> m(static_cast<std::size_t>(w) * h, 0);
    // Blobs (rectangles and single pixels), some with holes, some at the border.
    const int blobs = 1 + rnd(12);
    for (int b = 0; b < blobs; ++b) {
      const int x0 = rnd(w), y0 = rnd(h), bw = 1 + rnd(w / 2 + 1), bh = 1 + rnd(h / 2 + 1);
      for (int y = y0; y < std::min(h, y0 + bh); ++y)
        for (int x = x0; x < std::min(w, x0 + bw); ++x) m[static_cast<std::size_t>(y) * w + x] = 255;
      if (bw > 4 && bh > 4) {
        const int hx = x0 + 1 + rnd(bw - 3), hy = y0 + 1 + rnd(bh - 3);
        for (int y = hy; y < std::min(h, hy + 1 + rnd(3)); ++y)
          for (int x = hx; x < std::min(w, hx + 1 + rnd(3)); ++x) m[static_cast<std::size_t>(y) * w + x] = 0;
      }
    }
    for (int k = rnd(w * h / 20 + 1); k > 0; --k) m[static_cast<std::size_t>(rnd(h)) * w + rnd(w)] ^= 255;  // noise
    const int min_blob = rnd(3) == 0 ? 0 : 1 + rnd(40), max_hole = rnd(3) == 0 ? 0 : rnd(300);
    std::vector<std::uint8_t> a = m, b = m;
    MaskPostProcessor pa, pb;
    REQUIRE(pa.init(w, h).ok());
    REQUIRE(pb.init(w, h).ok());
    SilhouetteStats sa, sb;
    pa.apply({a.data(), w, h, w}, min_blob, max_hole, sa);
    pb.apply_reference({b.data(), w, h, w}, min_blob, max_hole, sb);
    INFO("trial " << trial << " " << w << "x" << h << " min blob " << min_blob << " max hole " << max_hole);
    CHECK(a == b);
    CHECK(same_stats(sa, sb));
    removed += sa.specks_removed;
    filled += sa.holes_filled;
  }
  CHECK(removed > 0);
  CHECK(filled > 0);
}

#ifdef HAVE_STUDIO
TEST_CASE("classify() == classify_reference() bit for bit on studio frames (paper rig, 640x480, shadows, noise)") {
  auto rig = hal::load_rig_file(hal::default_rig_path());
  REQUIRE(rig.ok());
  auto motion = sim::load_benchmark_sequence("linear_walk", HULLCAP_SHARED_DIR);
  REQUIRE(motion.ok());
  sim::Studio studio;
  REQUIRE(studio.init(*rig, motion->shape, {}).ok());
  for (int c : {0, 2}) {
    const int w = studio.width(c), h = studio.height(c);
    INFO("camera " << c);
    Trio trio(w, h, {});
    std::vector<std::uint8_t> yuyv(studio.frame_bytes(c));
    for (int i = 0; i < 30; ++i) {
      studio.render_empty(c, i, yuyv.data());
      trio.learn({yuyv.data(), w, h, 2L * w});
    }
    trio.finish();
    long foreground = 0, shadows = 0;
    bool all_same = true;
    for (std::size_t f = 0; f < motion->poses.size() && f < 24 && all_same; f += 2) {
      studio.render(c, motion->poses[f], 30 + static_cast<int>(f), yuyv.data(), {}, {});
      SilhouetteStats st;
      all_same = trio.classify({yuyv.data(), w, h, 2L * w}, &st);
      INFO("frame " << f);
      CHECK(all_same);
      foreground += st.foreground_pixels;
      shadows += st.shadow_pixels;
    }
    CHECK(foreground > 12 * 1000);  // the performer, every frame
    CHECK(shadows > 0);
  }
}
#endif
