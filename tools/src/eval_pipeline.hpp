#pragma once
// The evaluation behind `hullcap eval`: render a ground-truth motion in the
// virtual studio, run the box's pipeline on it (background model learned
// from empty studio frames -> silhouettes -> carving -> fitting) and compare
// the recovered poses with the truth (paper section 5.1).
//
//   auto seq = eval::render_sequence(rig, motion, render_options, &bar);   // images -> masks, once
//   eval::RunOptions run; run.voxel_m = 0.035; run.mode = fit::FitMode::kFull;
//   auto result = eval::run_fit(rig, *seq, run);                          // carve + fit + compare
//
// The masks of a sequence are kept, so several voxel sizes and modes reuse
// one rendering (silhouettes do not depend on them).

#include <array>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "cli.hpp"
#include "hullcap/core/body_model.hpp"
#include "hullcap/core/fit.hpp"
#include "hullcap/core/image.hpp"
#include "hullcap/core/json.hpp"
#include "hullcap/core/result.hpp"
#include "hullcap/core/rig.hpp"
#include "hullcap/core/silhouette.hpp"
#include "hullcap/sim/motion_source.hpp"

namespace hullcap::tools::eval {

struct RenderOptions {
  bool from_images = true;  // false: the studio's ground-truth masks
  int learn_frames = 60;    // empty frames for the background model
  std::uint64_t seed = 1;
  // The box's shadow region: the floor within this margin of the rig's
  // active area (BackgroundModel::set_shadow_region); < 0: anywhere.
  double shadow_floor_margin_m = kShadowFloorMarginM;
  // The background model's settings (the box's defaults; learning_frames
  // comes from learn_frames).
  BackgroundConfig background{};
};

struct RenderedSequence {
  std::string name;
  body::BodyShape shape;
  std::vector<body::Pose> truth;
  std::vector<std::vector<Image<std::uint8_t>>> masks;  // [frame][camera]
  double ms_render_per_frame = 0;      // studio (not part of the box)
  double ms_silhouette_per_frame = 0;  // background model, all cameras
  double mask_agreement = 1;           // share of pixels where the silhouette equals the truth
  double retarget_mean_mm = 0;
};

Result<RenderedSequence> render_sequence(const Rig& rig, const sim::GroundTruthMotion& motion,
                                         const RenderOptions& options, ProgressBar* progress);

struct RunOptions {
  double voxel_m = 0.035;
  fit::FitMode mode = fit::FitMode::kFull;
  std::uint32_t cameras = 0xffffffffu;  // bit i: camera i used
  // A camera missing for some frames (robustness run); -1: none.
  int drop_camera = -1;
  int drop_start = 0;   // -1: centred in the sequence
  int drop_frames = 0;
  // Silhouette noise: share of pixels flipped per mask (then the box's
  // speck/hole post-processing runs, as it would on real silhouettes).
  double mask_noise = 0;
  std::uint64_t noise_seed = 7;
  // Induced tracking loss: at this frame the tracker is moved to a wrong pose.
  int induce_loss_frame = -1;
  fit::FitConfig fit_config{};  // mode is overridden by `mode`
  // Give the tracker the silhouettes too (the silhouette-consistency term);
  // false: voxels only, as before.
  bool silhouettes = true;
  // Diagnosis: before every frame the tracker is put at the true pose
  // (inject_pose), so each frame is ONE warm fit (the frame's budget) from
  // the truth: what is left is the objective's own pull away from the truth,
  // not accumulated drift or a wrong basin.
  bool start_at_truth = false;
  // Sub-voxel surface points for the fit (CarveConfig::surface_steps; 0:
  // the voxel centres; -1: the default of the mode, kFullModeSurfaceSteps (carve.hpp) in
  // full mode, off in obe mode). With surface points the fit's mesh stage
  // takes fit::use_surface_points(). HULLCAP_FIT_TWEAK's surface_steps
  // overrides both modes.
  int surface_steps = -1;
  // The body model the tracker fits. The truth is posed on the performer
  // (RenderedSequence::shape); by default the tracker fits that same shape.
  // model_default_shape: the default 1.80 m body instead (a box that was
  // not told the performer's build). calibrate_frames > 0: the shape
  // estimated from the first calibrate_frames frames' voxels
  // (fit::calibrate_shape, paper 5.2), then the whole sequence tracked with
  // it. The posture error is then between the performer's mesh at the true
  // pose and the model's mesh at the recovered pose.
  bool model_default_shape = false;
  int calibrate_frames = 0;
};

// Per-DOF errors over the frames of a run, fit minus truth: angles wrapped
// into (-180, 180] degrees, the root position in millimetres.
struct DofError {
  double mean_abs = 0;    // mean |error|
  double bias = 0;        // mean signed error: a constant offset
  double std = 0;         // spread of the signed error around the bias
  double max_abs = 0;
  double truth_mean = 0;  // the true value's mean over the frames
  double truth_std = 0;   // how much the DOF moves in the window
};
using DofErrors = std::array<DofError, body::kDofs>;

// fit - truth per DOF (radians / metres), angles wrapped into (-pi, pi].
body::Pose pose_difference(const body::Pose& fit, const body::Pose& truth);
// The per-frame angular error of Table 5 as the eval computes it: the mean
// |wrapped difference| over the 29 angular DOFs (root translation out; the
// pelvis' three world angles, heading included, in), degrees.
double mean_angle_error_deg(const body::Pose& fit, const body::Pose& truth);
// The same without the pelvis' world orientation (26 joint angles).
double mean_joint_angle_error_deg(const body::Pose& fit, const body::Pose& truth);
// FrameResult::ball_joint_deg of one frame.
double mean_ball_joint_error_deg(const body::Pose& fit, const body::Pose& truth);
// Per-DOF statistics over paired frames (sizes must match).
DofErrors dof_errors(std::span<const body::Pose> fits, std::span<const body::Pose> truths);
// DOF k's value in the unit the per-DOF tables use (degrees; mm for the root position).
double dof_display_value(int k, double value);

struct FrameResult {
  double error_mm = 0;   // mean distance of corresponding mesh vertices
  double angle_deg = 0;  // mean absolute angular error over the 29 angles
  double joint_angle_deg = 0;  // ... over the 26 joint angles (no pelvis world orientation)
  // Mean rotation angle between the fitted and the true joint rotation of
  // the four ball joints (shoulders, hips): no Euler angles, so an arm
  // overhead, where many angle triples give one rotation, is judged by
  // where the limb points and how it is turned.
  double ball_joint_deg = 0;
  double ms_carve = 0;
  double ms_fit = 0;
  int voxels = 0;
  int iterations = 0;
  bool lost = false;
  bool initialized = false;
  double rms_mm = 0;    // fit residual (outside voxels)
  double coverage = 0;  // share of voxels near the model
  double truth_rms_mm = 0;    // the same for the true pose (what the hull allows)
  double truth_coverage = 0;
  double truth_cost = 0, fit_cost = 0;
  double silhouette_missed = 0, truth_silhouette_missed = 0;  // share of silhouette rays missing the model
  int silhouette_rays = 0;
  double ray_cost = 0, truth_ray_cost = 0;  // the silhouette rays' part of fit_cost / truth_cost
  // Mean vertex error of each segment (pelvis .. foot_r), mm: which part is off.
  std::array<double, body::kSegments> segment_error_mm{};
};

struct Summary {
  int frames = 0;
  double mean = 0, max = 0, min = 0, std = 0;
};
Summary summarize(const std::vector<double>& values);

struct RunResult {
  std::vector<FrameResult> frames;
  std::vector<body::Pose> poses;  // the recovered pose of every frame
  Summary error_mm;
  Summary angle_deg;
  Summary joint_angle_deg;        // the 26 joint angles (no pelvis world orientation)
  Summary ball_joint_deg;         // FrameResult::ball_joint_deg
  DofErrors dof{};
  double ms_silhouette = 0;  // per frame, from the rendering
  double ms_carve_median = 0;
  double ms_fit_median = 0;
  double ms_fit_mean = 0;
  double ms_fit_cpu_median = 0;  // thread CPU time, warm-started frames
  int reinitializations = 0;
  int losses = 0;
  // Induced loss: frames after the induced loss until the error is back
  // under 30 mm (-1: never; 0: recovered on that very frame).
  int recovery_frames = -1;
  // The model the tracker fitted (RunOptions::model_default_shape /
  // calibrate_frames), and the calibration's estimate when one ran.
  double model_height_m = 0;
  bool calibrated = false;
  fit::ShapeEstimate calibration{};
  double calibration_ms = 0;
};

Result<RunResult> run_fit(const Rig& rig, const RenderedSequence& seq, const RunOptions& options,
                          ProgressBar* progress = nullptr);

// The summary as JSON (keys frames, mean_mm, max_mm, min_mm, std_mm,
// angle_mean_deg, ms_per_frame, ...) and the per-frame CSV.
JsonValue result_json(const RenderedSequence& seq, const RunOptions& options, const RunResult& result);
std::string result_csv(const RunResult& result);
// Long-format per-DOF CSV: frame,dof,truth,fit,error (degrees; mm for root_x/y/z).
std::string dof_csv(const RenderedSequence& seq, const RunResult& result);
// The per-DOF errors as JSON: {"pelvis_rotation": {"mean_abs": .., "bias": .., "std": .., "max_abs": ..,
// "truth_mean": .., "truth_std": ..}, ...}; angles (29 DOFs) or the root position (3).
JsonValue dof_errors_json(const DofErrors& errors, bool angles);

// Per-frame error diagram (like the paper's Diagrams 1-4): one line per run.
struct PlotSeries {
  std::string label;
  std::vector<double> values;
};
Status plot_errors(const std::string& path, const std::string& title, const std::vector<PlotSeries>& series,
                   const std::string& y_label = "posture error (mm)");

// Per-DOF angle errors of several runs as grouped bars (one group per
// angular DOF, one bar per run: mean |error|; a black tick at |bias|).
struct DofSeries {
  std::string label;
  DofErrors errors{};
};
Status plot_dof_errors(const std::string& path, const std::string& title, const std::vector<DofSeries>& series);

}  // namespace hullcap::tools::eval
