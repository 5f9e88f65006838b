// `hullcap eval`: the accuracy of the whole pipeline against ground truth
// (paper section 5.1), one run or the paper's tables (docs/fitting.md).
//
//   hullcap eval --sequence linear_walk --voxel-mm 35 --mode full --json out.json --plot out.png
//   hullcap eval --motion clip.bvh --start 1.0 --frames 50
//   hullcap eval --paper-tables --out docs/paper-tables

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <string>
#include <utility>
#include <vector>

#include "command.hpp"
#include "eval_pipeline.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/hal/rig_file.hpp"
#include "hullcap/sim/motion_source.hpp"

namespace hullcap::tools {
namespace {

const char* kUsage =
    "usage: hullcap eval (--sequence NAME | --motion FILE.bvh [--start SECONDS --frames N])\n"
    "                    [--voxel-mm 25|35|45|...] [--mode obe|full] [--input images|masks]\n"
    "                    [--cameras 0,1,2,3,4] [--rig FILE] [--optimizer lm|gradient]\n"
    "                    [--noise SHARE] [--drop-camera C --drop-start F --drop-frames N]\n"
    "                    [--induce-loss FRAME] [--learn-frames N] [--no-silhouettes]\n"
    "                    [--json OUT] [--csv OUT] [--dof-csv OUT] [--plot OUT.png] [--start-at-truth]\n"
    "                    [--surface-steps N]  (sub-voxel surface points, N bisections per edge:\n"
    "                                          default 4 in full mode, 0 (voxel centres) in obe mode)\n"
    "                    [--performer-height M] [--performer-legs SCALE]  (render another build than the\n"
    "                                          1.80 m model; tracked with the 1.80 m model unless --calibrate)\n"
    "                    [--calibrate N]  (the model's shape estimated from the first N frames, paper 5.2)\n"
    "                    [--model default|performer]  (the model tracked: the 1.80 m body, or the performer's own)\n"
    "       hullcap eval --paper-tables [--out DIR] [--input images|masks] [--quick]\n";

struct PaperRow {
  double voxel, mean, max, min, std;
};
struct PaperSequence {
  const char* name;
  const char* title;
  const char* table;
  PaperRow rows[3];          // 25, 35, 45 mm (Tables 1-4)
  PaperRow angle_rows[3];    // Table 5: mean, min, max, std in the mean/max/min/std slots
};
// The paper's published figures (Bottino & Laurentini 2001, Tables 1-5).
const PaperSequence kPaper[] = {
    {"linear_walk", "Linear walk", "Table 1",
     {{25, 17.05, 21.54, 12.61, 2.37}, {35, 16.31, 23.25, 9.91, 3.23}, {45, 18.69, 23.93, 11.60, 3.36}},
     {{25, 1.56, 4.97, 0.46, 1.01}, {35, 1.54, 5.11, 0.72, 0.97}, {45, 1.75, 5.72, 0.54, 1.13}}},
    {"circular_walk", "Circular walk", "Table 2",
     {{25, 22.54, 34.18, 13.51, 3.99}, {35, 21.67, 29.68, 12.07, 3.91}, {45, 22.90, 33.55, 12.64, 3.69}},
     {{25, 1.66, 2.58, 0.90, 0.58}, {35, 1.58, 2.53, 0.80, 0.51}, {45, 1.75, 2.62, 0.81, 0.57}}},
    {"run", "Run", "Table 3",
     {{25, 24.34, 37.22, 16.37, 5.03}, {35, 18.44, 25.57, 9.20, 3.79}, {45, 22.10, 31.61, 12.32, 4.55}},
     {{25, 1.63, 3.24, 0.86, 0.67}, {35, 1.26, 2.31, 0.66, 0.48}, {45, 1.44, 2.31, 0.91, 0.40}}},
    {"gymnastic", "Gymnastic", "Table 4",
     {{25, 18.57, 29.42, 12.22, 1.28}, {35, 17.93, 32.65, 11.65, 3.97}, {45, 18.57, 30.90, 9.52, 4.42}},
     {{25, 3.96, 10.91, 0.73, 3.71}, {35, 4.01, 9.85, 0.83, 3.37}, {45, 4.29, 10.52, 0.76, 3.70}}},
};

std::string fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

std::string today_utc() {
  std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char b[64];
  std::strftime(b, sizeof b, "%Y-%m-%d %H:%M UTC", &tm);
  return b;
}

std::string machine_description() {
  std::string cpu = "unknown CPU";
  if (auto info = hal::read_file("/proc/cpuinfo")) {
    const std::string& s = *info;
    const auto p = s.find("model name");
    if (p != std::string::npos) {
      const auto colon = s.find(':', p);
      const auto end = s.find('\n', p);
      if (colon != std::string::npos && end != std::string::npos) cpu = s.substr(colon + 2, end - colon - 2);
    }
    int count = 0;
    for (std::size_t q = s.find("processor"); q != std::string::npos; q = s.find("processor", q + 1)) ++count;
    cpu += " (" + std::to_string(count) + " logical CPUs)";
  }
  return cpu;
}

Result<Rig> load_rig(Args& args) {
  const std::string path = args.value_or("rig", shared_dir() + "/benchmark/paper_rig.json");
  return hal::load_rig_file(path);
}

int run_single(Args& args) {
  const auto sequence = args.value("sequence");
  const auto motion_path = args.value("motion");
  const auto start = args.number("start", 0, 1e6);
  const auto frames = args.integer("frames", 1, 100000);
  const double voxel_mm = args.number("voxel-mm", 5, 500).value_or(35);
  const std::string mode = args.value_or("mode", "full");
  const std::string input = args.value_or("input", "images");
  const auto cameras = args.int_list("cameras", 0, 31);
  const std::string optimizer = args.value_or("optimizer", "lm");
  const double noise = args.number("noise", 0, 0.5).value_or(0);
  const int drop_camera = static_cast<int>(args.integer("drop-camera", 0, 31).value_or(-1));
  const int drop_start = static_cast<int>(args.integer("drop-start", 0, 100000).value_or(0));
  const int drop_frames = static_cast<int>(args.integer("drop-frames", 0, 100000).value_or(10));
  const int induce = static_cast<int>(args.integer("induce-loss", 0, 100000).value_or(-1));
  const int learn = static_cast<int>(args.integer("learn-frames", 1, 10000).value_or(60));
  const auto json_out = args.value("json");
  const auto csv_out = args.value("csv");
  const auto dof_csv_out = args.value("dof-csv");
  const bool start_at_truth = args.flag("start-at-truth");
  const int surface_steps = static_cast<int>(args.integer("surface-steps", 0, 12).value_or(-1));
  const auto plot_out = args.value("plot");
  const bool no_silhouettes = args.flag("no-silhouettes");
  const auto performer_height = args.number("performer-height", 1.2, 2.4);
  const auto performer_legs = args.number("performer-legs", 0.8, 1.25);
  const int calibrate = static_cast<int>(args.integer("calibrate", 1, 1000).value_or(0));
  const auto model_arg = args.value("model");
  if (!args.finish()) return usage_error(args, args.error());
  if (sequence.has_value() == motion_path.has_value())
    return usage_error(args, "give exactly one of --sequence NAME and --motion FILE.bvh");
  if (mode != "obe" && mode != "full") return usage_error(args, "--mode: expected obe or full, got '" + mode + "'");
  if (input != "images" && input != "masks")
    return usage_error(args, "--input: expected images or masks, got '" + input + "'");
  if (optimizer != "lm" && optimizer != "gradient")
    return usage_error(args, "--optimizer: expected lm or gradient, got '" + optimizer + "'");
  if (sequence && (start || frames)) return usage_error(args, "--start/--frames go with --motion");
  if (model_arg && *model_arg != "default" && *model_arg != "performer")
    return usage_error(args, "--model: expected default or performer, got '" + *model_arg + "'");
  if (model_arg && calibrate > 0) return usage_error(args, "--model and --calibrate exclude each other");

  auto rig = load_rig(args);
  if (!rig) return input_error(rig.error().text());
  sim::MotionOptions performer;
  if (performer_height) performer.height_m = *performer_height;
  if (performer_legs) performer.leg_scale = *performer_legs;
  auto motion = sequence ? sim::load_benchmark_sequence(*sequence, shared_dir(), performer)
                         : sim::load_bvh_motion(*motion_path, start, frames ? std::optional<int>(static_cast<int>(*frames))
                                                                            : std::nullopt,
                                                performer);
  if (!motion) return input_error(motion.error().text());

  eval::RenderOptions ro;
  ro.from_images = input == "images";
  ro.learn_frames = learn;
  ProgressBar bar("eval: render " + motion->name, static_cast<long>(motion->poses.size()));
  auto seq = eval::render_sequence(*rig, *motion, ro, &bar);
  bar.finish();
  if (!seq) return input_error(seq.error().text());

  eval::RunOptions run;
  run.voxel_m = voxel_mm / 1000.0;
  run.mode = mode == "full" ? fit::FitMode::kFull : fit::FitMode::kObe;
  run.fit_config.optimizer = optimizer == "lm" ? fit::Optimizer::kLevenbergMarquardt : fit::Optimizer::kGradient;
  run.silhouettes = !no_silhouettes;
  if (cameras) {
    run.cameras = 0;
    for (int c : *cameras) {
      if (c >= static_cast<int>(rig->cameras.size()))
        return usage_error(args, "--cameras: the rig has no camera " + std::to_string(c));
      run.cameras |= 1u << c;
    }
  }
  run.mask_noise = noise;
  run.drop_camera = drop_camera;
  run.drop_start = drop_start;
  run.drop_frames = drop_frames;
  run.induce_loss_frame = induce;
  run.start_at_truth = start_at_truth;
  run.surface_steps = surface_steps;
  // Another build than the model's: the box's default model, or calibrated.
  run.model_default_shape = model_arg ? *model_arg == "default" : performer_height.has_value() || performer_legs.has_value();
  run.calibrate_frames = calibrate;
  ProgressBar fit_bar("eval: carve + fit", static_cast<long>(seq->truth.size()));
  auto result = eval::run_fit(*rig, *seq, run, &fit_bar);
  fit_bar.finish();
  if (!result) return input_error(result.error().text());

  const auto& r = *result;
  std::printf("%s: %d frames, %.0f mm voxels, %s mode, %s input\n", seq->name.c_str(), r.error_mm.frames, voxel_mm,
              mode.c_str(), input.c_str());
  if (r.calibrated)
    std::printf("  calibration (%d frames, %.0f ms): height x %.3f, arms x %.3f, legs x %.3f, girth x %.3f: "
                "model %.3f m, performer %.3f m\n",
                calibrate, r.calibration_ms, r.calibration.height_scale, r.calibration.arm_scale,
                r.calibration.leg_scale, r.calibration.girth_scale, r.model_height_m, seq->shape.height);
  else if (run.model_default_shape)
    std::printf("  model %.3f m (the default body), performer %.3f m\n", r.model_height_m, seq->shape.height);
  std::printf("  posture error  mean %.2f  max %.2f  min %.2f  std %.2f mm\n", r.error_mm.mean, r.error_mm.max,
              r.error_mm.min, r.error_mm.std);
  std::printf("  angular error  mean %.2f  max %.2f  min %.2f  std %.2f deg\n", r.angle_deg.mean, r.angle_deg.max,
              r.angle_deg.min, r.angle_deg.std);
  std::printf("  joint angles   mean %.2f deg (the 26 without the pelvis' world orientation)\n",
              r.joint_angle_deg.mean);
  std::printf("  ball joints    mean %.2f  max %.2f deg (shoulders and hips as rotations: fitted vs true)\n",
              r.ball_joint_deg.mean, r.ball_joint_deg.max);
  {
    // The DOFs that carry the angular error: mean |error|, bias (mean signed
    // error, fit - truth) and spread, largest first.
    std::vector<int> order;
    for (int k = 3; k < body::kDofs; ++k) order.push_back(k);
    std::sort(order.begin(), order.end(), [&](int a, int b) { return r.dof[a].mean_abs > r.dof[b].mean_abs; });
    std::printf("  largest DOF errors (deg, mean |e| / bias / std):");
    for (int i = 0; i < 6; ++i) {
      const auto& e = r.dof[order[i]];
      const auto& name = body::kDofTable[order[i]].name;
      std::printf("%s %.*s %.1f/%+.1f/%.1f", i ? "," : "", static_cast<int>(name.size()), name.data(), e.mean_abs, e.bias,
                  e.std);
    }
    std::printf("\n");
  }
  if (start_at_truth) std::printf("  (every frame started at the true pose: one warm fit per frame)\n");
  std::printf("  ms per frame   silhouettes %.2f  carve %.2f  fit %.2f (median, warm-started)\n", r.ms_silhouette,
              r.ms_carve_median, r.ms_fit_median);
  std::printf("  losses detected %d, re-initialisations %d", r.losses, r.reinitializations);
  if (induce >= 0) std::printf(", recovery after induced loss: %d frames", r.recovery_frames);
  std::printf("\n");
  if (json_out) {
    if (auto st = hal::write_file_atomic(*json_out, format_json(eval::result_json(*seq, run, r)) + "\n"); !st)
      return input_error(st.error().text());
  }
  if (csv_out) {
    if (auto st = hal::write_file_atomic(*csv_out, eval::result_csv(r)); !st) return input_error(st.error().text());
  }
  if (dof_csv_out) {
    if (auto st = hal::write_file_atomic(*dof_csv_out, eval::dof_csv(*seq, r)); !st)
      return input_error(st.error().text());
  }
  if (plot_out) {
    std::vector<double> e;
    for (const auto& f : r.frames) e.push_back(f.error_mm);
    if (auto st = eval::plot_errors(*plot_out, seq->name + " (" + fmt("%.0f", voxel_mm) + " mm, " + mode + ")",
                                    {{fmt("%.0f mm", voxel_mm), e}});
        !st)
      return input_error(st.error().text());
  }
  return 0;
}

// ------------------------------------------------------------ paper tables

// Markdown: one row per angular DOF, one column per run: mean |error| /
// bias (mean of fit - truth) / spread (std of the signed error), degrees;
// the cells of the largest contributors in bold.
std::string per_dof_table(const std::vector<std::pair<std::string, eval::RunResult>>& runs) {
  std::string md =
      "## Angle errors per DOF (full mode, 35 mm; degrees)\n\n"
      "Each cell: mean |error| / bias (mean of fit - truth) / std of the signed error, over the frames. A bias far "
      "from 0 with a small std is a constant offset (the objective or a prior: the truth is our own model at the "
      "retargeted pose, so not the retargeting); a large std with a bias near 0 is noise (a DOF the silhouettes barely "
      "show). Bold: the five largest mean |error| of the column. The last rows: "
      "the Table 5 figure (the mean over the 29 angles, the pelvis' world orientation included) and the mean over the "
      "26 joint angles.\n\n| DOF |";
  std::string rule = "|---|";
  std::vector<std::vector<int>> top(runs.size());
  for (std::size_t c = 0; c < runs.size(); ++c) {
    md += " " + runs[c].first + " |";
    rule += "---|";
    std::vector<int> order;
    for (int k = 3; k < body::kDofs; ++k) order.push_back(k);
    std::sort(order.begin(), order.end(),
              [&](int a, int b) { return runs[c].second.dof[a].mean_abs > runs[c].second.dof[b].mean_abs; });
    top[c].assign(order.begin(), order.begin() + 5);
  }
  md += "\n" + rule + "\n";
  for (int k = 3; k < body::kDofs; ++k) {
    md += "| " + std::string(body::kDofTable[k].name) + " |";
    for (std::size_t c = 0; c < runs.size(); ++c) {
      const eval::DofError& e = runs[c].second.dof[k];
      const bool bold = std::find(top[c].begin(), top[c].end(), k) != top[c].end();
      const std::string cell = fmt("%.1f", e.mean_abs) + " / " + fmt("%+.1f", e.bias) + " / " + fmt("%.1f", e.std);
      md += " " + (bold ? "**" + cell + "**" : cell) + " |";
    }
    md += "\n";
  }
  md += "| mean of 29 (Table 5) |";
  for (const auto& r : runs) md += " " + fmt("%.2f", r.second.angle_deg.mean) + " |";
  md += "\n| mean of 26 joint angles |";
  for (const auto& r : runs) md += " " + fmt("%.2f", r.second.joint_angle_deg.mean) + " |";
  md += "\n";
  return md;
}

struct TableRun {
  std::string label;
  eval::RunOptions options;
};

int run_paper_tables(Args& args) {
  const std::string out_dir = args.value_or("out", source_dir() + "/docs/paper-tables");
  const std::string input = args.value_or("input", "images");
  const bool quick = args.flag("quick");
  if (!args.finish()) return usage_error(args, args.error());
  if (input != "images" && input != "masks")
    return usage_error(args, "--input: expected images or masks, got '" + input + "'");
  auto rig = load_rig(args);
  if (!rig) return input_error(rig.error().text());
  if (auto st = hal::make_directories(out_dir); !st) return input_error(st.error().text());
  const auto t_start = std::chrono::steady_clock::now();

  std::string md;
  md += "# hullcap vs. the paper: posture accuracy (paper section 5.1, Tables 1-5)\n\n";
  md += "Generated by `hullcap eval --paper-tables" + std::string(quick ? " --quick" : "") + "` on " + today_utc() +
        ", machine: " + machine_description() + ", one thread.\n\n";
  md += "Rig: ../shared/benchmark/paper_rig.json (5 cameras, 640x480, 4 around at 1.5 m + 1 overhead). "
        "Input: " + std::string(input == "images" ? "rendered YUYV images through the background model (silhouettes)"
                                                  : "the studio's ground-truth masks") +
        ". Performer: the default 1.80 m model (the paper's dummy). Motion: real CMU clips "
        "(../shared/benchmark/paper_sequences.json). One set of defaults for every sequence (FitConfig{}); "
        "the fit gets the voxels and the silhouettes (silhouette-consistency term, docs/fitting.md).\n\n"
        "Posture error = mean distance between corresponding mesh vertices of the true and the recovered model, "
        "per frame; the tables give mean / max / min / std over the frames, in mm. Angular error = mean absolute "
        "error over the 29 angular DOF, per frame, in degrees.\n\n";

  JsonValue all = JsonValue::new_object();
  JsonValue runs_json = JsonValue::new_array();
  std::string angle_md =
      "## Table 5: angular errors (degrees, per-frame mean over the 29 angles; full mode)\n\n"
      "The last column (not in the paper) is the angle between the fitted and the true rotation of the "
      "shoulders and hips, free of the Euler angles' ambiguity with a limb overhead.\n\n"
      "| Sequence | Voxel | Mean | Min | Max | St. dev. | paper Mean | paper Min | paper Max | paper St. dev. | "
      "Ball joints as rotations, mean / max |\n"
      "|---|---|---|---|---|---|---|---|---|---|---|\n";
  std::string robust_md =
      "## Robustness (full mode, 35 mm voxels)\n\n"
      "| Sequence | Run | Mean | Max | Min | St. dev. | Angle mean (deg) | Losses | Re-inits |\n"
      "|---|---|---|---|---|---|---|---|---|\n";
  std::string loss_md =
      "## Induced tracking loss (full mode, 35 mm): at frame 10 the tracker is moved 1.5 m away and turned "
      "by 2 rad\n\n"
      "| Sequence | Loss detected | Frames to recover (error < 30 mm) | Mean error after recovery (mm) |\n"
      "|---|---|---|---|\n";
  std::string speed_md =
      "## Time per frame (ms, median over warm-started frames; one core)\n\n"
      "| Sequence | Voxel | Mode | Silhouettes (5 cams) | Carve | Fit | Voxels (mean) |\n|---|---|---|---|---|---|---|\n";
  std::string goals_md = "## Goals (issue 4)\n\n";
  bool goal_full = true, goal_max = true, goal_obe = true, goal_angle = true, goal_loss = true;
  std::string heldout_md =
      "## Clips the defaults were not tuned on (full mode 35 mm, obe 40 mm)\n\n"
      "| Sequence | Mode | Voxel | Mean | Max | Min | St. dev. | Angle mean (deg) | Ball joints as rotations, mean (deg) |\n"
      "|---|---|---|---|---|---|---|---|---|\n";

  const auto do_runs = [&](const std::string& seq_name, const std::vector<TableRun>& runs, std::vector<eval::RunResult>& results,
                           eval::RenderedSequence& seq_out, const sim::MotionOptions& build = {}) -> int {
    auto motion = sim::load_benchmark_sequence(seq_name, shared_dir(), build);
    if (!motion) return input_error(motion.error().text());
    if (quick && motion->poses.size() > 12) motion->poses.resize(12);
    eval::RenderOptions ro;
    ro.from_images = input == "images";
    ProgressBar bar("render " + seq_name, static_cast<long>(motion->poses.size()));
    auto seq = eval::render_sequence(*rig, *motion, ro, &bar);
    bar.finish();
    if (!seq) return input_error(seq.error().text());
    for (const TableRun& tr : runs) {
      ProgressBar fb(seq_name + " " + tr.label, static_cast<long>(seq->truth.size()));
      auto r = eval::run_fit(*rig, *seq, tr.options, &fb);
      fb.finish();
      if (!r) return input_error(r.error().text());
      JsonValue j = eval::result_json(*seq, tr.options, *r);
      j.set("run", tr.label);
      runs_json.push(j);
      std::fprintf(stderr, "  %-14s %-28s mean %6.2f  max %6.2f mm  angle %5.2f deg  fit %6.2f ms\n",
                   seq_name.c_str(), tr.label.c_str(), r->error_mm.mean, r->error_mm.max, r->angle_deg.mean,
                   r->ms_fit_median);
      results.push_back(std::move(*r));
    }
    seq_out = std::move(*seq);
    return 0;
  };
  const auto base = [](double voxel_mm, fit::FitMode mode) {
    eval::RunOptions o;
    o.voxel_m = voxel_mm / 1000.0;
    o.mode = mode;
    return o;
  };
  const auto row = [](const eval::Summary& s) {
    return fmt("%.2f", s.mean) + " | " + fmt("%.2f", s.max) + " | " + fmt("%.2f", s.min) + " | " + fmt("%.2f", s.std);
  };
  const auto mean_voxels = [](const eval::RunResult& r) {
    double s = 0;
    for (const auto& f : r.frames) s += f.voxels;
    return r.frames.empty() ? 0.0 : s / r.frames.size();
  };

  // Per-DOF angle errors of the full 35 mm runs (the Table 5 cells), per sequence.
  std::vector<std::pair<std::string, eval::RunResult>> per_dof_runs;
  for (const PaperSequence& ps : kPaper) {
    std::vector<TableRun> runs;
    for (double v : {25.0, 35.0, 45.0}) runs.push_back({fmt("full %.0f mm", v), base(v, fit::FitMode::kFull)});
    runs.push_back({"obe 40 mm", base(40, fit::FitMode::kObe)});
    for (double v : {25.0, 35.0, 45.0}) runs.push_back({fmt("obe %.0f mm", v), base(v, fit::FitMode::kObe)});
    TableRun four{"4 cameras (no overhead)", base(35, fit::FitMode::kFull)};
    four.options.cameras = 0x0f;
    runs.push_back(four);
    TableRun drop{"camera 1 missing 10 frames", base(35, fit::FitMode::kFull)};
    drop.options.drop_camera = 1;
    drop.options.drop_start = -1;  // the middle 10 frames
    drop.options.drop_frames = 10;
    runs.push_back(drop);
    TableRun noise{"silhouette noise 1 %", base(35, fit::FitMode::kFull)};
    noise.options.mask_noise = 0.01;
    runs.push_back(noise);
    TableRun loss{"induced loss at frame 10", base(35, fit::FitMode::kFull)};
    loss.options.induce_loss_frame = quick ? 4 : 10;
    runs.push_back(loss);
    std::vector<eval::RunResult> res;
    eval::RenderedSequence seq;
    if (int rc = do_runs(ps.name, runs, res, seq); rc) return rc;
    const int n = static_cast<int>(seq.truth.size());
    md += "## " + std::string(ps.table) + ": " + ps.title + " (" + std::to_string(n) + " frames, paper: " +
          fmt("%.0f", ps.name == std::string("circular_walk") ? 80 : ps.name == std::string("gymnastic") ? 40 : 42) + ")\n\n";
    md += "| Voxel | Mode | Mean | Max | Min | St. dev. | paper Mean | paper Max | paper Min | paper St. dev. |\n";
    md += "|---|---|---|---|---|---|---|---|---|---|\n";
    for (int k = 0; k < 3; ++k) {
      const PaperRow& p = ps.rows[k];
      md += "| " + fmt("%.0f", p.voxel) + " | full | " + row(res[k].error_mm) + " | " + fmt("%.2f", p.mean) + " | " +
            fmt("%.2f", p.max) + " | " + fmt("%.2f", p.min) + " | " + fmt("%.2f", p.std) + " |\n";
    }
    for (int k = 0; k < 3; ++k) {
      const PaperRow& p = ps.rows[k];
      md += "| " + fmt("%.0f", p.voxel) + " | obe | " + row(res[4 + k].error_mm) + " | " + fmt("%.2f", p.mean) +
            " | " + fmt("%.2f", p.max) + " | " + fmt("%.2f", p.min) + " | " + fmt("%.2f", p.std) + " |\n";
    }
    md += "| 40 | obe | " + row(res[3].error_mm) + " | - | - | - | - |\n\n";
    md += "![" + std::string(ps.title) + "](" + std::string(ps.name) + ".png)\n\n";
    for (int k = 0; k < 3; ++k) {
      const PaperRow& p = ps.angle_rows[k];
      const eval::Summary& a = res[k].angle_deg;
      angle_md += "| " + std::string(ps.title) + " | " + fmt("%.0f", p.voxel) + " | " + fmt("%.2f", a.mean) + " | " +
                  fmt("%.2f", a.min) + " | " + fmt("%.2f", a.max) + " | " + fmt("%.2f", a.std) + " | " +
                  fmt("%.2f", p.mean) + " | " + fmt("%.2f", p.min) + " | " + fmt("%.2f", p.max) + " | " +
                  fmt("%.2f", p.std) + " | " + fmt("%.2f", res[k].ball_joint_deg.mean) + " / " +
                  fmt("%.2f", res[k].ball_joint_deg.max) + " |\n";
    }
    for (int k = 7; k <= 9; ++k)
      robust_md += "| " + std::string(ps.title) + " | " + runs[k].label + " | " + row(res[k].error_mm) + " | " +
                   fmt("%.2f", res[k].angle_deg.mean) + " | " + std::to_string(res[k].losses) + " | " +
                   std::to_string(res[k].reinitializations) + " |\n";
    {
      const eval::RunResult& lr = res[10];
      const int f0 = runs[10].options.induce_loss_frame;
      double after = 0;
      int cnt = 0;
      if (lr.recovery_frames >= 0)
        for (std::size_t i = f0 + lr.recovery_frames; i < lr.frames.size(); ++i, ++cnt) after += lr.frames[i].error_mm;
      loss_md += "| " + std::string(ps.title) + " | " + (lr.losses > 0 ? "yes" : "no") + " | " +
                 (lr.recovery_frames >= 0 ? std::to_string(lr.recovery_frames) : std::string("never")) + " | " +
                 (cnt ? fmt("%.2f", after / cnt) : std::string("-")) + " |\n";
      if (lr.recovery_frames < 0 || lr.recovery_frames > 10) goal_loss = false;
    }
    for (int k : {0, 1, 2, 3}) {
      const char* mode = k == 3 ? "obe" : "full";
      const double vox = k == 3 ? 40 : ps.rows[k].voxel;
      speed_md += "| " + std::string(ps.title) + " | " + fmt("%.0f", vox) + " | " + mode + " | " +
                  fmt("%.2f", res[k].ms_silhouette) + " | " + fmt("%.2f", res[k].ms_carve_median) + " | " +
                  fmt("%.2f", res[k].ms_fit_median) + " | " + fmt("%.0f", mean_voxels(res[k])) + " |\n";
    }
    // Goals.
    if (res[1].error_mm.mean > 10.0) goal_full = false;
    if (res[1].error_mm.max > 25.0) goal_max = false;
    if (res[3].error_mm.mean > 20.0) goal_obe = false;
    const double angle_goal = ps.name == std::string("gymnastic") ? 3.0 : 1.5;
    if (res[1].angle_deg.mean > angle_goal) goal_angle = false;
    per_dof_runs.emplace_back(ps.title, res[1]);
    // Plot: full mode at the three voxel sizes (like Diagrams 1-4).
    std::vector<eval::PlotSeries> series;
    for (int k = 0; k < 3; ++k) {
      eval::PlotSeries s{fmt("full %.0f mm", ps.rows[k].voxel), {}};
      for (const auto& f : res[k].frames) s.values.push_back(f.error_mm);
      series.push_back(s);
    }
    eval::PlotSeries o{"obe 40 mm", {}};
    for (const auto& f : res[3].frames) o.values.push_back(f.error_mm);
    series.push_back(o);
    if (auto st = eval::plot_errors(out_dir + "/" + ps.name + ".png", std::string(ps.title) + ": posture error per frame",
                                    series);
        !st)
      return input_error(st.error().text());
  }
  // Held-out clips.
  for (const char* name : {"bow", "cartwheel"}) {
    std::vector<TableRun> runs = {{"full 35 mm", base(35, fit::FitMode::kFull)}, {"obe 40 mm", base(40, fit::FitMode::kObe)}};
    std::vector<eval::RunResult> res;
    eval::RenderedSequence seq;
    if (int rc = do_runs(name, runs, res, seq); rc) return rc;
    heldout_md += "| " + std::string(name) + " | full | 35 | " + row(res[0].error_mm) + " | " +
                  fmt("%.2f", res[0].angle_deg.mean) + " | " + fmt("%.2f", res[0].ball_joint_deg.mean) + " |\n";
    heldout_md += "| " + std::string(name) + " | obe | 40 | " + row(res[1].error_mm) + " | " +
                  fmt("%.2f", res[1].angle_deg.mean) + " | " + fmt("%.2f", res[1].ball_joint_deg.mean) + " |\n";
    std::vector<eval::PlotSeries> series;
    for (int k = 0; k < 2; ++k) {
      eval::PlotSeries s{runs[k].label, {}};
      for (const auto& f : res[k].frames) s.values.push_back(f.error_mm);
      series.push_back(s);
    }
    if (auto st = eval::plot_errors(out_dir + "/" + name + ".png", std::string(name) + ": posture error per frame", series);
        !st)
      return input_error(st.error().text());
  }
  // Performer calibration (paper 5.2): other builds than the model's, tracked
  // with the default model, with the shape calibrated from the first 5
  // frames, and with the performer's own shape (the best a calibration can do).
  std::string calibration_md =
      "## Performer calibration (paper section 5.2): linear walk, performers of other builds\n\n"
      "The tracker fits the default 1.80 m model, the shape calibrated from the first 5 frames "
      "(`--calibrate 5`: the pose re-fitted by D, the shape chosen by the silhouettes' agreement with the "
      "model's projected mesh), or the performer's own shape. Mean / max posture error (mm), between the "
      "performer's mesh and the model's.\n\n"
      "| Performer | Mode | Voxel | Default model | Calibrated | Own shape | Estimate: stature (m), height / arm / leg / girth scales |\n"
      "|---|---|---|---|---|---|---|\n";
  bool goal_calibration = true;
  {
    struct Build {
      const char* label;
      sim::MotionOptions options;
    };
    sim::MotionOptions tall, long_legs;
    tall.height_m = 1.98;
    long_legs.leg_scale = 1.10;
    for (const Build& b : {Build{"1.98 m (10 % taller)", tall}, Build{"legs 10 % longer (1.888 m)", long_legs}}) {
      std::vector<TableRun> runs;
      for (const auto& [mode, vox] : {std::pair{fit::FitMode::kObe, 40.0}, std::pair{fit::FitMode::kFull, 35.0}}) {
        const std::string m = mode == fit::FitMode::kObe ? "obe" : "full";
        TableRun plain{m + " default model", base(vox, mode)};
        plain.options.model_default_shape = true;
        TableRun calibrated{m + " calibrated", base(vox, mode)};
        calibrated.options.model_default_shape = true;
        calibrated.options.calibrate_frames = 5;
        runs.push_back(plain);
        runs.push_back(calibrated);
        runs.push_back({m + " own shape", base(vox, mode)});
      }
      std::vector<eval::RunResult> res;
      eval::RenderedSequence seq;
      if (int rc = do_runs("linear_walk", runs, res, seq, b.options); rc) return rc;
      for (int k = 0; k < 2; ++k) {
        const eval::RunResult* r = &res[std::size_t(3 * k)];
        const auto& c = r[1].calibration;
        const auto mean_max = [](const eval::Summary& e) { return fmt("%.1f", e.mean) + " / " + fmt("%.1f", e.max); };
        calibration_md += "| " + std::string(b.label) + " | " + (k == 0 ? "obe | 40" : "full | 35") + " | " +
                          mean_max(r[0].error_mm) + " | " + mean_max(r[1].error_mm) + " | " + mean_max(r[2].error_mm) +
                          " | " + fmt("%.3f", c.shape.height) + ": " + fmt("%.3f", c.height_scale) + " / " +
                          fmt("%.3f", c.arm_scale) + " / " + fmt("%.3f", c.leg_scale) + " / " +
                          fmt("%.3f", c.girth_scale) + " |\n";
        if (!(r[1].error_mm.mean < r[0].error_mm.mean)) goal_calibration = false;
      }
    }
  }
  const auto pass = [](bool ok) { return ok ? std::string("met") : std::string("NOT met"); };
  goals_md += "- full mode, 35 mm: mean <= 10 mm on every sequence: " + pass(goal_full) + "\n";
  goals_md += "- full mode, 35 mm: no frame above 25 mm: " + pass(goal_max) + "\n";
  goals_md += "- obe mode, 40 mm: mean <= 20 mm: " + pass(goal_obe) + "\n";
  goals_md += "- angular mean (full, 35 mm) <= 1.5 deg walks/run, <= 3 deg gymnastic: " + pass(goal_angle) + "\n";
  goals_md += "- induced loss re-initialised within 10 frames on every sequence: " + pass(goal_loss) + "\n";
  goals_md += "- performer calibration (5 frames) closer than the default model on both builds and modes: " +
              pass(goal_calibration) + "\n\n";
  const double minutes =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count() / 60.0;
  {
    std::vector<eval::DofSeries> dof_series;
    for (const auto& [title, r] : per_dof_runs) dof_series.push_back({title, r.dof});
    if (auto st = eval::plot_dof_errors(out_dir + "/angle_per_dof.png",
                                        "Angle errors per DOF, full mode, 35 mm voxels, 5 cameras", dof_series);
        !st)
      return input_error(st.error().text());
  }
  md += angle_md + "\n" + per_dof_table(per_dof_runs) + "\n![Angle errors per DOF](angle_per_dof.png)\n\n" + goals_md + robust_md + "\n" + loss_md + "\n" + heldout_md + "\n" + calibration_md + "\n" + speed_md + "\n" +
        "Fit times here are wall-clock inside the evaluation (warm-started frames); the isolated benchmark is "
        "`hullcap bench --stage fit`. Whole run: " + fmt("%.1f", minutes) + " minutes.\n";
  all.set("generated", today_utc());
  all.set("machine", machine_description());
  all.set("input", input);
  all.set("runs", runs_json);
  if (auto st = hal::write_file_atomic(out_dir + "/paper-tables.md", md); !st) return input_error(st.error().text());
  if (auto st = hal::write_file_atomic(out_dir + "/paper-tables.json", format_json(all) + "\n"); !st)
    return input_error(st.error().text());
  std::printf("%s", md.c_str());
  std::printf("\nwritten: %s/paper-tables.md, paper-tables.json and plots\n", out_dir.c_str());
  return 0;
}

int run_eval(Args& args) {
  if (args.help_requested()) {
    std::printf("%s", kUsage);
    return 0;
  }
  if (args.flag("paper-tables")) return run_paper_tables(args);
  return run_single(args);
}

}  // namespace

HULLCAP_COMMAND("eval", "accuracy of the pipeline against ground truth (paper Tables 1-5)", run_eval);

}  // namespace hullcap::tools
