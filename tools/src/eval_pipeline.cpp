// The evaluation pipeline of `hullcap eval` (eval_pipeline.hpp).

#include "eval_pipeline.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "hullcap/core/carve.hpp"
#include "hullcap/core/silhouette.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/sim/studio.hpp"

namespace hullcap::tools::eval {

namespace {

// The developer aids' "name=value,name=value" lists: f(name, value) for
// each item with an '=' (the value as std::atof reads it).
template <class F>
void for_each_setting(const char* text, F&& f) {
  const std::string t(text);
  for (std::size_t pos = 0; pos < t.size();) {
    std::size_t end = t.find(',', pos);
    if (end == std::string::npos) end = t.size();
    const std::string item = t.substr(pos, end - pos);
    const std::size_t eq = item.find('=');
    if (eq != std::string::npos) f(item.substr(0, eq), std::atof(item.c_str() + eq + 1));
    pos = end + 1;
  }
}

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }
// CPU time of this thread (ms): on a loaded machine, less inflated by
// preemption than the wall clock.
double thread_cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

struct Xorshift {
  std::uint64_t s;
  explicit Xorshift(std::uint64_t seed) : s(seed * 0x9E3779B97F4A7C15ull + 1) {}
  std::uint64_t next() {
    s ^= s << 13;
    s ^= s >> 7;
    s ^= s << 17;
    return s;
  }
  double uniform() { return static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0); }
};

}  // namespace

body::Pose pose_difference(const body::Pose& fit, const body::Pose& truth) {
  body::Pose d = fit - truth;
  for (int k = 3; k < body::kDofs; ++k) d[k] = std::remainder(d[k], 2 * std::numbers::pi);
  return d;
}

double mean_angle_error_deg(const body::Pose& fit, const body::Pose& truth) {
  const body::Pose d = pose_difference(fit, truth);
  double sum = 0;
  for (int k = 3; k < body::kDofs; ++k) sum += std::abs(d[k]);
  return sum / (body::kDofs - 3) * 180.0 / std::numbers::pi;
}

double mean_joint_angle_error_deg(const body::Pose& fit, const body::Pose& truth) {
  const body::Pose d = pose_difference(fit, truth);
  double sum = 0;
  for (int k = 6; k < body::kDofs; ++k) sum += std::abs(d[k]);
  return sum / (body::kDofs - 6) * 180.0 / std::numbers::pi;
}

double mean_ball_joint_error_deg(const body::Pose& fit, const body::Pose& truth) {
  double sum = 0;
  const int joints[] = {body::kUpperArmL, body::kUpperArmR, body::kThighL, body::kThighR};
  for (int seg : joints) {
    const Eigen::Matrix3d r = body::joint_rotation(fit, seg).transpose() * body::joint_rotation(truth, seg);
    sum += Eigen::AngleAxisd(r).angle();
  }
  return sum / 4.0 * 180.0 / std::numbers::pi;
}

double dof_display_value(int k, double value) { return k < 3 ? value * 1000.0 : value * 180.0 / std::numbers::pi; }

DofErrors dof_errors(std::span<const body::Pose> fits, std::span<const body::Pose> truths) {
  DofErrors out{};
  const std::size_t n = std::min(fits.size(), truths.size());
  if (n == 0) return out;
  for (int k = 0; k < body::kDofs; ++k) {
    double sum = 0, sum_abs = 0, max_abs = 0, truth_sum = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const double e = dof_display_value(k, pose_difference(fits[i], truths[i])[k]);
      sum += e;
      sum_abs += std::abs(e);
      max_abs = std::max(max_abs, std::abs(e));
      truth_sum += dof_display_value(k, truths[i][k]);
    }
    DofError& o = out[k];
    o.bias = sum / n;
    o.mean_abs = sum_abs / n;
    o.max_abs = max_abs;
    o.truth_mean = truth_sum / n;
    double var = 0, truth_var = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const double e = dof_display_value(k, pose_difference(fits[i], truths[i])[k]);
      var += (e - o.bias) * (e - o.bias);
      const double t = dof_display_value(k, truths[i][k]) - o.truth_mean;
      truth_var += t * t;
    }
    o.std = n > 1 ? std::sqrt(var / (n - 1)) : 0;
    o.truth_std = n > 1 ? std::sqrt(truth_var / (n - 1)) : 0;
  }
  return out;
}

JsonValue dof_errors_json(const DofErrors& errors, bool angles) {
  JsonValue o = JsonValue::new_object();
  for (int k = angles ? 3 : 0; k < (angles ? body::kDofs : 3); ++k) {
    const DofError& e = errors[k];
    JsonValue d = JsonValue::new_object();
    d.set("mean_abs", e.mean_abs);
    d.set("bias", e.bias);
    d.set("std", e.std);
    d.set("max_abs", e.max_abs);
    d.set("truth_mean", e.truth_mean);
    d.set("truth_std", e.truth_std);
    o.set(std::string(body::kDofTable[k].name), d);
  }
  return o;
}

Summary summarize(const std::vector<double>& values) {
  Summary s;
  s.frames = static_cast<int>(values.size());
  if (values.empty()) return s;
  double sum = 0;
  s.max = -1e300;
  s.min = 1e300;
  for (double v : values) {
    sum += v;
    s.max = std::max(s.max, v);
    s.min = std::min(s.min, v);
  }
  s.mean = sum / values.size();
  double var = 0;
  for (double v : values) var += (v - s.mean) * (v - s.mean);
  s.std = values.size() > 1 ? std::sqrt(var / (values.size() - 1)) : 0;
  return s;
}

Result<RenderedSequence> render_sequence(const Rig& rig, const sim::GroundTruthMotion& motion,
                                         const RenderOptions& options, ProgressBar* progress) {
  RenderedSequence seq;
  seq.name = motion.name;
  seq.shape = motion.shape;
  seq.truth = motion.poses;
  seq.retarget_mean_mm = motion.retarget_mean_mm;
  if (motion.poses.empty()) return make_error(motion.name, "", "the motion has no frames");
  sim::StudioOptions studio_options;
  studio_options.seed = options.seed;
  sim::Studio studio;
  if (auto st = studio.init(rig, motion.shape, studio_options); !st) return st.error();
  const int cams = studio.camera_count();
  std::vector<BackgroundModel> models(cams);
  std::vector<std::vector<std::uint8_t>> yuyv(cams);
  for (int c = 0; c < cams; ++c) {
    yuyv[c].resize(studio.frame_bytes(c));
    if (options.from_images) {
      BackgroundConfig bc = options.background;
      bc.learning_frames = options.learn_frames;
      if (const char* tweak = std::getenv("HULLCAP_BG_TWEAK")) {
        // Developer aid for sweeps: "name=value,..." overrides of BackgroundConfig.
        for_each_setting(tweak, [&](const std::string& key, double v) {
          if (key == "alpha_tol") bc.alpha_tol = v;
          else if (key == "alpha_shadow") bc.alpha_shadow = v;
          else if (key == "luma_only_factor") bc.luma_only_factor = v;
          else if (key == "pair_luma_attribution") bc.pair_luma_attribution = v != 0;
          else if (key == "shadow_min_ratio") bc.shadow_min_ratio = v;
          else if (key == "shadow_max_ratio") bc.shadow_max_ratio = v;
          else if (key == "shadow_chroma_slack") bc.shadow_chroma_slack = v;
          else if (key == "min_blob_area") bc.min_blob_area = static_cast<int>(v);
          else if (key == "max_hole_area") bc.max_hole_area = static_cast<int>(v);
          else if (key == "reference_frames") bc.reference_frames = static_cast<int>(v);
          else if (c == 0) std::fprintf(stderr, "HULLCAP_BG_TWEAK: unknown key '%s' ignored\n", key.c_str());
        });
      }
      if (auto st = models[c].init(studio.width(c), studio.height(c), bc); !st) return st.error();
      if (auto st = use_floor_shadow_region(models[c], rig.cameras[c], rig.active_volume, options.shadow_floor_margin_m);
          !st)
        return st.error();
      models[c].begin_learning();
      for (int i = 0; i < options.learn_frames; ++i) {
        studio.render_empty(c, i, yuyv[c].data());
        const YuyvView view{yuyv[c].data(), studio.width(c), studio.height(c), 2 * static_cast<std::ptrdiff_t>(studio.width(c))};
        if (auto st = models[c].learn(view); !st) return st.error();
      }
      if (auto st = models[c].finish_learning(); !st) return st.error();
    }
  }
  const int frames = static_cast<int>(motion.poses.size());
  seq.masks.resize(frames);
  double render_ms = 0, silhouette_ms = 0;
  long agree = 0, total = 0;
  // Developer aids (images input), for where the masks' errors lie:
  // HULLCAP_EVAL_MASK_HIST: false foreground / misses by their distance to
  // the true silhouette's edge (1 = adjacent), summed over the sequence
  // (stderr); HULLCAP_EVAL_MASK_PNG=DIR: frame 10 of each camera, image and
  // image with misses green (cyan where marked doubtful), false foreground
  // red, doubtful background blue (cropped, x3; HULLCAP_EVAL_MASK_PNG_FRAME=N:
  // frame N instead);
  // HULLCAP_EVAL_MASK_ERRORS=fp|fn: keep only that kind of error (the
  // other taken from the truth); HULLCAP_BG_TWEAK="name=value,...": the
  // background model's settings. docs/fitting.md, "Mask errors, seventh session".
  const bool mask_hist = std::getenv("HULLCAP_EVAL_MASK_HIST") != nullptr;
  long hist_fp[8] = {}, hist_fn[8] = {};
  long fp_total = 0, fp_partner = 0, fn_total = 0, fn_partner = 0, filled_gap = 0, filled_body = 0;
  for (int f = 0; f < frames; ++f) {
    seq.masks[f].resize(cams);
    for (int c = 0; c < cams; ++c) {
      const int w = studio.width(c), h = studio.height(c);
      Image<std::uint8_t> truth_mask(w, h);
      seq.masks[f][c].reset(w, h);
      auto t0 = Clock::now();
      studio.render(c, motion.poses[f], options.learn_frames + f, yuyv[c].data(), truth_mask.view(), MaskView{});
      render_ms += ms_since(t0);
      if (options.from_images) {
        const YuyvView view{yuyv[c].data(), w, h, 2 * static_cast<std::ptrdiff_t>(w)};
        auto t1 = Clock::now();
        if (auto st = models[c].classify(view, seq.masks[f][c].view()); !st) return st.error();
        silhouette_ms += ms_since(t1);
        const std::uint8_t* a = truth_mask.data();
        const std::uint8_t* b = seq.masks[f][c].data();
        for (long i = 0; i < static_cast<long>(w) * h; ++i) agree += (a[i] != 0) == is_foreground(b[i]) ? 1 : 0;
        total += static_cast<long>(w) * h;
        if (mask_hist) {
          cv::Mat t(h, w, CV_8U, const_cast<std::uint8_t*>(a)), inv, din, dout;
          cv::compare(t, 0, inv, cv::CMP_EQ);
          cv::distanceTransform(t, din, cv::DIST_C, 3);    // inside: distance to background
          cv::distanceTransform(inv, dout, cv::DIST_C, 3); // outside: distance to foreground
          for (int y = 0; y < h; ++y)
            for (int x = 0; x < w; ++x) {
              const long i = static_cast<long>(y) * w + x;
              if (a[i] && !is_foreground(b[i])) ++hist_fn[std::min(7, static_cast<int>(din.at<float>(y, x)))];
              if (!a[i] && is_foreground(b[i])) ++hist_fp[std::min(7, static_cast<int>(dout.at<float>(y, x)))];
              if (!a[i] && is_foreground(b[i])) {
                ++fp_total;
                if (a[i ^ 1]) ++fp_partner;  // x ^ 1: the other pixel of the YUYV pair (even widths)
              }
              if (a[i] && !is_foreground(b[i])) {
                ++fn_total;
                if (!a[i ^ 1]) ++fn_partner;
              }
              if (b[i] == kFilledHole) ++(a[i] ? filled_body : filled_gap);
            }
        }
        const char* png_frame = std::getenv("HULLCAP_EVAL_MASK_PNG_FRAME");
        if (const char* dir = std::getenv("HULLCAP_EVAL_MASK_PNG"); dir && f == (png_frame ? std::atoi(png_frame) : 10)) {
          cv::Mat yuyv_m(h, w, CV_8UC2, yuyv[c].data()), bgr;
          cv::cvtColor(yuyv_m, bgr, cv::COLOR_YUV2BGR_YUYV);
          cv::Mat over = bgr.clone();
          int x0 = w, y0 = h, x1 = 0, y1 = 0;
          for (int y = 0; y < h; ++y)
            for (int x = 0; x < w; ++x) {
              const long i = static_cast<long>(y) * w + x;
              if (a[i]) { x0 = std::min(x0, x); x1 = std::max(x1, x); y0 = std::min(y0, y); y1 = std::max(y1, y); }
              if (a[i] && !is_foreground(b[i])) over.at<cv::Vec3b>(y, x) = b[i] == kDoubtful ? cv::Vec3b{255, 255, 0} : cv::Vec3b{0, 255, 0};
              if (!a[i] && is_foreground(b[i])) over.at<cv::Vec3b>(y, x) = {0, 0, 255};
              if (!a[i] && b[i] == kDoubtful) over.at<cv::Vec3b>(y, x) = {255, 0, 0};
            }
          if (x1 >= x0) {  // a silhouette in this view
            const int rx = std::max(0, x0 - 10), ry = std::max(0, y0 - 10);
            const cv::Rect roi(rx, ry, std::min(w, x1 + 10) - rx, std::min(h, y1 + 10) - ry);
            cv::Mat both;
            cv::hconcat(bgr(roi), over(roi), both);
            cv::resize(both, both, {}, 3, 3, cv::INTER_NEAREST);
            cv::imwrite(std::string(dir) + "/cam" + std::to_string(c) + ".png", both);
          }
        }
        if (const char* mix = std::getenv("HULLCAP_EVAL_MASK_ERRORS")) {
          const bool keep_fp = std::string(mix) == "fp";
          std::uint8_t* m = seq.masks[f][c].data();
          for (long i = 0; i < static_cast<long>(w) * h; ++i)
            // (a filled hole's pixels keep their mark)
            m[i] = keep_fp ? (is_foreground(m[i]) ? m[i] : (a[i] ? kForeground : kBackground))
                           : ((a[i] && is_foreground(m[i])) ? m[i] : kBackground);
        }
      } else {
        seq.masks[f][c] = std::move(truth_mask);
      }
    }
    if (progress) progress->update(f + 1);
  }
  if (mask_hist) {
    std::fprintf(stderr, "%s: mask errors by distance to the true edge (px 1..7+):\n  false foreground", seq.name.c_str());
    for (int k = 1; k < 8; ++k) std::fprintf(stderr, " %ld", hist_fp[k]);
    std::fprintf(stderr, "\n  misses          ");
    for (int k = 1; k < 8; ++k) std::fprintf(stderr, " %ld", hist_fn[k]);
    std::fprintf(stderr, "\n  false foreground whose YUYV pair partner is body: %ld of %ld; misses whose partner is not body: %ld of %ld\n",
                 fp_partner, fp_total, fn_partner, fn_total);
    std::fprintf(stderr, "  filled holes: %ld pixels on the body, %ld in real gaps (false foreground)\n", filled_body, filled_gap);
  }
  seq.ms_render_per_frame = render_ms / frames;
  seq.ms_silhouette_per_frame = silhouette_ms / frames;
  seq.mask_agreement = total ? static_cast<double>(agree) / total : 1.0;
  return seq;
}

Result<RunResult> run_fit(const Rig& rig, const RenderedSequence& seq, const RunOptions& options,
                          ProgressBar* progress) {
  RunResult result;
  const int frames = static_cast<int>(seq.truth.size());
  if (frames == 0 || seq.masks.empty()) return make_error(seq.name, "", "no frames");
  const int cams = static_cast<int>(seq.masks[0].size());
  CarveConfig cc;
  cc.voxel_size_m = options.voxel_m;
  cc.surface_steps = options.surface_steps >= 0 ? options.surface_steps
                     : options.mode == fit::FitMode::kFull ? kFullModeSurfaceSteps
                                                            : 0;
  fit::FitConfig fc = options.fit_config;
  fc.mode = options.mode;
  if (const char* tweak = std::getenv("HULLCAP_FIT_TWEAK")) {
    // Developer aid for sweeps: "name=value,name=value" overrides of FitConfig.
    for_each_setting(tweak, [&](const std::string& key, double v) {
        if (key == "inside_weight") fc.inside_weight = v;
        else if (key == "surface_steps") cc.surface_steps = static_cast<int>(v);  // the carver's, not FitConfig's
        else if (key == "mesh_inside_weight") fc.mesh_inside_weight = v;
        else if (key.rfind("silhouette_scale_", 0) == 0 && body::segment_index(key.substr(17)) >= 0)
          fc.silhouette_segment_scale[body::segment_index(key.substr(17))] = v;
        else if (key.rfind("segment_weight_", 0) == 0 && body::segment_index(key.substr(15)) >= 0)
          fc.segment_weights[body::segment_index(key.substr(15))] = v;
        else if (key == "robust_scale_m") fc.robust_scale_m = v;
        else if (key == "mesh_robust_scale_m") fc.mesh_robust_scale_m = v;
        else if (key == "mesh_wide_iterations") fc.mesh_wide_iterations = static_cast<int>(v);
        else if (key == "model_weight") fc.model_weight = v;
        else if (key == "silhouette_model_weight") fc.silhouette_model_weight = v;
        else if (key == "silhouette_model_robust_m") fc.silhouette_model_robust_m = v;
        else if (key == "silhouette_model_in_search") fc.silhouette_model_in_search = v != 0;
        else if (key == "silhouette_model_tolerance_px") fc.silhouette_model_tolerance_px = v;
        else if (key == "silhouette_model_vertex_stride") fc.silhouette_model_vertex_stride = static_cast<int>(v);
        else if (key == "silhouette_model_obe_vertex_stride") fc.silhouette_model_obe_vertex_stride = static_cast<int>(v);
        else if (key == "axial_prior_weight") fc.axial_prior_weight = v;
        else if (key == "neck_axial_prior_weight") fc.neck_axial_prior_weight = v;
        else if (key == "temporal_prior_weight") fc.temporal_prior_weight = v;
        else if (key == "obe_iterations") fc.obe_iterations = static_cast<int>(v);
        else if (key == "mesh_iterations") fc.mesh_iterations = static_cast<int>(v);
        else if (key == "full_mode_obe_iterations") fc.full_mode_obe_iterations = static_cast<int>(v);
        else if (key == "prediction_gain") fc.prediction_gain = v;
        else if (key == "max_step_rad") fc.max_step_rad = v;
        else if (key == "max_step_m") fc.max_step_m = v;
        else if (key == "track_hypotheses") fc.track_hypotheses = static_cast<int>(v);
        else if (key == "weight_scale")
          for (double& w : fc.segment_weights) w = 1.0 + (w - 1.0) * v;
        else if (key == "arm_reseed_iterations") fc.arm_reseed_iterations = static_cast<int>(v);
        else if (key == "loss_retry_fits") fc.loss_retry_fits = static_cast<int>(v);
        else if (key == "jump_continue_ratio") fc.jump_continue_ratio = v;
        else if (key == "jump_continue_fits") fc.jump_continue_fits = static_cast<int>(v);
        else if (key == "ray_share_restart") fc.ray_share_restart = v;
        else if (key == "ray_share_restart_margin") fc.ray_share_restart_margin = v;
        else if (key == "loss_limb_restarts") fc.loss_limb_restarts = v != 0;
        else if (key == "init_limb_restarts") fc.init_limb_restarts = v != 0;
        else if (key == "silhouette_model_full_mode_only") fc.silhouette_model_full_mode_only = v != 0;
        else if (key == "silhouette_model_obe_person_margin_m") fc.silhouette_model_obe_person_margin_m = v;
        else if (key == "arm_reseed_margin") fc.arm_reseed_margin = v;
        else if (key == "arm_reseed_refit") fc.arm_reseed_refit = v != 0;
        else if (key == "arm_reseed_refit_margin") fc.arm_reseed_refit_margin = v;
        else if (key == "arm_reseed_alternate") fc.arm_reseed_alternate = v != 0;
        else if (key == "arm_reseed_skip_rad") fc.arm_reseed_skip_rad = v;
        else if (key == "full_mode_arm_reseed_skip_rad") fc.full_mode_arm_reseed_skip_rad = v;
        else if (key == "full_mode_arm_reseed_iterations") fc.full_mode_arm_reseed_iterations = static_cast<int>(v);
        else if (key == "mesh_table_margin_m") fc.mesh_table_margin_m = v;
        else if (key == "silhouette_weight") fc.silhouette_weight = v;
        else if (key == "silhouette_grid_px") fc.silhouette_grid_px = static_cast<int>(v);
        else if (key == "silhouette_max_rays") fc.silhouette_max_rays = static_cast<int>(v);
        else if (key == "silhouette_robust_m") fc.silhouette_robust_m = v;
        else if (key == "silhouette_axis_scale") fc.silhouette_axis_scale = v;
        else if (key == "silhouette_tilt") fc.silhouette_tilt = v != 0;
        else if (key == "silhouette_mesh_rays") fc.silhouette_mesh_rays = v != 0;
        else if (key == "silhouette_mesh_step_m") fc.silhouette_mesh_step_m = v;
        else if (key == "silhouette_mesh_weight") fc.silhouette_mesh_weight = v;
        else if (key == "init_headings") fc.init_headings = static_cast<int>(v);
        else if (key == "init_seed_last_pose") fc.init_seed_last_pose = v != 0;
        else if (key == "init_seed_accept_ratio") fc.init_seed_accept_ratio = v;
        else if (key == "init_refresh_iterations") fc.init_refresh_iterations = static_cast<int>(v);
        else if (key == "init_accept_early") fc.init_accept_early = v != 0;
        else if (key == "init_axis_hypotheses") fc.init_axis_hypotheses = v != 0;
        else if (key == "init_axis_skip_rad") fc.init_axis_skip_rad = v;
        else if (key == "init_axis_fronts") fc.init_axis_fronts = static_cast<int>(v);
        else if (key == "init_axis_root_at_centroid") fc.init_axis_root_at_centroid = v != 0;
        else if (key == "init_limb_restarts_wide") fc.init_limb_restarts_wide = v != 0;
        else if (key == "init_low_volume_share") fc.init_low_volume_share = v;
        else if (key == "init_crouch_headings") fc.init_crouch_headings = static_cast<int>(v);
        else if (key == "init_arm_restarts") fc.init_arm_restarts = v != 0;
        else if (key == "init_robust_each_family") fc.init_robust_each_family = v != 0;
        else if (key == "init_robust_cost_ratio") fc.init_robust_cost_ratio = v;
        else if (key == "reinit_suspect_cost_ratio") fc.reinit_suspect_cost_ratio = v;
        else if (key == "reinit_suspect_frames") fc.reinit_suspect_frames = static_cast<int>(v);
        else if (key == "init_iterations") fc.init_iterations = static_cast<int>(v);
        else if (key == "init_iterations_per_frame") fc.init_iterations_per_frame = static_cast<int>(v);
        else if (key == "max_voxels") fc.max_voxels = static_cast<int>(v);
        else if (key == "loss_max_silhouette_missed") fc.loss_max_silhouette_missed = v;
        else if (key == "retry_cost_ratio") fc.retry_cost_ratio = v;
        else if (key == "retry_overshoot") fc.retry_overshoot = v;
        else if (key == "coverage_radius_m") fc.coverage_radius_m = v;
        else if (key == "loss_rms_m") fc.loss_rms_m = v;
        else if (key == "loss_cost_ratio") fc.loss_cost_ratio = v;
        else if (key == "silhouette_band_px") fc.silhouette_band_px = static_cast<int>(v);
        else if (key == "silhouette_interior_step") fc.silhouette_interior_step = static_cast<int>(v);
        else if (key == "silhouette_rays_in_filled_holes") fc.silhouette_rays_in_filled_holes = v != 0;
        else if (key == "leg_reseed_iterations") fc.leg_reseed_iterations = static_cast<int>(v);
        else if (key == "leg_reseed_margin") fc.leg_reseed_margin = v;
        else if (key == "leg_reseed_skip_rad") fc.leg_reseed_skip_rad = v;
        else std::fprintf(stderr, "HULLCAP_FIT_TWEAK: unknown key '%s' ignored\n", key.c_str());
    });
  }
  // After the tweaks (they may switch the points on or off, or set the
  // mesh-stage pair themselves: use_surface_points() fills unset fields only).
  if (cc.surface_steps > 0) fit::use_surface_points(fc);
  Carver carver;
  if (auto st = carver.init(rig, cc); !st) return st.error();
  VoxelSet voxels;
  if (auto st = voxels.init(carver.recommended_capacity()); !st) return st.error();
  body::BodyShape model = options.model_default_shape ? body::default_body_shape() : seq.shape;
  if (options.calibrate_frames > 0) {
    // The performer's build from the first frames' voxels (all the run's
    // cameras, the masks as rendered), before any tracking.
    const int n = std::min(options.calibrate_frames, frames);
    std::uint32_t all = 0;
    for (int c = 0; c < cams; ++c)
      if ((options.cameras >> c) & 1u) all |= 1u << c;
    std::vector<std::vector<ConstMaskView>> calibration_masks(static_cast<std::size_t>(n));
    std::vector<std::vector<Eigen::Vector3f>> calibration_voxels(static_cast<std::size_t>(n));
    std::vector<std::span<const ConstMaskView>> mask_spans;
    std::vector<std::span<const Eigen::Vector3f>> spans;
    for (int f = 0; f < n; ++f) {
      auto& masks = calibration_masks[std::size_t(f)];
      for (int c = 0; c < cams; ++c) masks.push_back(seq.masks[std::size_t(f)][std::size_t(c)].view());
      if (auto st = carver.carve(masks, all, voxels); !st) return st.error();
      const auto points = voxels.points();
      calibration_voxels[std::size_t(f)].assign(points.begin(), points.end());
      mask_spans.emplace_back(masks);
      spans.emplace_back(calibration_voxels[std::size_t(f)]);
    }
    fit::CalibrationFrames calibration_frames;
    calibration_frames.frames = spans;
    if (options.silhouettes && !std::getenv("HULLCAP_EVAL_CALIBRATE_VOXELS_ONLY")) {
      calibration_frames.cameras = rig.cameras;
      calibration_frames.masks = mask_spans;
      calibration_frames.cameras_enabled = all;
    }
    const auto t_calibration = Clock::now();
    auto estimate = fit::calibrate_shape(calibration_frames, fc, body::default_body_shape().height);
    if (!estimate) return estimate.error();
    result.calibration_ms = ms_since(t_calibration);
    result.calibrated = true;
    result.calibration = *estimate;
    model = estimate->shape;
  }
  result.model_height_m = model.height;
  fit::PostureTracker tracker;
  if (auto st = tracker.init(model, fc); !st) return st.error();
  const bool use_silhouettes = options.silhouettes && !std::getenv("HULLCAP_EVAL_NO_SILHOUETTES");
  if (use_silhouettes)
    if (auto st = tracker.set_cameras(rig.cameras); !st) return st.error();

  static body::BodyMesh mesh;  // ~100 KB: not on the stack
  body::build_mesh(seq.shape, mesh);
  static body::BodyMesh model_mesh;  // the tracker's model (the same topology)
  body::build_mesh(model, model_mesh);
  std::unique_ptr<fit::SilhouetteAgreement> agreement_fit, agreement_truth;
  if (std::getenv("HULLCAP_EVAL_SIL_AGREEMENT")) {
    agreement_fit = std::make_unique<fit::SilhouetteAgreement>(rig.cameras, 0xffffffffu);
    agreement_truth = std::make_unique<fit::SilhouetteAgreement>(rig.cameras, 0xffffffffu);
    agreement_fit->set_shape(model);
    agreement_truth->set_shape(seq.shape);
  }
  if (model_mesh.vertex_count != mesh.vertex_count)
    return make_error(seq.name, "model", "the model's mesh does not match the performer's vertex for vertex");
  std::vector<Eigen::Vector3d> v_true(mesh.vertex_count), v_est(mesh.vertex_count);
  body::Skeleton sk;

  // Scratch masks for the noise runs, and the box's post-processing.
  std::vector<Image<std::uint8_t>> noisy(cams);
  std::vector<MaskPostProcessor> post(cams);
  if (options.mask_noise > 0)
    for (int c = 0; c < cams; ++c) {
      noisy[c].reset(seq.masks[0][c].width(), seq.masks[0][c].height());
      if (auto st = post[c].init(noisy[c].width(), noisy[c].height()); !st) return st.error();
    }
  Xorshift rng(options.noise_seed);
  const BackgroundConfig defaults;

  std::vector<double> errors, angles, joint_angles, ball_joints, carve_ms, fit_ms, fit_cpu_ms;
  std::vector<ConstMaskView> views(cams);
  const int drop_start = options.drop_start >= 0 ? options.drop_start : std::max(0, frames / 2 - options.drop_frames / 2);
  for (int f = 0; f < frames; ++f) {
    std::uint32_t enabled = 0;
    for (int c = 0; c < cams; ++c) {
      if (!((options.cameras >> c) & 1u)) continue;
      if (c == options.drop_camera && f >= drop_start && f < drop_start + options.drop_frames) continue;
      enabled |= 1u << c;
    }
    for (int c = 0; c < cams; ++c) {
      if (options.mask_noise > 0) {
        const Image<std::uint8_t>& src = seq.masks[f][c];
        Image<std::uint8_t>& dst = noisy[c];
        const long n = static_cast<long>(src.width()) * src.height();
        for (long i = 0; i < n; ++i) {
          std::uint8_t v = src.data()[i];
          if (rng.uniform() < options.mask_noise) v = is_foreground(v) ? kBackground : kForeground;
          dst.data()[i] = v;
        }
        SilhouetteStats stats;
        post[c].apply(dst.view(), defaults.min_blob_area, defaults.max_hole_area, stats);
        views[c] = static_cast<const Image<std::uint8_t>&>(dst).view();
      } else {
        views[c] = seq.masks[f][c].view();
      }
    }
    auto t0 = Clock::now();
    if (auto st = carver.carve(views, enabled, voxels); !st) return st.error();
    const double t_carve = ms_since(t0);
    if (options.start_at_truth) {
      body::Pose start = seq.truth[f];
      if (const char* offsets = std::getenv("HULLCAP_EVAL_TRUTH_OFFSET")) {
        // Developer aid (observability): "dof=deg,dof=deg" moves the start
        // away from the truth; how much of it one fit takes back is what the
        // data shows of that DOF (mm for root_x/y/z).
        for_each_setting(offsets, [&](const std::string& dof, double v) {
          const int k = body::dof_index(dof);
          if (k >= 0) start[k] += k < 3 ? v / 1000.0 : v * std::numbers::pi / 180.0;
          else std::fprintf(stderr, "HULLCAP_EVAL_TRUTH_OFFSET: unknown DOF '%s' ignored\n", dof.c_str());
        });
        body::clamp_to_bounds(start);
      }
      tracker.inject_pose(start);
    }
    if (f == options.induce_loss_frame) {
      body::Pose wrong = seq.truth[f];
      wrong[body::kRootX] += 1.5;
      wrong[body::kPelvisRotation] += 2.0;
      body::clamp_to_bounds(wrong);
      tracker.inject_pose(wrong);
    }
    // Developer aid: every frame from a cold start (the person search on
    // that frame alone: what a re-initialisation finds there).
    if (std::getenv("HULLCAP_EVAL_COLD")) tracker.reset();
    body::Pose pose;
    fit::FitReport report;
    auto t1 = Clock::now();
    fit::FitInput input;
    input.voxels = voxels.points();
    if (use_silhouettes) input.masks = views;
    input.cameras = enabled;
    const double cpu0 = thread_cpu_ms();
    if (auto st = tracker.track(input, pose, report); !st) return st.error();
    const double t_fit = ms_since(t1);
    const double cpu_fit = thread_cpu_ms() - cpu0;

    body::forward_kinematics(seq.shape, seq.truth[f], sk);
    body::pose_mesh(mesh, sk, v_true);
    body::forward_kinematics(model, pose, sk);
    body::pose_mesh(model_mesh, sk, v_est);
    double sum = 0;
    std::array<double, body::kSegments> segment_sum{};
    std::array<int, body::kSegments> segment_vertices{};
    for (int i = 0; i < mesh.vertex_count; ++i) {
      const double e = (v_true[i] - v_est[i]).norm();
      sum += e;
      segment_sum[mesh.vertex_segment[i]] += e;
      ++segment_vertices[mesh.vertex_segment[i]];
    }
    if (const char* dump = std::getenv("HULLCAP_EVAL_DUMP")) {
      // Developer aid: the fitted points (voxel centres or surface points) and the true pose of every frame.
      std::string bytes;
      const int count = static_cast<int>(voxels.size());
      bytes.append(reinterpret_cast<const char*>(&count), sizeof count);
      bytes.append(reinterpret_cast<const char*>(seq.truth[f].data()), sizeof(double) * body::kDofs);
      bytes.append(reinterpret_cast<const char*>(voxels.points().data()), sizeof(Eigen::Vector3f) * count);
      (void)hal::write_file_atomic(std::string(dump) + "/" + seq.name + "_" + std::to_string(f) + ".bin", bytes);
    }
    if (agreement_fit) {
      // Developer aid: the silhouettes' disagreement with the fitted pose's
      // mesh and with the truth's (the calibration's measure), per frame.
      Eigen::AlignedBox3f box;
      for (const auto& v : voxels.centers()) box.extend(v);
      long fit_bad = 0, fit_fg = 0, truth_bad = 0, truth_fg = 0;
      agreement_fit->add_frame(pose, views, box, fit_bad, fit_fg);
      agreement_truth->add_frame(seq.truth[f], views, box, truth_bad, truth_fg);
      std::fprintf(stderr, "frame %d: error %.1f mm, silhouette disagreement fit %.4f truth %.4f\n", f,
                   1000.0 * sum / mesh.vertex_count, double(fit_bad) / double(std::max(1L, fit_fg)),
                   double(truth_bad) / double(std::max(1L, truth_fg)));
    }
    FrameResult fr;
    fr.error_mm = 1000.0 * sum / mesh.vertex_count;
    fr.angle_deg = mean_angle_error_deg(pose, seq.truth[f]);
    fr.joint_angle_deg = mean_joint_angle_error_deg(pose, seq.truth[f]);
    fr.ball_joint_deg = mean_ball_joint_error_deg(pose, seq.truth[f]);
    for (int j = 0; j < body::kSegments; ++j)
      fr.segment_error_mm[j] = segment_vertices[j] ? 1000.0 * segment_sum[j] / segment_vertices[j] : 0.0;
    if (const char* dofs_env = std::getenv("HULLCAP_EVAL_DOFS")) {
      // Developer aid: the DOFs with the largest error on this frame (those
      // above the variable's value in deg / mm; "1" keeps the old meaning,
      // 15; HULLCAP_EVAL_DOFS=0.001 prints them all).
      const double threshold = std::atof(dofs_env) > 0 && std::atof(dofs_env) != 1.0 ? std::atof(dofs_env) : 15.0;
      std::fprintf(stderr, "frame %d %.1f mm:", f, fr.error_mm);
      for (int k = 0; k < body::kDofs; ++k) {
        const double e = k < 3 ? (pose[k] - seq.truth[f][k]) * 1000.0
                               : std::remainder(pose[k] - seq.truth[f][k], 2 * std::numbers::pi) * 180.0 / std::numbers::pi;
        if (std::abs(e) > threshold) std::fprintf(stderr, " %.*s %+.0f", static_cast<int>(body::kDofTable[k].name.size()), body::kDofTable[k].name.data(), e);
      }
      std::fprintf(stderr, "\n");
    }
    fr.ms_carve = t_carve;
    fr.ms_fit = t_fit;
    fr.voxels = static_cast<int>(voxels.size());
    fr.iterations = report.iterations;
    fr.lost = report.lost;
    fr.initialized = report.initialized;
    fr.rms_mm = 1000.0 * report.rms_m;
    fr.coverage = report.coverage;
    {
      fit::FitReport truth_report;
      const auto stage = options.mode == fit::FitMode::kFull ? fit::PoseFitter::Stage::kMesh : fit::PoseFitter::Stage::kObe;
      tracker.fitter().evaluate(stage, voxels.points(), seq.truth[f], truth_report);
      fr.truth_rms_mm = 1000.0 * truth_report.rms_m;
      fr.truth_coverage = truth_report.coverage;
      fr.truth_cost = truth_report.cost;
      fr.fit_cost = report.cost;
      fr.silhouette_missed = report.silhouette_missed;
      fr.silhouette_rays = report.silhouette_rays;
      fr.truth_silhouette_missed = truth_report.silhouette_missed;
      fr.ray_cost = report.silhouette_cost;
      fr.truth_ray_cost = truth_report.silhouette_cost;
      if (const char* from_truth = std::getenv("HULLCAP_EVAL_FROM_TRUTH")) {
        // Developer aid (stderr): where the objective's minimum near the
        // truth is. N fits of the frame's budget chained from the true pose
        // and N more from the tracked one: error and D of each, the
        // from-truth fit's error per segment (pelvis .. foot_r), D split
        // into its voxel and ray parts (truth / tracked / from truth), and
        // the DOFs the from-truth fit moved more than 3 deg / 20 mm. The
        // extra fits share the tracker's workspace and move later frames a
        // little (linear walk full 35: 11.84 -> 11.87 mm).
        const int n = std::max(1, std::atoi(from_truth));
        const auto vertex_error_mm = [&](const body::Pose& q) {
          body::forward_kinematics(seq.shape, q, sk);
          body::pose_mesh(mesh, sk, v_est);
          double e = 0;
          for (int i = 0; i < mesh.vertex_count; ++i) e += (v_true[i] - v_est[i]).norm();
          return 1000.0 * e / mesh.vertex_count;
        };
        body::Pose q = seq.truth[f], q_out;
        fit::FitReport rep;
        for (int k = 0; k < n; ++k) {
          if (auto st = tracker.fitter().fit(voxels.points(), q, q_out, rep); !st) return st.error();
          q = q_out;
        }
        body::Pose t = pose, t_out;
        fit::FitReport trep;
        for (int k = 0; k < n; ++k) {
          if (auto st = tracker.fitter().fit(voxels.points(), t, t_out, trep); !st) return st.error();
          t = t_out;
        }
        std::fprintf(stderr, "frame %d: tracked %.1f mm D %.4f | truth D %.4f | from truth %.1f mm D %.4f | from tracked %.1f mm D %.4f |", f,
                     fr.error_mm, report.cost, truth_report.cost, vertex_error_mm(q), rep.cost, vertex_error_mm(t), trep.cost);
        {
          (void)vertex_error_mm(q);  // v_est: the from-truth fit's vertices
          std::array<double, body::kSegments> se{};
          std::array<int, body::kSegments> sn{};
          for (int i = 0; i < mesh.vertex_count; ++i) {
            se[mesh.vertex_segment[i]] += (v_true[i] - v_est[i]).norm();
            ++sn[mesh.vertex_segment[i]];
          }
          std::fprintf(stderr, " segq");
          for (int j = 0; j < body::kSegments; ++j) std::fprintf(stderr, " %.1f", sn[j] ? 1000.0 * se[j] / sn[j] : 0.0);
          std::fprintf(stderr, " |");
        }
        {
          const auto stage = options.mode == fit::FitMode::kFull ? fit::PoseFitter::Stage::kMesh : fit::PoseFitter::Stage::kObe;
          auto& fitter = tracker.fitter();
          const double dt = fitter.cost(stage, voxels.points(), seq.truth[f]), dp = fitter.cost(stage, voxels.points(), pose),
                       dq = fitter.cost(stage, voxels.points(), q);
          fitter.clear_silhouettes();
          const double vt = fitter.cost(stage, voxels.points(), seq.truth[f]), vp = fitter.cost(stage, voxels.points(), pose),
                       vq = fitter.cost(stage, voxels.points(), q);
          if (use_silhouettes) fitter.set_silhouettes(views, enabled);
          std::fprintf(stderr, " vox/ray truth %.3f/%.3f tracked %.3f/%.3f fromtruth %.3f/%.3f |", vt, dt - vt, vp, dp - vp, vq, dq - vq);
        }
        for (int k = 0; k < body::kDofs; ++k) {
          const double e = k < 3 ? (q[k] - seq.truth[f][k]) * 1000.0
                                 : std::remainder(q[k] - seq.truth[f][k], 2 * std::numbers::pi) * 180.0 / std::numbers::pi;
          if (std::abs(e) > (k < 3 ? 20.0 : 3.0))
            std::fprintf(stderr, " %.*s %+.0f", static_cast<int>(body::kDofTable[k].name.size()), body::kDofTable[k].name.data(), e);
        }
        std::fprintf(stderr, "\n");
      }
    }
    result.frames.push_back(fr);
    result.poses.push_back(pose);
    errors.push_back(fr.error_mm);
    angles.push_back(fr.angle_deg);
    joint_angles.push_back(fr.joint_angle_deg);
    ball_joints.push_back(fr.ball_joint_deg);
    carve_ms.push_back(t_carve);
    if (f > 0 && !report.initialized) {  // warm-started frames
      fit_ms.push_back(t_fit);
      fit_cpu_ms.push_back(cpu_fit);
    }
    if (report.initialized && f > 0) ++result.reinitializations;
    if (report.lost) ++result.losses;
    if (options.induce_loss_frame >= 0 && f >= options.induce_loss_frame && result.recovery_frames < 0 &&
        fr.error_mm < 30.0)
      result.recovery_frames = f - options.induce_loss_frame;
    if (progress) progress->update(f + 1);
  }
  result.error_mm = summarize(errors);
  result.angle_deg = summarize(angles);
  result.joint_angle_deg = summarize(joint_angles);
  result.ball_joint_deg = summarize(ball_joints);
  result.dof = dof_errors(result.poses, seq.truth);
  result.ms_silhouette = seq.ms_silhouette_per_frame;
  result.ms_carve_median = median(carve_ms);
  result.ms_fit_median = median(fit_ms);
  result.ms_fit_cpu_median = median(fit_cpu_ms);
  double s = 0;
  for (double v : fit_ms) s += v;
  result.ms_fit_mean = fit_ms.empty() ? 0 : s / fit_ms.size();
  return result;
}

JsonValue result_json(const RenderedSequence& seq, const RunOptions& options, const RunResult& r) {
  JsonValue o = JsonValue::new_object();
  o.set("sequence", seq.name);
  o.set("voxel_mm", options.voxel_m * 1000.0);
  o.set("mode", options.mode == fit::FitMode::kFull ? "full" : "obe");
  o.set("frames", r.error_mm.frames);
  o.set("mean_mm", r.error_mm.mean);
  o.set("max_mm", r.error_mm.max);
  o.set("min_mm", r.error_mm.min);
  o.set("std_mm", r.error_mm.std);
  o.set("angle_mean_deg", r.angle_deg.mean);
  o.set("angle_max_deg", r.angle_deg.max);
  o.set("angle_min_deg", r.angle_deg.min);
  o.set("angle_std_deg", r.angle_deg.std);
  // The 26 joint angles alone (the pelvis' world tilt, obliquity and heading out).
  o.set("joint_angle_mean_deg", r.joint_angle_deg.mean);
  // Shoulders and hips as rotations (the angle between the fitted and the
  // true one), free of the Euler angles' ambiguity with an arm overhead.
  o.set("ball_joint_mean_deg", r.ball_joint_deg.mean);
  o.set("ball_joint_max_deg", r.ball_joint_deg.max);
  o.set("angle_per_dof_deg", dof_errors_json(r.dof, true));
  o.set("root_error_mm", dof_errors_json(r.dof, false));
  if (options.start_at_truth) o.set("start_at_truth", true);
  o.set("performer_height_m", seq.shape.height);
  o.set("model_height_m", r.model_height_m);
  if (r.calibrated) {
    JsonValue c = JsonValue::new_object();
    c.set("frames", options.calibrate_frames);
    c.set("height_scale", r.calibration.height_scale);
    c.set("arm_scale", r.calibration.arm_scale);
    c.set("leg_scale", r.calibration.leg_scale);
    c.set("girth_scale", r.calibration.girth_scale);
    c.set("height_m", r.calibration.shape.height);
    c.set("ms", r.calibration_ms);
    o.set("calibration", c);
  }
  JsonValue ms = JsonValue::new_object();
  ms.set("silhouettes", r.ms_silhouette);
  ms.set("carve", r.ms_carve_median);
  ms.set("fit", r.ms_fit_median);
  ms.set("total", r.ms_silhouette + r.ms_carve_median + r.ms_fit_median);
  o.set("ms_per_frame", ms);
  o.set("fit_ms_mean", r.ms_fit_mean);
  o.set("fit_cpu_ms_median", r.ms_fit_cpu_median);
  double rays = 0;
  for (const FrameResult& f : r.frames) rays += f.silhouette_rays;
  o.set("silhouette_rays_mean", r.frames.empty() ? 0.0 : rays / r.frames.size());
  o.set("reinitializations", r.reinitializations);
  o.set("losses_detected", r.losses);
  o.set("mask_agreement", seq.mask_agreement);
  o.set("retarget_mean_mm", seq.retarget_mean_mm);
  if (options.induce_loss_frame >= 0) o.set("recovery_frames", r.recovery_frames);
  JsonValue per = JsonValue::new_array();
  for (const FrameResult& f : r.frames) per.push(f.error_mm);
  o.set("error_mm_per_frame", per);
  return o;
}

std::string result_csv(const RunResult& r) {
  std::string s = "frame,error_mm,angle_deg,voxels,iterations,carve_ms,fit_ms,lost,initialized,rms_mm,coverage,truth_rms_mm,truth_coverage,fit_cost,truth_cost,silhouette_missed,truth_silhouette_missed";
  for (int j = 0; j < body::kSegments; ++j) s += ",err_" + std::string(body::kSegmentNames[j]) + "_mm";
  s += ",ray_cost,truth_ray_cost\n";
  char line[256];
  for (std::size_t i = 0; i < r.frames.size(); ++i) {
    const FrameResult& f = r.frames[i];
    std::snprintf(line, sizeof line, "%zu,%.3f,%.4f,%d,%d,%.3f,%.3f,%d,%d,%.2f,%.3f,%.2f,%.3f,%.5f,%.5f,%.4f,%.4f\n", i, f.error_mm,
                  f.angle_deg, f.voxels, f.iterations, f.ms_carve, f.ms_fit, f.lost ? 1 : 0, f.initialized ? 1 : 0,
                  f.rms_mm, f.coverage, f.truth_rms_mm, f.truth_coverage, f.fit_cost, f.truth_cost,
                  f.silhouette_missed, f.truth_silhouette_missed);
    s += line;
    s.pop_back();  // the per-segment errors follow on the same row
    for (int j = 0; j < body::kSegments; ++j) {
      std::snprintf(line, sizeof line, ",%.1f", f.segment_error_mm[j]);
      s += line;
    }
    std::snprintf(line, sizeof line, ",%.5f,%.5f\n", f.ray_cost, f.truth_ray_cost);
    s += line;
  }
  return s;
}

std::string dof_csv(const RenderedSequence& seq, const RunResult& r) {
  std::string s = "frame,dof,truth,fit,error\n";
  char line[160];
  for (std::size_t i = 0; i < r.poses.size() && i < seq.truth.size(); ++i) {
    const body::Pose d = pose_difference(r.poses[i], seq.truth[i]);
    for (int k = 0; k < body::kDofs; ++k) {
      const auto& name = body::kDofTable[k].name;
      std::snprintf(line, sizeof line, "%zu,%.*s,%.4f,%.4f,%.4f\n", i, static_cast<int>(name.size()), name.data(),
                    dof_display_value(k, seq.truth[i][k]), dof_display_value(k, r.poses[i][k]),
                    dof_display_value(k, d[k]));
      s += line;
    }
  }
  return s;
}

Status plot_errors(const std::string& path, const std::string& title, const std::vector<PlotSeries>& series,
                   const std::string& y_label) {
  const int w = 900, h = 420, left = 70, right = 20, top = 40, bottom = 50;
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  std::size_t n = 0;
  double ymax = 10;
  for (const auto& s : series) {
    n = std::max(n, s.values.size());
    for (double v : s.values) ymax = std::max(ymax, v);
  }
  ymax = std::ceil(ymax / 10.0) * 10.0;
  if (n < 2) n = 2;
  const auto px = [&](double i) { return left + static_cast<int>(std::lround(i * (w - left - right) / (n - 1.0))); };
  const auto py = [&](double v) { return h - bottom - static_cast<int>(std::lround(v * (h - top - bottom) / ymax)); };
  const cv::Scalar grid(225, 225, 225), ink(40, 40, 40);
  const int ysteps = 5;
  for (int k = 0; k <= ysteps; ++k) {
    const double v = ymax * k / ysteps;
    cv::line(img, {left, py(v)}, {w - right, py(v)}, grid, 1);
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.0f", v);
    cv::putText(img, buf, {8, py(v) + 5}, cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1, cv::LINE_AA);
  }
  const int xstep = n > 60 ? 10 : 5;
  for (std::size_t i = 0; i < n; i += xstep) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%zu", i);
    cv::putText(img, buf, {px(i) - 6, h - bottom + 18}, cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1, cv::LINE_AA);
  }
  cv::rectangle(img, {left, top}, {w - right, h - bottom}, ink, 1);
  cv::putText(img, title, {left, 25}, cv::FONT_HERSHEY_SIMPLEX, 0.6, ink, 1, cv::LINE_AA);
  cv::putText(img, "frame", {w / 2 - 20, h - 12}, cv::FONT_HERSHEY_SIMPLEX, 0.5, ink, 1, cv::LINE_AA);
  cv::putText(img, y_label, {left + 5, top + 15}, cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1, cv::LINE_AA);
  const cv::Scalar colours[] = {{200, 80, 30}, {40, 150, 40}, {30, 30, 200}, {160, 60, 160}, {0, 140, 200}, {90, 90, 90}};
  for (std::size_t k = 0; k < series.size(); ++k) {
    const cv::Scalar col = colours[k % 6];
    std::vector<cv::Point> pts;
    for (std::size_t i = 0; i < series[k].values.size(); ++i) pts.emplace_back(px(i), py(series[k].values[i]));
    if (pts.size() >= 2) cv::polylines(img, pts, false, col, 2, cv::LINE_AA);
    const int ly = top + 18 + 18 * static_cast<int>(k);
    cv::line(img, {w - right - 190, ly - 4}, {w - right - 165, ly - 4}, col, 2);
    cv::putText(img, series[k].label, {w - right - 160, ly}, cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1, cv::LINE_AA);
  }
  // Encode and write atomically (old file or new, never half).
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", img, png)) return make_error(path, "", "PNG encoding failed");
  return hal::write_file_atomic(path, std::string_view(reinterpret_cast<const char*>(png.data()), png.size()));
}

Status plot_dof_errors(const std::string& path, const std::string& title, const std::vector<DofSeries>& series) {
  constexpr int kAngles = body::kDofs - 3;
  const int group = 6 + 7 * static_cast<int>(series.size());
  const int left = 60, right = 20, top = 60, bottom = 170;
  const int w = left + right + group * kAngles, h = 560;
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  double ymax = 2;
  for (const auto& s : series)
    for (int k = 3; k < body::kDofs; ++k) ymax = std::max(ymax, s.errors[k].mean_abs);
  ymax = std::ceil(ymax / 2.0) * 2.0;
  const auto py = [&](double v) { return h - bottom - static_cast<int>(std::lround(v * (h - top - bottom) / ymax)); };
  const cv::Scalar grid(225, 225, 225), ink(40, 40, 40);
  for (double v = 0; v <= ymax + 1e-9; v += ymax > 10 ? 2.0 : 1.0) {
    cv::line(img, {left, py(v)}, {w - right, py(v)}, grid, 1);
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.0f", v);
    cv::putText(img, buf, {left - 30, py(v) + 5}, cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1, cv::LINE_AA);
  }
  cv::putText(img, title, {left, 22}, cv::FONT_HERSHEY_SIMPLEX, 0.6, ink, 1, cv::LINE_AA);
  cv::putText(img, "deg: bar = mean |error|, black tick = |bias| (mean signed error)", {left, 44},
              cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1, cv::LINE_AA);
  const cv::Scalar colours[] = {{200, 80, 30}, {40, 150, 40}, {30, 30, 200}, {160, 60, 160}, {0, 140, 200}, {90, 90, 90}};
  for (int k = 3; k < body::kDofs; ++k) {
    const int x0 = left + (k - 3) * group + 3;
    for (std::size_t i = 0; i < series.size(); ++i) {
      const DofError& e = series[i].errors[k];
      const int x = x0 + 7 * static_cast<int>(i);
      cv::rectangle(img, {x, py(e.mean_abs)}, {x + 5, py(0)}, colours[i % 6], cv::FILLED);
      cv::line(img, {x - 1, py(std::abs(e.bias))}, {x + 6, py(std::abs(e.bias))}, ink, 2);
    }
    // The DOF's name, written vertically under its group.
    const std::string name(body::kDofTable[k].name);
    cv::Mat label(group, bottom - 10, CV_8UC3, cv::Scalar(255, 255, 255));
    cv::putText(label, name, {4, group / 2 + 4}, cv::FONT_HERSHEY_SIMPLEX, 0.4, ink, 1, cv::LINE_AA);
    cv::Mat turned;
    cv::rotate(label, turned, cv::ROTATE_90_CLOCKWISE);
    const int lx = left + (k - 3) * group;
    if (lx + turned.cols <= w && h - bottom + 5 + turned.rows <= h)
      turned.copyTo(img(cv::Rect(lx, h - bottom + 5, turned.cols, turned.rows)));
  }
  cv::rectangle(img, {left, top}, {w - right, h - bottom}, ink, 1);
  for (std::size_t i = 0; i < series.size(); ++i) {
    const int lx = w - right - 170, ly = top + 18 + 18 * static_cast<int>(i);
    cv::rectangle(img, {lx, ly - 10}, {lx + 20, ly}, colours[i % 6], cv::FILLED);
    cv::putText(img, series[i].label, {lx + 26, ly}, cv::FONT_HERSHEY_SIMPLEX, 0.45, ink, 1, cv::LINE_AA);
  }
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", img, png)) return make_error(path, "", "PNG encoding failed");
  return hal::write_file_atomic(path, std::string_view(reinterpret_cast<const char*>(png.data()), png.size()));
}

}  // namespace hullcap::tools::eval
