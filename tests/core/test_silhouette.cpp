// Background model and silhouette post-processing on synthetic YUYV frames.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <vector>

#include "hullcap/core/silhouette.hpp"

using namespace hullcap;

namespace {

// A textured background with per-frame noise, a foreground patch of a given
// colour and a shadow patch (the background darkened by `shade`).
struct Synth {
  int w = 64, h = 48;
  std::uint32_t state = 1;
  double noise = 2.0;
  int noise_i(double sigma) {
    // Sum of 4 uniforms ~ gaussian-ish, deterministic.
    double s = 0;
    for (int k = 0; k < 4; ++k) {
      state = state * 1664525u + 1013904223u;
      s += (state >> 8) / double(1u << 24) - 0.5;
    }
    return static_cast<int>(std::lround(s * sigma * std::sqrt(3.0)));
  }
  static std::uint8_t clamp(double v) { return static_cast<std::uint8_t>(std::min(255.0, std::max(0.0, std::round(v)))); }
  void bg_colour(int x, int y, double& Y, double& U, double& V) const {
    Y = 90 + 40 * ((x / 8 + y / 8) % 2) + 0.5 * x;  // checkerboard texture
    U = 118 + (y % 7);
    V = 136 - (x % 5);
  }
  std::vector<std::uint8_t> frame(bool person, bool shadow, double shade = 0.5, double gain = 1.0) {
    std::vector<std::uint8_t> f(static_cast<std::size_t>(w) * h * 2);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; x += 2) {
        double Y0, Y1, U, V, t0, t1;
        bg_colour(x, y, Y0, U, V);
        bg_colour(x + 1, y, Y1, t0, t1);
        Y0 = 16 + (Y0 - 16) * gain;
        Y1 = 16 + (Y1 - 16) * gain;
        const bool in_shadow = shadow && x >= 36 && x < 56 && y >= 30 && y < 44;
        if (in_shadow) {
          Y0 = 16 + (Y0 - 16) * shade;
          Y1 = 16 + (Y1 - 16) * shade;
          U = 128 + (U - 128) * shade;
          V = 128 + (V - 128) * shade;
        }
        const bool in_person = person && x >= 10 && x < 30 && y >= 8 && y < 40;
        if (in_person) {
          Y0 = Y1 = 160;
          U = 90;
          V = 170;
        }
        std::uint8_t* p = f.data() + (static_cast<std::size_t>(y) * w + x) * 2;
        p[0] = clamp(Y0 + noise_i(noise));
        p[1] = clamp(U + noise_i(noise * 0.75));
        p[2] = clamp(Y1 + noise_i(noise));
        p[3] = clamp(V + noise_i(noise * 0.75));
      }
    return f;
  }
  YuyvView view(const std::vector<std::uint8_t>& f) const { return {f.data(), w, h, 2 * w}; }
};

int count(const Image<std::uint8_t>& m, int x0, int x1, int y0, int y1) {
  int n = 0;
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) n += is_foreground(m.at(x, y));
  return n;
}

BackgroundModel learned(Synth& s, BackgroundConfig cfg = {}) {
  BackgroundModel bg;
  REQUIRE(bg.init(s.w, s.h, cfg).ok());
  for (int i = 0; i < 200; ++i) {
    auto f = s.frame(false, false);
    REQUIRE(bg.learn(s.view(f)).ok());
  }
  REQUIRE(bg.finish_learning().ok());
  return bg;
}

}  // namespace

TEST_CASE("learning: fixed-point mean and the paper's threshold") {
  Synth s;
  s.noise = 0;  // exact values
  BackgroundConfig cfg;
  cfg.alpha_tol = 0.5;
  cfg.min_threshold = 0;
  BackgroundModel bg;
  REQUIRE(bg.init(s.w, s.h, cfg).ok());
  // Alternate two values per byte: mean = midpoint, T = 0.5 * half range.
  std::vector<std::uint8_t> a(static_cast<std::size_t>(s.w) * s.h * 2, 100), b(a.size(), 110);
  for (int i = 0; i < 10; ++i) REQUIRE(bg.learn(s.view(i % 2 ? b : a)).ok());
  REQUIRE(bg.finish_learning().ok());
  CHECK(bg.mean_q8()[0] == 105 * 256);
  CHECK(bg.threshold_q2()[0] == static_cast<std::uint8_t>(0.5 * 5 * 4));
  CHECK(bg.learned_frames() == 10);
}

TEST_CASE("learning length: thresholds normalised to a reference length keep a short learning's specks near a long one's") {
  // The expected largest deviation of n Gaussian samples (2.30 sigma for 30,
  // 2.97 for 200, by a Monte Carlo of 4000 x n samples run 2026-12-12).
  CHECK(learning_threshold_scale(30, 200) == Approx(2.97 / 2.30).epsilon(0.02));
  CHECK(learning_threshold_scale(200, 200) == 1.0);
  CHECK(learning_threshold_scale(30, 0) == 1.0);
  CHECK(learning_threshold_scale(1000, 200) < 1.0);

  auto false_positives = [](int learn, int reference) {
    Synth s;
    s.w = 160;
    s.h = 120;
    BackgroundConfig cfg;
    cfg.reference_frames = reference;
    cfg.min_blob_area = 0;  // raw classification: every noise pixel counts
    cfg.max_hole_area = 0;
    cfg.adapt = false;
    BackgroundModel bg;
    REQUIRE(bg.init(s.w, s.h, cfg).ok());
    for (int i = 0; i < learn; ++i) {
      auto f = s.frame(false, false);
      REQUIRE(bg.learn(s.view(f)).ok());
    }
    REQUIRE(bg.finish_learning().ok());
    Image<std::uint8_t> mask(s.w, s.h);
    int n = 0;
    for (int i = 0; i < 20; ++i) {
      auto f = s.frame(false, false);
      REQUIRE(bg.classify(s.view(f), mask.view()).ok());
      n += count(mask, 0, s.w, 0, s.h);
    }
    return n;
  };
  const int short_paper = false_positives(30, 0);
  const int short_normalised = false_positives(30, 200);
  const int long_paper = false_positives(200, 0);
  INFO("false positives in 20 empty frames: 30 learned " << short_paper << ", normalised " << short_normalised
                                                         << ", 200 learned " << long_paper);
  CHECK(short_normalised * 2 < short_paper);
  CHECK(short_normalised < 3 * long_paper + 20);
}

TEST_CASE("classification: the person is foreground, the noisy background is not, shadows are background") {
  Synth s;
  BackgroundModel bg = learned(s);
  Image<std::uint8_t> mask(s.w, s.h);
  auto f = s.frame(true, true, 0.65);
  SilhouetteStats st;
  REQUIRE(bg.classify(s.view(f), mask.view(), &st).ok());
  const int person = count(mask, 10, 30, 8, 40);
  CHECK(person == 20 * 32);
  const int total = count(mask, 0, s.w, 0, s.h);
  CHECK(total - person <= 5);  // false positives outside the person
  CHECK(count(mask, 36, 56, 30, 44) == 0);  // the shadow patch
  CHECK(st.shadow_pixels > 100);  // those where the first test made them foreground
  CHECK(st.foreground_pixels == total);
  CHECK(st.x0 == 10);
  CHECK(st.x1 == 29);
  CHECK(st.y0 == 8);
  CHECK(st.y1 == 39);
}

TEST_CASE("shadow rules: the paper's literal T_s test keeps only faint shadows; off keeps none") {
  Synth s, s2, s3;
  BackgroundConfig cfg;
  cfg.shadow_rule = ShadowRule::kPaper;
  cfg.min_blob_area = 0;
  cfg.max_hole_area = 0;
  BackgroundModel paper = learned(s, cfg);
  Image<std::uint8_t> mask(s.w, s.h);
  auto dark = s.frame(false, true, 0.65);
  REQUIRE(paper.classify(s.view(dark), mask.view()).ok());
  const int paper_dark = count(mask, 36, 56, 30, 44);
  cfg.shadow_rule = ShadowRule::kChromatic;
  BackgroundModel chroma = learned(s2, cfg);
  REQUIRE(chroma.classify(s.view(dark), mask.view()).ok());
  const int chroma_dark = count(mask, 36, 56, 30, 44);
  cfg.shadow_rule = ShadowRule::kOff;
  BackgroundModel off = learned(s3, cfg);
  REQUIRE(off.classify(s.view(dark), mask.view()).ok());
  const int off_dark = count(mask, 36, 56, 30, 44);
  CHECK(chroma_dark <= 14);  // < 5 % of the 280 shadow pixels (noise at the edge of the chroma interval)
  CHECK(paper_dark > 100);       // a 35 % darkening is far beyond 1.2 T_Y
  CHECK(off_dark >= paper_dark);
}

TEST_CASE("adaptive update follows a slow illumination change of the background") {
  Synth s;
  BackgroundConfig cfg;
  cfg.adaptation_alpha = 0.1;
  BackgroundModel bg = learned(s, cfg);
  Image<std::uint8_t> mask(s.w, s.h);
  const std::uint16_t before = bg.mean_q8()[0];
  // Brighten by 4 % in small steps: the model follows, the mask stays empty.
  int last_fp = 0;
  for (int i = 1; i <= 40; ++i) {
    auto f = s.frame(false, false, 0.5, 1.0 + 0.001 * i);
    REQUIRE(bg.classify(s.view(f), mask.view()).ok());
    last_fp = count(mask, 0, s.w, 0, s.h);
  }
  CHECK(bg.mean_q8()[0] > before + 256);  // pixel (0,0): Y 90 -> ~93
  CHECK(last_fp <= 5);
  // Without adaptation the same drift produces false foreground.
  cfg.adapt = false;
  Synth s2;
  BackgroundModel fixed = learned(s2, cfg);
  const std::uint16_t fixed_before = fixed.mean_q8()[0];
  auto f = s.frame(false, false, 0.5, 1.06);
  REQUIRE(fixed.classify(s.view(f), mask.view()).ok());
  CHECK(fixed.mean_q8()[0] == fixed_before);
}

TEST_CASE("post-processing removes specks, fills small holes, keeps the rest") {
  MaskPostProcessor pp;
  REQUIRE(pp.init(40, 30).ok());
  Image<std::uint8_t> m(40, 30, 0);
  for (int y = 5; y < 25; ++y)
    for (int x = 5; x < 25; ++x) m.at(x, y) = 255;
  for (int y = 10; y < 12; ++y)
    for (int x = 10; x < 12; ++x) m.at(x, y) = 0;  // small hole (4 px)
  for (int y = 14; y < 22; ++y)
    for (int x = 14; x < 22; ++x) m.at(x, y) = 0;  // large hole (64 px)
  m.at(32, 3) = 255;                                // speck
  m.at(33, 4) = 255;                                // (8-connected to it)
  for (int y = 26; y < 30; ++y)
    for (int x = 30; x < 40; ++x) m.at(x, y) = 255;  // blob at the border (40 px)
  SilhouetteStats st;
  pp.apply(m.view(), 10, 20, st);
  CHECK(m.at(32, 3) == 0);
  CHECK(m.at(33, 4) == 0);
  CHECK(st.specks_removed == 1);
  CHECK(m.at(10, 10) == kFilledHole);  // foreground to the carving, no ray for the fit
  CHECK(m.at(11, 11) == kFilledHole);
  CHECK(m.at(9, 10) == kForeground);
  CHECK(m.at(15, 15) == 0);
  CHECK(st.holes_filled == 1);
  CHECK(m.at(35, 28) == 255);
  CHECK(st.foreground_pixels == 400 - 64 + 40);
  CHECK(m.at(0, 0) == 0);
}

TEST_CASE("doubtful background: shadow-rule pixels and removed specks are kDoubtful, the rest of the background 0") {
  // The fit's model-inside-the-silhouettes term counts kDoubtful as inside
  // (a skin-coloured forearm against the floor passes the shadow rule); the
  // carving counts it as background (docs/fitting.md, "Doubtful background").
  Synth s;
  BackgroundModel bg = learned(s);
  Image<std::uint8_t> mask(s.w, s.h);
  auto f = s.frame(true, true, 0.65);
  SilhouetteStats st;
  REQUIRE(bg.classify(s.view(f), mask.view(), &st).ok());
  int doubtful_in_shadow = 0, doubtful_elsewhere = 0, other_background = 0;
  for (int y = 0; y < s.h; ++y)
    for (int x = 0; x < s.w; ++x) {
      const std::uint8_t v = mask.at(x, y);
      CHECK((v == kBackground || v == kDoubtful || v == kFilledHole || v == kForeground));
      const bool in_shadow = x >= 36 && x < 56 && y >= 30 && y < 44;
      if (v == kDoubtful) ++(in_shadow ? doubtful_in_shadow : doubtful_elsewhere);
      if (v == kBackground && !in_shadow) ++other_background;
    }
  // Every pixel the shadow rule turned to background is doubtful, none of
  // the quiet background is. The few more in the patch failed the shadow
  // rule (noise at the edge of the chroma interval) and were removed as
  // specks: doubtful too.
  CHECK(doubtful_in_shadow >= static_cast<int>(st.shadow_pixels));
  CHECK(doubtful_in_shadow <= static_cast<int>(st.shadow_pixels) + 14);
  CHECK(doubtful_in_shadow > 100);
  CHECK(doubtful_elsewhere <= 5);  // specks of noise removed by the post-processing
  CHECK(other_background > s.w * s.h - 20 * 32 - 14 * 20 - 10);
  CHECK(count(mask, 36, 56, 30, 44) == 0);  // still background to the carving

  // The post-processing writes removed specks as the value it is given.
  MaskPostProcessor pp;
  REQUIRE(pp.init(40, 30).ok());
  Image<std::uint8_t> m(40, 30, 0);
  for (int y = 5; y < 25; ++y)
    for (int x = 5; x < 25; ++x) m.at(x, y) = kForeground;
  m.at(32, 3) = kForeground;  // a speck
  SilhouetteStats pst;
  pp.apply(m.view(), 10, 20, pst, kDoubtful);
  CHECK(m.at(32, 3) == kDoubtful);
  CHECK(pst.specks_removed == 1);
  CHECK(m.at(10, 10) == kForeground);
  CHECK(m.at(0, 0) == kBackground);
  CHECK_FALSE(is_foreground(kDoubtful));
  CHECK(is_foreground(kFilledHole));
  CHECK(is_foreground(kForeground));
}

TEST_CASE("bad input: sizes, strides, order of calls, parameters") {
  BackgroundModel bg;
  CHECK_FALSE(bg.init(63, 48, {}).ok());  // odd width (YUYV pairs)
  CHECK_FALSE(bg.init(0, 48, {}).ok());
  BackgroundConfig cfg;
  cfg.alpha_shadow = 0.5;
  CHECK_FALSE(bg.init(64, 48, cfg).ok());
  cfg = {};
  cfg.adaptation_alpha = 0.9;
  CHECK_FALSE(bg.init(64, 48, cfg).ok());
  cfg.adaptation_alpha = 0.5;  // the firmware setting's maximum
  CHECK(bg.init(64, 48, cfg).ok());
  REQUIRE(bg.init(64, 48, {}).ok());
  std::vector<std::uint8_t> f(64 * 48 * 2, 100), small(32 * 24 * 2, 100);
  Image<std::uint8_t> mask(64, 48), small_mask(32, 24);
  auto st = bg.classify({f.data(), 64, 48, 128}, mask.view());
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().text().find("not learned") != std::string::npos);
  CHECK_FALSE(bg.finish_learning().ok());
  st = bg.learn({small.data(), 32, 24, 64});
  REQUIRE_FALSE(st.ok());
  CHECK(st.error().text().find("32x24") != std::string::npos);
  CHECK_FALSE(bg.learn({f.data(), 64, 48, 100}).ok());  // stride < 2 * width: not YUYV
  CHECK_FALSE(bg.learn({nullptr, 64, 48, 128}).ok());
  REQUIRE(bg.learn({f.data(), 64, 48, 128}).ok());
  REQUIRE(bg.finish_learning().ok());
  CHECK(bg.classify({f.data(), 64, 48, 128}, mask.view()).ok());
  CHECK_FALSE(bg.classify({f.data(), 64, 48, 128}, small_mask.view()).ok());
  CHECK(BackgroundModel::check_format("YUYV", 640, 480, 640, 480).ok());
  CHECK_FALSE(BackgroundModel::check_format("MJPG", 640, 480, 640, 480).ok());
  CHECK_FALSE(BackgroundModel::check_format("YUYV", 320, 240, 640, 480).ok());
}

TEST_CASE("shadow region: the shadow rule applies where a shadow can fall, and only there") {
  Synth s, s2;
  BackgroundConfig cfg;
  cfg.min_blob_area = 0;
  cfg.max_hole_area = 0;
  BackgroundModel everywhere = learned(s, cfg);
  BackgroundModel regional = learned(s2, cfg);
  // The shadow patch is x 36..55, y 30..43: its left half may hold a shadow.
  Image<std::uint8_t> region(s.w, s.h);
  for (int y = 0; y < s.h; ++y)
    for (int x = 0; x < s.w; ++x) region.at(x, y) = x < 46 ? 1 : 0;
  REQUIRE(regional.set_shadow_region(ConstMaskView{region.data(), s.w, s.h, s.w}).ok());
  Image<std::uint8_t> m_all(s.w, s.h), m_reg(s.w, s.h), m_ref(s.w, s.h);
  auto dark = s.frame(false, true, 0.65);
  REQUIRE(everywhere.classify(s.view(dark), m_all.view()).ok());
  REQUIRE(regional.classify(s.view(dark), m_reg.view()).ok());
  CHECK(count(m_all, 36, 56, 30, 44) <= 14);   // all shadow (as in the test above)
  CHECK(count(m_reg, 36, 46, 30, 44) <= 7);    // inside the region: still shadow
  CHECK(count(m_reg, 46, 56, 30, 44) >= 130);  // outside: darker, similar colour, but foreground (of 140)
  // The reference implementation honours the region bit for bit.
  Synth s3;
  BackgroundModel reference = learned(s3, cfg);
  REQUIRE(reference.set_shadow_region(ConstMaskView{region.data(), s.w, s.h, s.w}).ok());
  REQUIRE(reference.classify_reference(s.view(dark), m_ref.view()).ok());
  for (int i = 0; i < s.w * s.h; ++i) REQUIRE(m_ref.data()[i] == m_reg.data()[i]);
  // A region of the wrong size is an error naming both sizes.
  Image<std::uint8_t> small(8, 8);
  auto bad = regional.set_shadow_region(ConstMaskView{small.data(), 8, 8, 8});
  REQUIRE_FALSE(bad.ok());
  CHECK(bad.error().text().find("8x8") != std::string::npos);
}

TEST_CASE("floor shadow region: the floor around the active area, not the walls or the sky") {
  Camera cam;
  cam.name = "side";
  cam.intrinsics = {64, 48, 40, 40, 31.5, 23.5, 0, 0};
  cam.world_T_camera = look_at({5.0, 0.0, 1.5}, {0.0, 0.0, 1.0}, {0, 0, 1});
  Box3 area;
  area.min = {-2, -2, 0};
  area.max = {2, 2, 2.2};
  Image<std::uint8_t> region(64, 48);
  REQUIRE(floor_shadow_region(cam, area, 1.0, region.view()).ok());
  // The top row looks above the horizon (the wall behind): no shadow there.
  for (int x = 0; x < 64; ++x) CHECK(region.at(x, 0) == 0);
  // The bottom row's centre looks at the floor about 2.5 m in front of the
  // camera (x ~ 2.5, inside the area grown by 1 m).
  CHECK(region.at(32, 47) == 1);
  // The pixel that sees the area's centre at floor level is in the region.
  Eigen::Vector2d px;
  REQUIRE(cam.project({0.0, 0.0, 0.0}, px));
  CHECK(region.at(static_cast<int>(std::lround(px.x())), static_cast<int>(std::lround(px.y()))) == 1);
  // With no margin, a floor point 2.5 m beyond the area's far edge is out.
  Eigen::Vector2d far_px;
  REQUIRE(cam.project({-4.5, 0.0, 0.0}, far_px));
  REQUIRE(floor_shadow_region(cam, area, 0.0, region.view()).ok());
  if (far_px.y() >= 0 && far_px.y() < 48) CHECK(region.at(32, static_cast<int>(std::lround(far_px.y()))) == 0);
  Image<std::uint8_t> wrong(10, 10);
  CHECK_FALSE(floor_shadow_region(cam, area, 1.0, wrong.view()).ok());
  // use_floor_shadow_region with a negative margin leaves the model's region
  // as init() made it (every pixel): a shadow stays background anywhere.
  Synth s;
  s.w = 64;
  s.h = 48;
  BackgroundConfig cfg;
  cfg.min_blob_area = 0;
  cfg.max_hole_area = 0;
  BackgroundModel bg = learned(s, cfg);
  REQUIRE(use_floor_shadow_region(bg, cam, area, -1.0).ok());
  Image<std::uint8_t> mask(s.w, s.h);
  auto dark = s.frame(false, true, 0.65);
  REQUIRE(bg.classify(s.view(dark), mask.view()).ok());
  CHECK(count(mask, 36, 56, 30, 44) <= 14);
}

TEST_CASE("4:2:2 pairs: a background pixel whose Y noise crosses T beside a body pixel stays background") {
  // The camera averages U and V over a pixel pair. At the body's edge the
  // pair (background, body) carries half the body's chroma difference, and
  // when the background pixel's Y noise also crosses T_Y the paper's rule
  // makes it foreground: a 1-px fringe (docs/silhouettes-carving.md, "The
  // 4:2:2 fringe"). With pair_luma_attribution (the default) its Y, failing
  // by less than luma_only_factor * T_Y beside one failing by more, counts
  // as passing, and the pair's chroma is the body pixel's.
  Synth s;
  s.noise = 0;  // T = min_threshold (2 levels): a Y 2 levels off fails, weakly
  const int x_bg = 10, x_body = 11;  // one pair
  auto edge_frame = [&]() {
    auto f = s.frame(false, false);
    for (int y = 8; y < 40; ++y) {
      std::uint8_t* pair = f.data() + (static_cast<std::size_t>(y) * s.w + x_bg) * 2;
      pair[0] = static_cast<std::uint8_t>(pair[0] + 2);  // weak: T <= |dY| < 1.5 T
      pair[2] = 160;                                             // the body pixel
      pair[1] = static_cast<std::uint8_t>((pair[1] + 90 + 1) / 2);  // chroma averaged over the pair
      pair[3] = static_cast<std::uint8_t>((pair[3] + 170 + 1) / 2);
    }
    return f;
  };
  auto f = edge_frame();
  for (bool attribute : {true, false}) {
    BackgroundConfig cfg;
    cfg.min_blob_area = 0;
    cfg.max_hole_area = 0;
    cfg.pair_luma_attribution = attribute;
    CHECK(BackgroundConfig{}.pair_luma_attribution);
    Synth learn = s;
    BackgroundModel fast = learned(learn, cfg);
    Synth learn2 = s;
    BackgroundModel reference = learned(learn2, cfg);
    Image<std::uint8_t> m(s.w, s.h), m_ref(s.w, s.h);
    REQUIRE(fast.classify(s.view(f), m.view()).ok());
    REQUIRE(reference.classify_reference(s.view(f), m_ref.view()).ok());
    for (int i = 0; i < s.w * s.h; ++i) REQUIRE(m_ref.data()[i] == m.data()[i]);
    INFO("pair_luma_attribution " << attribute);
    CHECK(count(m, x_body, x_body + 1, 8, 40) == 32);            // the body pixel, every row
    CHECK(count(m, x_bg, x_bg + 1, 8, 40) == (attribute ? 0 : 32));  // the background one
    CHECK(count(m, 0, s.w, 0, s.h) == (attribute ? 32 : 64));
  }
}
