// `hullcap eval-silhouettes`: the background model (paper section 3.2)
// against the studio's ground-truth masks, side by side with OpenCV's
// BackgroundSubtractorMOG2 on the very same frames.
#include <opencv2/imgproc.hpp>
#include <opencv2/video/background_segm.hpp>

#include <algorithm>
#include <cstdio>
#include <string>
#include <vector>

#include "bench.hpp"
#include "command.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/core/silhouette.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"
#include "hullcap/sim/studio.hpp"
#include "render_util.hpp"

namespace hullcap::tools {
namespace {

struct Counts {
  double tp = 0, fp = 0, fn = 0;
  double f1_sum = 0;
  int f1_frames = 0;
  double shadow_total = 0, shadow_bg = 0;
  // Foreground: pred >= lowest (ours: any non-zero, filled holes included,
  // as the carving sees it; MOG2: 255, its shadows are 127).
  void add_frame(const std::uint8_t* pred, const std::uint8_t* truth, const std::uint8_t* shadow, int n,
                 std::uint8_t lowest) {
    double t = 0, f = 0, m = 0;
    for (int i = 0; i < n; ++i) {
      const bool p = pred[i] >= lowest;
      const bool g = truth[i] != 0;
      t += p && g;
      f += p && !g;
      m += !p && g;
      if (shadow[i]) {
        shadow_total += 1;
        shadow_bg += !p;
      }
    }
    tp += t;
    fp += f;
    fn += m;
    if (t + f + m > 0) {
      f1_sum += 2 * t / (2 * t + f + m);
      ++f1_frames;
    }
  }
  double precision() const { return tp + fp > 0 ? tp / (tp + fp) : 1; }
  double recall() const { return tp + fn > 0 ? tp / (tp + fn) : 1; }
  double f1() const { return f1_frames ? f1_sum / f1_frames : 1; }
  double shadow_fraction() const { return shadow_total > 0 ? shadow_bg / shadow_total : 1; }
  void merge(const Counts& o) {
    tp += o.tp, fp += o.fp, fn += o.fn, f1_sum += o.f1_sum, f1_frames += o.f1_frames;
    shadow_total += o.shadow_total, shadow_bg += o.shadow_bg;
  }
};

std::string fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

int run_eval_silhouettes(Args& args) {
  if (args.help_requested()) {
    std::printf(
        "usage: hullcap eval-silhouettes --sequence NAME [--json OUT] [--png OUT]\n"
        "         [--frames N] [--learn N] [--rig FILE] [--seed N] [--no-mog2]\n"
        "         [--alpha-tol X] [--alpha-shadow X] [--shadow-rule off|paper|chromatic]\n"
        "         [--min-blob N] [--max-hole N] [--noise SIGMA] [--drift]\n"
        "         [--luma-factor X] [--shadow-min-ratio R] [--shadow-max-ratio R] [--shadow-slack L]\n"
        "         [--shadow-floor-margin M]  (shadows only on the floor within M metres of the\n"
        "                                     rig's active area, the box's default 1; -1: anywhere)\n"
        "Renders the sequence in the studio (N empty frames to learn, then the\n"
        "sequence with cast shadows and sensor noise), classifies every frame with\n"
        "the paper's background model and with OpenCV's MOG2 (shadow detection on,\n"
        "trained on the same empty frames; its shadow label counts as background)\n"
        "and compares both with the ground-truth masks: precision, recall, F1 per\n"
        "camera; the share of ground-truth cast-shadow pixels called background.\n"
        "JSON keys: f1, mog2_f1, shadow_background_fraction, mog2_shadow_background_fraction,\n"
        "precision, recall, per_camera, ms_per_frame_ours, ms_per_frame_mog2.\n");
    return 0;
  }
  const auto sequence = args.value("sequence");
  const auto json_out = args.value("json");
  const auto png_out = args.value("png");
  const auto frames_opt = args.integer("frames", 1, 100000);
  const int learn = static_cast<int>(args.integer("learn", 1, 5000).value_or(200));
  const std::string rig_path = args.value_or("rig", hal::default_rig_path());
  const long seed = args.integer("seed", 0, 1L << 40).value_or(1);
  const bool no_mog2 = args.flag("no-mog2");
  BackgroundConfig bc;
  bc.alpha_tol = args.number("alpha-tol", 0.01, 4).value_or(bc.alpha_tol);
  bc.alpha_shadow = args.number("alpha-shadow", 1, 8).value_or(bc.alpha_shadow);
  bc.min_blob_area = static_cast<int>(args.integer("min-blob", 0, 1000000).value_or(bc.min_blob_area));
  bc.max_hole_area = static_cast<int>(args.integer("max-hole", 0, 1000000).value_or(bc.max_hole_area));
  bc.min_threshold = args.number("min-threshold", 0, 64).value_or(bc.min_threshold);
  bc.shadow_min_ratio = args.number("shadow-min-ratio", 0, 0.99).value_or(bc.shadow_min_ratio);
  bc.shadow_max_ratio = args.number("shadow-max-ratio", 0.01, 1).value_or(bc.shadow_max_ratio);
  bc.shadow_chroma_slack = args.number("shadow-slack", 0, 64).value_or(bc.shadow_chroma_slack);
  bc.luma_only_factor = args.number("luma-factor", 0, 64).value_or(bc.luma_only_factor);
  const std::string rule = args.value_or("shadow-rule", "chromatic");
  // Shadows on the floor within this margin of the rig's active area (the
  // box's default); < 0: anywhere in the image.
  const double shadow_margin = args.number("shadow-floor-margin", -1, 100).value_or(kShadowFloorMarginM);
  sim::StudioOptions so;
  so.noise_sigma = args.number("noise", 0, 50).value_or(so.noise_sigma);
  so.illumination_drift = args.flag("drift");
  if (!args.finish()) return usage_error(args, args.error());
  if (!sequence) return usage_error(args, "--sequence NAME is required (hullcap eval-silhouettes --help)");
  if (rule == "off") bc.shadow_rule = ShadowRule::kOff;
  else if (rule == "paper") bc.shadow_rule = ShadowRule::kPaper;
  else if (rule == "chromatic") bc.shadow_rule = ShadowRule::kChromatic;
  else return usage_error(args, "--shadow-rule: expected off, paper or chromatic, got '" + rule + "'");
  bc.learning_frames = learn;
  so.seed = static_cast<std::uint64_t>(seed);

  auto rig = hal::load_rig_file(rig_path);
  if (!rig) return input_error(rig.error().text());
  auto motion = sim::load_benchmark_sequence(*sequence, shared_dir());
  if (!motion) return input_error(motion.error().text());
  sim::Studio studio;
  if (auto st = studio.init(*rig, motion->shape, so); !st) return input_error(st.error().text());
  const int cams = studio.camera_count();
  const int frames = std::min<int>(static_cast<int>(motion->poses.size()),
                                   frames_opt ? static_cast<int>(*frames_opt) : static_cast<int>(motion->poses.size()));

  std::vector<BackgroundModel> models(cams);
  std::vector<cv::Ptr<cv::BackgroundSubtractorMOG2>> mog(cams);
  std::vector<Counts> ours(cams), theirs(cams);
  std::vector<double> ms_ours, ms_mog;
  cv::Mat sheet_frame, sheet_truth, sheet_ours, sheet_mog;
  const int sheet_frame_index = frames / 2;
  const int sheet_camera = 0;

  ProgressBar bar("eval-silhouettes " + *sequence, static_cast<long>(cams) * (learn + frames));
  long done = 0;
  for (int c = 0; c < cams; ++c) {
    const int w = studio.width(c), h = studio.height(c);
    if (auto st = models[c].init(w, h, bc); !st) return input_error(st.error().text());
    if (auto st = use_floor_shadow_region(models[c], rig->cameras[c], rig->active_volume, shadow_margin); !st)
      return input_error(st.error().text());
    if (!no_mog2) mog[c] = cv::createBackgroundSubtractorMOG2(learn, 16.0, true);
    std::vector<std::uint8_t> yuyv(studio.frame_bytes(c));
    const YuyvView view{yuyv.data(), w, h, 2 * static_cast<std::ptrdiff_t>(w)};
    cv::Mat fg_mog;
    for (int i = 0; i < learn; ++i) {
      studio.render_empty(c, i, yuyv.data());
      if (auto st = models[c].learn(view); !st) return input_error(st.error().text());
      if (!no_mog2) mog[c]->apply(yuyv_to_bgr(yuyv.data(), w, h), fg_mog);
      bar.update(++done);
    }
    if (auto st = models[c].finish_learning(); !st) return input_error(st.error().text());
    Image<std::uint8_t> truth(w, h), shadow(w, h), mask(w, h);
    for (int f = 0; f < frames; ++f) {
      studio.render(c, motion->poses[f], learn + f, yuyv.data(), truth.view(), shadow.view());
      bench::Stopwatch sw;
      if (auto st = models[c].classify(view, mask.view()); !st) return input_error(st.error().text());
      ms_ours.push_back(sw.elapsed_ms());
      ours[c].add_frame(mask.data(), truth.data(), shadow.data(), w * h, kDoubtful + 1);  // kDoubtful is background
      cv::Mat bgr;
      if (!no_mog2) {
        bgr = yuyv_to_bgr(yuyv.data(), w, h);
        sw.restart();
        mog[c]->apply(bgr, fg_mog);
        ms_mog.push_back(sw.elapsed_ms());
        if (!fg_mog.isContinuous()) fg_mog = fg_mog.clone();
        theirs[c].add_frame(fg_mog.data, truth.data(), shadow.data(), w * h, 255);
      }
      if (png_out && c == sheet_camera && f == sheet_frame_index) {
        sheet_frame = bgr.empty() ? yuyv_to_bgr(yuyv.data(), w, h) : bgr.clone();
        auto to_bgr = [&](const std::uint8_t* data) {
          cv::Mat m(h, w, CV_8UC1, const_cast<std::uint8_t*>(data)), out;
          cv::cvtColor(m, out, cv::COLOR_GRAY2BGR);
          return out;
        };
        sheet_truth = to_bgr(truth.data());
        // Shadow in the truth picture: dark blue.
        for (int y = 0; y < h; ++y)
          for (int x = 0; x < w; ++x)
            if (shadow.at(x, y)) sheet_truth.at<cv::Vec3b>(y, x) = cv::Vec3b(120, 40, 0);
        sheet_ours = to_bgr(mask.data());
        // Errors: red = false foreground, green = missed.
        for (int y = 0; y < h; ++y)
          for (int x = 0; x < w; ++x) {
            const bool p = is_foreground(mask.at(x, y)), g = truth.at(x, y) != 0;
            if (p && !g) sheet_ours.at<cv::Vec3b>(y, x) = cv::Vec3b(0, 0, 255);
            if (!p && g) sheet_ours.at<cv::Vec3b>(y, x) = cv::Vec3b(0, 200, 0);
          }
        if (!no_mog2) {
          sheet_mog = fg_mog.clone();
          cv::Mat tmp;
          cv::cvtColor(sheet_mog, tmp, cv::COLOR_GRAY2BGR);
          sheet_mog = tmp;
        }
      }
      bar.update(++done);
    }
  }
  bar.finish();

  Counts all_ours, all_mog;
  std::printf("eval-silhouettes %s: %d frames x %d cameras, %d empty frames learned, noise %.1f, shadows on\n",
              sequence->c_str(), frames, cams, learn, so.noise_sigma);
  std::printf("  alpha_tol %.2f  alpha_shadow %.2f  shadow rule %s  ratio [%.2f, %.2f]  slack %.1f  luma factor %.1f  min blob %d  max hole %d\n",
              bc.alpha_tol, bc.alpha_shadow, rule.c_str(), bc.shadow_min_ratio, bc.shadow_max_ratio,
              bc.shadow_chroma_slack, bc.luma_only_factor, bc.min_blob_area, bc.max_hole_area);
  std::printf("  %-6s %9s %9s %9s %9s %9s   %9s %9s %9s %9s\n", "camera", "prec", "recall", "F1", "shadow_bg", "", "MOG2 prec",
              "recall", "F1", "shadow_bg");
  JsonValue per_camera = JsonValue::new_array();
  for (int c = 0; c < cams; ++c) {
    all_ours.merge(ours[c]);
    all_mog.merge(theirs[c]);
    std::printf("  %-6s %9.4f %9.4f %9.4f %9.4f %9s   %9.4f %9.4f %9.4f %9.4f\n", rig->cameras[c].name.c_str(),
                ours[c].precision(), ours[c].recall(), ours[c].f1(), ours[c].shadow_fraction(), "",
                no_mog2 ? 0.0 : theirs[c].precision(), no_mog2 ? 0.0 : theirs[c].recall(), no_mog2 ? 0.0 : theirs[c].f1(),
                no_mog2 ? 0.0 : theirs[c].shadow_fraction());
    JsonValue o = JsonValue::new_object();
    o.set("camera", rig->cameras[c].name);
    o.set("precision", ours[c].precision());
    o.set("recall", ours[c].recall());
    o.set("f1", ours[c].f1());
    o.set("shadow_background_fraction", ours[c].shadow_fraction());
    if (!no_mog2) {
      o.set("mog2_precision", theirs[c].precision());
      o.set("mog2_recall", theirs[c].recall());
      o.set("mog2_f1", theirs[c].f1());
      o.set("mog2_shadow_background_fraction", theirs[c].shadow_fraction());
    }
    per_camera.push(std::move(o));
  }
  const auto so_ms = bench::summarize(ms_ours), mog_ms = bench::summarize(ms_mog);
  std::printf("  %-6s %9.4f %9.4f %9.4f %9.4f %9s   %9.4f %9.4f %9.4f %9.4f\n", "all", all_ours.precision(),
              all_ours.recall(), all_ours.f1(), all_ours.shadow_fraction(), "", no_mog2 ? 0.0 : all_mog.precision(),
              no_mog2 ? 0.0 : all_mog.recall(), no_mog2 ? 0.0 : all_mog.f1(), no_mog2 ? 0.0 : all_mog.shadow_fraction());
  std::printf("  time per camera frame (median): ours %.3f ms, MOG2 %.3f ms\n", so_ms.median_ms, mog_ms.median_ms);
  const bool goals = all_ours.f1() >= 0.97 && all_ours.shadow_fraction() >= 0.95 && (no_mog2 || all_ours.f1() > all_mog.f1());
  std::printf("  goals (F1 >= 0.97, shadows >= 95 %% background, ahead of MOG2): %s\n", goals ? "met" : "NOT met");

  if (png_out && !sheet_frame.empty()) {
    std::vector<cv::Mat> row = {sheet_frame, sheet_truth, sheet_ours};
    std::vector<std::string> labels = {"frame (" + rig->cameras[sheet_camera].name + ")", "truth (blue: shadow)",
                                       "ours F1 " + fmt("%.3f", all_ours.f1()) + " (red FP, green FN)"};
    if (!sheet_mog.empty()) {
      row.push_back(sheet_mog);
      labels.push_back("MOG2 F1 " + fmt("%.3f", all_mog.f1()) + " (grey: shadow)");
    }
    if (auto st = write_png(*png_out, contact_sheet({row}, 320, 240, {labels})); !st) return input_error(st.error().text());
    std::printf("  picture: %s\n", png_out->c_str());
  }
  if (json_out) {
    JsonValue j = JsonValue::new_object();
    j.set("sequence", *sequence);
    j.set("frames", frames);
    j.set("cameras", cams);
    j.set("learn_frames", learn);
    j.set("noise_sigma", so.noise_sigma);
    j.set("alpha_tol", bc.alpha_tol);
    j.set("alpha_shadow", bc.alpha_shadow);
    j.set("shadow_rule", rule);
    j.set("min_blob_area", bc.min_blob_area);
    j.set("max_hole_area", bc.max_hole_area);
    j.set("f1", all_ours.f1());
    j.set("precision", all_ours.precision());
    j.set("recall", all_ours.recall());
    j.set("shadow_background_fraction", all_ours.shadow_fraction());
    if (!no_mog2) {
      j.set("mog2_f1", all_mog.f1());
      j.set("mog2_precision", all_mog.precision());
      j.set("mog2_recall", all_mog.recall());
      j.set("mog2_shadow_background_fraction", all_mog.shadow_fraction());
      j.set("ms_per_frame_mog2", mog_ms.median_ms);
    }
    j.set("ms_per_frame_ours", so_ms.median_ms);
    j.set("goals_met", goals);
    j.set("per_camera", std::move(per_camera));
    if (auto st = hal::write_file_atomic(*json_out, format_json(j) + "\n"); !st) return input_error(st.error().text());
  }
  return 0;
}

}  // namespace

HULLCAP_COMMAND("eval-silhouettes", "background model vs ground truth and OpenCV MOG2 (paper 3.2)", run_eval_silhouettes);

}  // namespace hullcap::tools
