#pragma once
// Silhouettes from a per-pixel YUV background model (Bottino & Laurentini
// 2001, section 3.2), working directly on the cameras' YUYV 4:2:2 frames in
// integer / fixed-point arithmetic, with no allocation after init().
//
// Use (one BackgroundModel per camera):
//   hullcap::BackgroundModel bg;
//   if (auto st = bg.init(640, 480, {}); !st) fail(st.error());   // sizes every buffer
//   for (200 empty frames) bg.learn(frame);                       // Status (size check)
//   bg.finish_learning();                                         // mu_c, T_c
//   hullcap::Image<uint8_t> mask(640, 480);
//   bg.classify(frame, mask.view());   // mask 0/255 (128: a filled hole, 1: doubtful), post-processed; updates mu
//
// The model (paper):
//   learning: per pixel and component c in {Y, U, V}: mean mu_c and extremes
//     n_c,max, n_c,min over the empty frames;
//     T_c = alpha_tol * max(n_c,max - mu_c, mu_c - n_c,min), floored at
//     min_threshold (a pixel that never moved during learning would otherwise
//     have T = 0 and flip on the first noise step).
//     Extension: the extremes of N noisy frames grow with N (for Gaussian
//     noise the expected largest deviation is 2.3 sigma over 30 frames, 3.0
//     sigma over 200), so T_c is scaled by E_max(reference_frames) /
//     E_max(N) (learning_threshold_scale()): a short learning then gives
//     the false-positive rate of a reference-length one (30 frames alone:
//     5 times the specks of 200). reference_frames = 0 is the paper's rule.
//   test (1): |p_c - mu_c| < T_c. Foreground when (1) fails for both U and V,
//     or for Y and at least one of U, V.
//   shadow: a foreground pixel that is darker than expected and of similar
//     colour is tested again (see ShadowRule), background if it passes.
//   adaptation: background pixels (not shadow pixels: a shadow moves with the
//     performer, it is not a change of the scene's light) update
//     mu_t = alpha * p + (1 - alpha) * mu_{t-1}.
//   post-processing: foreground specks (8-connected components) smaller than
//     min_blob_area are removed; background holes (4-connected components
//     that do not touch the image border) up to max_hole_area are filled,
//     with kFilledHole (128), not kForeground: a hole is a body part the
//     colour of the background or a real gap between limbs, and the fit
//     casts no viewing ray through one (image.hpp).
//   doubtful background: pixels that failed (1) but ended as background
//     (the shadow rule, a removed speck) are marked kDoubtful, after the
//     adaptive update (which treats them as the background they are): the
//     fit's model-inside-the-silhouettes term does not count them as
//     background (image.hpp).
//     Both by run-length connected components (cost ~ number of runs).
//
// YUYV: bytes Y0 U Y1 V per pixel pair; the chroma model is per pair (as the
// camera delivers it), the luma model per pixel. Means are kept in Q8 fixed
// point (value * 256, uint16), thresholds too.
// Speed: classify() runs branch-free row kernels the compiler vectorizes
// (the build's baseline: SSE2 on x86-64, NEON on aarch64; on x86-64 also
// AVX2 and AVX-512 builds of the same code, chosen at init(), see
// SimdLevel). classify_reference() and MaskPostProcessor::apply_reference()
// are the first implementation, kept as the bit-identical reference
// (tests/core/test_silhouette_reference.cpp).
// docs/silhouettes-carving.md has the measured defaults and the evaluation.

#include <cstddef>
#include <cstdint>
#include <string_view>
#include <vector>

#include "hullcap/core/camera.hpp"
#include "hullcap/core/image.hpp"
#include "hullcap/core/result.hpp"
#include "hullcap/core/rig.hpp"

namespace hullcap {

enum class ShadowRule : std::uint8_t {
  // Off: no shadow test (the classification rule alone).
  kOff,
  // Paper, literally: a foreground pixel darker than mu_Y whose U and V pass
  // (1) with the widened thresholds alpha_shadow * T_U, alpha_shadow * T_V is
  // tested again on Y with T_s = alpha_shadow * T_Y; foreground only if that
  // also fails. Catches only faint shadows.
  kPaper,
  // Default: "similar colour but darker" read as a darkening of the expected
  // colour: luma ratio r = (p_Y - 16) / (mu_Y - 16) in [shadow_min_ratio, 1)
  // in [shadow_min_ratio, shadow_max_ratio] and each chroma offset p_c - 128
  // between r (mu_c - 128) and mu_c - 128 (a shadow lowers the chroma at
  // most as much as the luma) within T_c + shadow_chroma_slack; then it is
  // shadow (background). The paper's T_s test on Y is kept for faint shadows.
  kChromatic,
};

// Which build of the row kernels classify() runs. All give identical
// results (integer arithmetic). kAuto: on x86-64 the widest the CPU has
// (AVX-512 BW/VL, else AVX2, else the baseline); elsewhere the baseline
// (NEON on aarch64). kBaseline: the build's own instruction set (SSE2 on
// x86-64). kAvx2: AVX2 if the CPU has it, else the baseline.
enum class SimdLevel : std::uint8_t { kAuto, kBaseline, kAvx2 };

struct BackgroundConfig {
  double alpha_tol = 0.9;          // tolerance factor of T_c (paper: < 1)
  double alpha_shadow = 1.2;       // T_s = alpha_shadow * T_Y (paper: 1.2); [1, 8]
  double adaptation_alpha = 0.02;  // mu_t = alpha p + (1 - alpha) mu_{t-1}; [0, 0.5]
  int learning_frames = 200;       // empty frames the caller means to give (info/validation)
  double min_threshold = 2.0;      // floor of T_c in 8-bit levels
  // T_c as if learned from this many frames (see the comment at the top).
  // 0 = the paper's rule (T_c from the learned frames' own extremes); the
  // box sets 200, its background.frames default.
  int reference_frames = 0;
  // Extension (0 = the paper's rule exactly): a pixel whose Y alone fails by
  // more than luma_only_factor * T_Y is foreground too (unless it passes the
  // shadow test). The paper's rule misses grey clothes in front of a grey
  // floor, where only the luma differs.
  double luma_only_factor = 1.5;   // 0 or 1 .. 8
  // Extension (needs luma_only_factor): in a pixel pair where one pixel's Y
  // fails by luma_only_factor * T_Y and the other's by less, the pair's
  // chroma difference is the first pixel's, and the second counts as
  // passing Y for it. At the body's edge the second is mostly background
  // whose Y noise crossed T_Y (docs/silhouettes-carving.md, "The 4:2:2
  // fringe"). false: a Y that fails is the pixel's own, however little.
  bool pair_luma_attribution = true;
  ShadowRule shadow_rule = ShadowRule::kChromatic;
  double shadow_min_ratio = 0.5;   // darkest shadow accepted (luma ratio; bracket the room's ambient share)
  double shadow_max_ratio = 0.75;  // faintest shadow accepted by the chromatic test (luma ratio)
  double shadow_chroma_slack = 0.0;  // extra chroma tolerance in levels (kChromatic)
  // Post-processing (0 disables each).
  int min_blob_area = 60;          // foreground components smaller than this are removed
  int max_hole_area = 400;         // enclosed background holes up to this are filled
  bool adapt = true;               // run the adaptive update in classify()
  // The update runs on every update_interval-th row per frame (rows taken in
  // turn, alpha raised to 1 - (1 - alpha)^interval): the same filter per
  // pixel at a quarter of the memory traffic. 1 = every row, every frame.
  int update_interval = 4;
  SimdLevel simd = SimdLevel::kAuto;  // kernels for classify() (same results either way)
};

// E[largest |deviation|] of n Gaussian samples (unit sigma) divided by the
// same over `learned` samples: the factor finish_learning() applies to T_c.
// 1 when reference == 0 or reference == learned.
double learning_threshold_scale(int learned, int reference);

// What classify() saw in one frame.
struct SilhouetteStats {
  int foreground_pixels = 0;   // after post-processing
  int raw_foreground = 0;      // before post-processing
  int shadow_pixels = 0;       // pixels the shadow rule turned to background
  int specks_removed = 0;      // foreground components removed
  int holes_filled = 0;        // background holes filled
  bool runs_overflow = false;  // post-processing skipped: more runs than capacity
  // Bounding box of the foreground (x0 > x1 when empty), inclusive.
  int x0 = 0, y0 = 0, x1 = -1, y1 = -1;
};

// Connected-component post-processing of a 0/255 mask in place (filled holes
// become kFilledHole), on caller
// buffers sized once (run-length union-find; no allocation in apply()).
class MaskPostProcessor {
 public:
  Status init(int width, int height);
  // Removes foreground components (8-connected) with area < min_blob_area and
  // fills background components (4-connected) not touching the border with
  // area <= max_hole_area (with kFilledHole). Fills stats' specks/holes/foreground/bbox fields.
  // Removed specks become speck_value (BackgroundModel::classify: kDoubtful).
  // The mask must hold no kDoubtful yet (it is read as foreground here).
  void apply(MaskView mask, int min_blob_area, int max_hole_area, SilhouetteStats& stats,
             std::uint8_t speck_value = kBackground);
  // The first implementation of apply() (silhouette_reference.cpp): same
  // result, kept as the reference of tests and `hullcap bench`.
  void apply_reference(MaskView mask, int min_blob_area, int max_hole_area, SilhouetteStats& stats,
                       std::uint8_t speck_value = kBackground);

 private:
  struct Run {
    std::int32_t x0, x1;  // [x0, x1)
    std::int32_t y;
    std::int32_t parent;  // union-find (index into runs)
  };
  int find(int i);
  void unite(int a, int b);
  void flatten(int begin, int end);
  int label(bool foreground, bool eight_connected, int max_runs_needed);
  int width_ = 0, height_ = 0;
  std::vector<Run> runs_;
  std::vector<std::int32_t> row_start_;  // first run of each row (+1 sentinel)
  std::vector<std::int32_t> area_;       // per run (root holds the component's area)
  std::vector<std::uint8_t> touches_border_;
  MaskView mask_{};
};

// The pixels of `camera` whose viewing ray meets the floor (z = area.min.z)
// within area's footprint grown by margin_m on every side: where the
// performer's cast shadows fall (BackgroundModel::set_shadow_region). out is
// 1 there, 0 elsewhere. Errors: out not the camera's image size.
Status floor_shadow_region(const Camera& camera, const Box3& area, double margin_m, MaskView out);
// The margin the box and the eval use around the rig's active area: a cast
// shadow reaches a body height times the key light's slope past the feet
// (the studio's light: 1.8 m x 0.54, about 1 m); margins of 0.5-2 m gave
// the fit the same figures (docs/silhouettes-carving.md, "Shadows on the
// floor only").
inline constexpr double kShadowFloorMarginM = 1.0;

class BackgroundModel {
 public:
  // Sizes every buffer for width x height frames (width even). Errors: odd or
  // non-positive size, a parameter out of range (alpha_tol not in (0, 4],
  // alpha_shadow < 1, adaptation_alpha not in [0, 0.5], ...).
  Status init(int width, int height, const BackgroundConfig& config);

  // A frame of the right size and layout? (width, height, stride >= 2 width,
  // data non-null). The caller checks the pixel format ("YUYV") with
  // check_format() when it configures the camera.
  Status check_frame(const YuyvView& frame) const;
  static Status check_format(std::string_view fourcc, int width, int height, int expected_width,
                             int expected_height);

  // Learning: restart, accumulate empty-scene frames, then compute mu and T.
  void begin_learning();
  Status learn(const YuyvView& empty_frame);
  Status finish_learning();  // error when no frame was learned
  int learned_frames() const { return learned_; }
  bool ready() const { return ready_; }

  // Classifies a frame into mask (0/255, filled holes 128, doubtful 1; width x height), post-processes it
  // and updates the background (config.adapt). Errors only for a frame or
  // mask of the wrong size or a model that has not learned.
  Status classify(const YuyvView& frame, MaskView mask, SilhouetteStats* stats = nullptr);
  // The first implementation of classify() (silhouette_reference.cpp), kept
  // as the reference: same model state, bit-identical results, slower. For
  // tests and `hullcap bench`.
  Status classify_reference(const YuyvView& frame, MaskView mask, SilhouetteStats* stats = nullptr);
  // Where a cast shadow can fall (non-zero) in this camera's image: the
  // shadow rule turns a darker pixel of similar colour to background only
  // there, and leaves it foreground elsewhere. Default (after init): every
  // pixel. A body part close to the background's colour and darker (grey
  // sleeves in front of a grey wall) then stays foreground where the
  // background is a wall; floor_shadow_region() gives the floor around the
  // performer. Errors: a region of the wrong size. Copies it (no allocation).
  Status set_shadow_region(ConstMaskView region);
  // "avx512", "avx2" or "baseline": the row kernels init() chose (config().simd).
  const char* kernel_name() const;

  int width() const { return width_; }
  int height() const { return height_; }
  const BackgroundConfig& config() const { return config_; }

  // Model inspection (YUYV byte layout: index 2 * (y * width + x) + k,
  // k = 0 Y0, 1 U, 2 Y1, 3 V within each pixel pair). Means in Q8 (value *
  // 256), thresholds T_c in Q2 (value * 4, at most 63.75 levels).
  const std::vector<std::uint16_t>& mean_q8() const { return mean_q8_; }
  const std::vector<std::uint8_t>& threshold_q2() const { return thr_q2_; }

 private:
  BackgroundConfig config_{};
  int width_ = 0, height_ = 0;
  int learned_ = 0;
  bool ready_ = false;
  // Per YUYV byte (2 * width * height).
  std::vector<std::uint16_t> mean_q8_;
  std::vector<std::uint8_t> thr_q2_;      // T_c in Q2 (alpha_shadow, luma factor applied on the fly)
  std::vector<std::uint32_t> sum_;        // learning
  std::vector<std::uint8_t> min_, max_;   // learning
  // Per row scratch: per YUYV byte bit0 = (1) fails, bit1 = darker than mu.
  std::vector<std::uint8_t> flags_;
  std::vector<std::uint8_t> shadow_;  // per pixel: the shadow rule made it background
  std::vector<std::uint8_t> shadow_region_;  // per pixel: 1 = a shadow may fall here
  std::vector<std::uint8_t> shadow_rows_;  // per row: shadow_ has marks to clear
  std::vector<std::uint8_t> update_;  // per row scratch: YUYV bytes to adapt
  std::vector<std::uint8_t> cand_;    // per row scratch: pairs to test for shadow
  std::uint32_t frame_counter_ = 0;
  int update_interval_ = 4;  // effective interval (smaller when alpha is large)
  std::uint16_t alpha_shadow_q4_ = 19;
  std::uint16_t luma_factor_q4_ = 24;
  MaskPostProcessor post_;
  // Row kernels (silhouette.cpp), chosen in init().
  using ClassifyRowFn = std::uint32_t (*)(const std::uint8_t*, const std::uint16_t*, const std::uint8_t*, std::uint8_t*,
                                          std::uint8_t*, int, std::int16_t, std::uint32_t, std::uint32_t, std::uint32_t);
  using AdaptRowFn = void (*)(const std::uint8_t*, std::uint16_t*, const std::uint8_t*, const std::uint8_t*,
                              std::uint8_t*, int, std::uint16_t);
  ClassifyRowFn classify_row_ = nullptr;
  AdaptRowFn adapt_row_ = nullptr;
  const char* kernel_name_ = "baseline";
  // Per row (update rows of the current frame): the pairs [first, last)
  // whose adaptation waits for the post-processed mask.
  std::vector<std::int32_t> deferred_;
  bool chromatic_shadow(const std::uint8_t* pp, const std::uint16_t* mp, const std::uint8_t* tp, int yi) const;
  void resolve_shadows(int y, const std::uint8_t* p, const std::uint16_t* mu, const std::uint8_t* t, std::uint8_t* mrow,
                       std::uint8_t* sh, int pairs, int& shadow_count);
  static constexpr int kPrefetchRows = 2;
  void adapt_early(int y, const std::uint8_t* p, const std::uint8_t* mrow, const std::uint8_t* sh, int pairs,
                   bool any_foreground);
  // Shadow-rule pixels still background after the post-processing become kDoubtful.
  void mark_doubtful_shadows(MaskView mask) const;
  std::int32_t alpha_q16_ = 0;  // adaptation alpha in Q16
  std::int32_t min_ratio_q8_ = 0;
  std::int32_t max_ratio_q8_ = 256;
  std::int32_t slack_q8_ = 0;
};

// floor_shadow_region() then set_shadow_region(), for start-up code (it
// allocates the region's scratch image). margin_m < 0: the model keeps its
// region (after init(): every pixel), as when shadows may fall anywhere.
Status use_floor_shadow_region(BackgroundModel& model, const Camera& camera, const Box3& area, double margin_m);

}  // namespace hullcap
