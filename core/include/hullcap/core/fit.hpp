#pragma once
// Posture recovery (paper section 4): fit the 15-segment, 32-DOF body model
// to the voxel centres of the visual hull, frame after frame.
//
//   hullcap::fit::FitConfig config;              // defaults: docs/fitting.md
//   config.mode = hullcap::fit::FitMode::kFull;  // OBE stage, then mesh stage
//   hullcap::fit::PostureTracker tracker;
//   if (auto st = tracker.init(hullcap::body::default_body_shape(), config); !st) ...
//   // per frame (no allocation, bounded work):
//   hullcap::body::Pose pose;
//   hullcap::fit::FitReport report;
//   tracker.track(voxel_centres, pose, report);   // std::span<const Eigen::Vector3f>
//   if (report.lost) ...                         // re-initialises on the next frame
//
// Real time (the box): config.init_iterations_per_frame = N > 0 spreads a
// (re)initialisation over frames, at most N LM iterations per track() call;
// meanwhile report.searching and report.lost are set and the output is the
// best pose found so far (or the last tracked one). N = 0: the whole search
// on one frame (the eval's default). docs/fitting.md, "Initialisation,
// third session".
//
// With the silhouettes (recommended: a term phantom volumes cannot fake):
//   tracker.set_cameras(rig.cameras);            // once, after init() (allocates; init() forgets them)
//   fit::FitInput in;
//   in.voxels = voxel_centres;
//   in.masks = masks;                            // std::span<const ConstMaskView>, one per camera, same order
//   in.cameras = enabled_bits;                   // bit i: masks[i] is valid this frame
//   tracker.track(in, pose, report);             // no allocation
// Silhouette consistency: the viewing rays through a grid of foreground
// pixels of every mask (every silhouette_grid_px pixels; kForeground only,
// not the post-processing's filled holes, kFilledHole) must hit the
// model; a ray that misses every segment's OBE costs silhouette_weight *
// r^2, r = its distance to the nearest OBE (robust like the voxel term);
// in the full mode's mesh stage the segments' meshes instead, weight
// silhouette_mesh_weight (silhouette_mesh_rays).
//
// The distance function (section 4): every voxel centre C_i is assigned to
// the closest segment j; d_j(C_i) is the signed distance from C_i to the
// surface of segment j (negative inside); D = sum_j w_j sum_{C_i in S_j}
// r(d_j(C_i))^2 where r(d) = d outside and inside_weight * d inside.
// Stage 1 (OBE): the segment surface is its oriented bounding ellipsoid and
// d is the first-order (gradient-normalised) ellipsoid distance
// (|x/a| - 1) / |grad |x/a||, with analytic derivatives.
// Stage 2 (mesh, FitMode::kFull): d is the distance to the segment's triangle
// mesh, read from a per-segment signed distance table built at init() from
// exact point-to-triangle distances (trilinear, analytic gradient).
//
// Optimisers: Levenberg-Marquardt over the 32 parameters with analytic
// Jacobians, projected on the DOF bounds with an active set (default); and
// the paper's gradient method (projected steepest descent, stopped when the
// change of D falls below a threshold) as the reference.
//
// Tracking: warm start from the previous frame, optionally predicted forward
// at constant velocity; automatic initialisation (find the person in the
// volume, search over headings from a standing pose, hierarchical: root and
// trunk first, then the limbs); loss detection from residual and coverage,
// followed by re-initialisation.
//
// Memory: everything is sized in init() from FitConfig::max_voxels; track()
// and fit() allocate nothing (a test counts operator new).

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

#include "hullcap/core/body_model.hpp"
#include "hullcap/core/camera.hpp"
#include "hullcap/core/image.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::fit {

enum class FitMode : std::uint8_t { kObe, kFull };
enum class Optimizer : std::uint8_t { kLevenbergMarquardt, kGradient };

// Per-segment weights w_j (section 4): they make small parts count. Defaults
// and how they were found: docs/fitting.md.
std::array<double, body::kSegments> default_segment_weights();
// Per-segment factors on the ray test's ellipsoids (docs/fitting.md, "Angle
// errors, fourth session").
std::array<double, body::kSegments> default_silhouette_segment_scale();

struct FitConfig {
  FitMode mode = FitMode::kObe;
  Optimizer optimizer = Optimizer::kLevenbergMarquardt;
  int max_voxels = 65536;                 // capacity, sized at init
  std::array<double, body::kSegments> segment_weights = default_segment_weights();
  double inside_weight = 0.5;             // r(d) = inside_weight * d for d < 0
  // ... in the mesh stage (full mode); 0: inside_weight. 1.0 lowers the
  // objective's bias (fits from the truth) but moves the walks' hard
  // frames between basins: not the default (docs/fitting.md, "Local
  // minima, fifth session").
  double mesh_inside_weight = 0.0;
  // Robust data term: r = d / sqrt(1 + (d / robust_scale_m)^2), so that far
  // voxels (phantom volumes of the visual hull) stop pulling; 0: plain d.
  double robust_scale_m = 0.05;
  // ... in the mesh stage (full mode) this scale instead; 0: robust_scale_m.
  // 0.03 lowers the bias of fits from the truth most, but loses the
  // cartwheel (129 mm) and the 4-camera gymnastic run (51 mm): not the
  // default (docs/fitting.md, "Local minima, fifth session").
  double mesh_robust_scale_m = 0.0;
  // ... and with it, PoseFitter::fit's mesh stage first runs this many
  // iterations with robust_scale_m (the wide basin), then mesh_iterations.
  int mesh_wide_iterations = 0;
  // Model -> data term: every mesh vertex of the model outside the visual
  // hull costs model_weight * (its distance to the hull)^2. The true pose
  // has no cost here even when the hull has phantom volumes.
  double model_weight = 0.0;             // off by default: no accuracy gain measured (docs/fitting.md)
  // Priors (cost per rad^2): the axial rotations (lumbar, neck, shoulder and
  // hip rotation), which the volume barely shows, are pulled weakly to 0;
  // every angle weakly to the frame's start (prediction) when tracking.
  double axial_prior_weight = 0.1;
  // ... but the neck's rotation this (< 0: axial_prior_weight). The head's
  // elliptic cross-section shows its turn a little, and at 0.1 the prior
  // held a truly turned head (the linear walk's +15 deg) at a -9 deg bias.
  // 0.03 with the floor shadow region's masks: the paper sequences' angles
  // 1.70 / 1.61 / 1.28 / 1.51 -> 1.61 / 1.62 / 1.25 / 1.36 deg (scatter
  // medians; docs/fitting.md, seventh session). 0.01 with the eighth
  // session's masks and rays: 1.48 / 1.44 / 1.08 / 1.24 -> 1.43 / 1.46 /
  // 1.08 / 1.18 deg, held-out clips within their scatter, every induced
  // loss recovered within 10 frames at the default learning length.
  double neck_axial_prior_weight = 0.01;
  double temporal_prior_weight = 0.1;
  double voxel_size_m = 0.04;             // voxel spacing; estimated from the data when possible
  int max_grid_cells = 1 << 20;           // hull distance grid capacity (sized at init)
  // Iteration budget per frame (tracking) and per stage.
  int obe_iterations = 12;
  int mesh_iterations = 6;
  int full_mode_obe_iterations = 4;       // OBE iterations before the mesh stage (full mode)
  int gradient_iterations = 200;          // the paper's method (reference)
  double stop_relative_delta = 1e-4;      // stop when |dD| < this * D
  double max_step_rad = 0.2;              // LM trust region per iteration: angles
  double max_step_m = 0.08;               // and the root position
  // Tracking.
  bool predict_constant_velocity = true;
  // Starts tried per tracked frame (the lowest D wins): 1 = the prediction
  // only; 2 = also the previous pose unpredicted.
  int track_hypotheses = 1;
  // ... and the second start only on frames where D per residual rose by
  // more than this factor over the last frame (a prediction that overshot);
  // 0 = never.
  double retry_cost_ratio = 0.0;
  // ... and on frames where the fit moved the root back against the
  // prediction by more than this share of the predicted step (squared
  // norms): the motion turned (a walk reversed, sets skipped), so the
  // prediction started the fit on the wrong side; 0 = never.
  double retry_overshoot = 0.0;
  // Arm re-seeding per tracked frame: each arm is also restarted from its
  // rest configuration (hanging) and fitted alone for this many iterations;
  // the restart is kept when D is lower. Gets an arm out of a hull bulge
  // or phantom volume it slid into. 0 = off.
  int arm_reseed_iterations = 4;
  bool arm_reseed_alternate = false;     // one arm per frame, in turn
  double arm_reseed_skip_rad = 0.3;      // skip an arm whose DOFs are all this close to the restart
  // ... in full mode (its mesh stage has the time: 20 ms per frame): a
  // walking arm hangs near the restart, and on the linear walk a left arm
  // stuck within 0.3 rad of it dragged the pelvis 73 mm off (frames 27-28,
  // D 2.2 x the truth's). docs/fitting.md, "Coordinator, sixth session".
  double full_mode_arm_reseed_skip_rad = 0.1;
  // ... and fits a restarted arm this long in full mode (arm_reseed_iterations
  // 0 still turns the re-seed off in both modes).
  int full_mode_arm_reseed_iterations = 6;
  double arm_reseed_margin = 0.02;        // the restart must lower D by this fraction (docs/fitting.md)
  // ... and when the lowest arm restart lowered D (fitted alone) by more
  // than arm_reseed_refit_margin, a whole-body fit from it (the rest of the
  // body was fitted around the stuck arm: root pulled aside, legs bent to
  // match), kept when its D is lower than the frame's. docs/fitting.md,
  // "Local minima, fifth session".
  bool arm_reseed_refit = true;
  double arm_reseed_refit_margin = 0.02;
  // Leg re-seeding per tracked frame: the two legs' angles exchanged
  // (left/right swap where they cross), fitted alone for this many
  // iterations, kept when D drops by the margin. 0 = off.
  int leg_reseed_iterations = 0;
  double leg_reseed_skip_rad = 0.3;      // skip when the legs are this close to symmetric
  double leg_reseed_margin = 0.02;
  double prediction_gain = 0.7;           // fraction of last frame's velocity
  int init_headings = 8;                  // heading hypotheses at (re)initialisation
  int init_iterations = 25;               // LM iterations per init hypothesis
  // Real-time budget of a (re)initialisation: at most this many LM
  // iterations per track() call, the search resumed on the next frames
  // (report.searching) while the output holds the best pose so far;
  // 0 = the whole search on the one frame (the eval's default).
  int init_iterations_per_frame = 0;
  // Budgeted search only (init_iterations_per_frame > 0): after a loss
  // during tracking, first try starts seeded from the last good pose (its
  // heading, heading + pi, legs swapped), accepted when one passes the loss
  // test; and end the search after a pass whose result passes the loss
  // test (the second, silhouette pass is then skipped). docs/fitting.md.
  bool init_seed_last_pose = true;
  // ... a seed is accepted when it passes the loss test and its D per
  // residual is at most this factor times the last good frame's (the loss
  // test alone accepts a body turned the wrong way round).
  double init_seed_accept_ratio = 1.25;
  // Budgeted search: a kept hypothesis fitted on an older frame is refitted
  // on the current one for this many LM iterations before costs are
  // compared (the limbs move between frames: a bare re-evaluation favours
  // whatever was fitted last).
  int init_refresh_iterations = 2;
  bool init_accept_early = false;        // off: the voxel-only pass alone can pass the test 0.5 m off (docs/fitting.md)
  // Budgeted search: only the pass with the silhouette rays (half the
  // frames: the result is that much less old when it is carried to the
  // live frame). docs/fitting.md, "Initialisation, fourth session".
  bool init_budget_one_pass = true;
  // Whole-body orientations from the volume's principal axes (the body
  // upside down or on its side), screened beside the standing hypotheses;
  // those within init_axis_skip_rad of upright are left to the standing ones.
  bool init_axis_hypotheses = true;
  double init_axis_skip_rad = 0.5;
  // Fronts tried round each such "up" axis, evenly spaced from the volume's
  // flattest direction (2: that direction either way round). The flattest
  // direction is not the front when the limbs spread in the sagittal plane
  // (the cartwheel on its side: front up, the flattest direction across
  // the body). One-frame search only; the budgeted one screens 2 unless
  // init_budget_wide_starts (without the limb restarts the extra fronts
  // only make its search longer). docs/fitting.md, ninth session.
  int init_axis_fronts = 6;
  // Such a hypothesis' root where the model's centroid (its segments
  // weighted by their box volume) falls on the volume's; false: a standing
  // root height above the volume's end on the feet's side (48 cm off on
  // the cartwheel's sideways frames, whose knees are bent).
  bool init_axis_root_at_centroid = true;
  // Whole-body hypotheses also when the volume is lower than this share of
  // the performer's height (crouched, bent over, on hands and knees): upright axes too, and
  // a tucked body on every axis. 0: off (measured worse on the cartwheel:
  // docs/fitting.md).
  double init_low_volume_share = 0.0;
  // Crouched starts (hips and knees folded, trunk forward, the feet on the
  // lowest voxel) at this many headings, screened beside the standing ones
  // in their own kept list (a squat, a crouch before a jump); 0: off. The
  // headings start at -3/4 pi, so 8 holds the 4 used before. 8
  // since the twelfth session: the bend at 15 s squats at a 39 deg heading,
  // between two of the 4, and its first frame was 26-123 mm off at 4 of
  // six learning lengths (6-9 mm with 8; the clip's median 7.5 -> 6.0 mm,
  // docs/fitting.md, twelfth session).
  int init_crouch_headings = 8;
  // Arm restarts in the search: after the refinement, the best standing and
  // the best crouched hypothesis try each forearm across the trunk, each
  // arm raised forward, raised up and out to the side (a short fit of the
  // arm, then of everything), kept
  // when D drops (a raised arm the standing starts cannot reach: they
  // fold the trunk into the arm's voxels instead); false: off.
  bool init_arm_restarts = true;
  // Wider limb restarts on the two best whole-body hypotheses: each arm
  // also hanging, reaching back and bent forward, each leg straight,
  // forward, folded back, tucked, out to the side and back, beside the
  // arm starts above (an inverted or sideways body whose limbs no
  // whole-body start matches: the cartwheel). Not on the standing and
  // crouched ones: there they changed the 4-camera gymnastic run's first
  // frame into one it tracked to 49 mm instead of 9.4 (docs/fitting.md).
  bool init_limb_restarts_wide = true;
  // The budgeted search (init_iterations_per_frame > 0) screens the
  // crouched starts and runs the arm restarts only with this on: they make
  // a search ~40 % longer, so its result is that much older when carried to
  // the live frame (the test walk forth and back: 17.9 -> 85.6 mm at a
  // budget of 40). The one-frame search (the eval, and the box's fallback
  // when a catch-up fails) always has them. docs/fitting.md.
  bool init_budget_wide_starts = false;
  // The search's last phase (the tracking objective: robust, with the rays)
  // runs on the lowest refined pose of each family (standing, crouched,
  // whole-body) whose search cost is within init_robust_cost_ratio of the
  // best's, and the lowest on that objective wins. The search's own cost
  // (every voxel pulls, no rays in the first pass) preferred a crouch on
  // the bow that the tracking objective scores 50 % above the standing
  // starts' pose (docs/fitting.md, sixth session). One-frame search only (as the
  // wide starts); false: the best refined pose alone.
  bool init_robust_each_family = true;
  double init_robust_cost_ratio = 2.0;
  // Loss detection: RMS of the outside distances (metres) and coverage =
  // share of voxels within coverage_radius_m of the model surface.
  // and share of model vertices farther than coverage_radius_m outside the hull.
  double loss_rms_m = 0.08;
  double loss_min_coverage = 0.30;
  double loss_max_outside = 0.10;
  // Share of silhouette rays missing the model by > coverage_radius_m:
  // good fits 0-0.3 % on the paper sequences; 1.5 % catches a limb drifted
  // inside the hull (the cartwheel's crouch: 1.1-2.7 %), which 3 % let
  // through; 1 % also fired on the gymnastic sequence at 25 mm (1.1-1.4 %),
  // whose re-initialisation did worse (docs/fitting.md, "The loss test's
  // ray threshold").
  double loss_max_silhouette_missed = 0.015;
  int loss_retry_fits = 2;                // continuation fits tried before a re-initialisation
  // A warm fit (after the continuations above) whose D per residual rose by
  // more than this factor over the last frame's is continued from where it
  // stopped, up to jump_continue_fits more fits while it stays above, the
  // lower D kept (0: off). A limb that moved fast (the cartwheel's legs,
  // 40-60 deg per frame) is often still converging when the frame's budget
  // ends: its frame 2 went 25 -> 6 mm, the full 35 scatter's worst
  // cartwheel run 14.4 -> 9.1 mm; every other clip within 0.05 mm, the
  // warm fit's iterations per frame 21.3 -> 21.4 on the paper sequences
  // (docs/fitting.md, fifteenth session).
  double jump_continue_ratio = 1.3;
  int jump_continue_fits = 4;
  // A tracked fit whose silhouette rays make more than this share of D
  // gets the limb restarts of a loss (each limb of the tracked pose
  // restarted from the search's limb starts), and the restart is kept when
  // it lowers D by more than ray_share_restart_margin (0: off). Right fits
  // keep the rays' share at 0.04-0.07 (medians), at most 0.25, on every
  // shared clip; a limb fitted inside the hull while its image is
  // elsewhere (the cartwheel's folded leg) raises it to 0.3-0.6. Without
  // the margin a restart 3 % lower put cmu_88_09 at learning length 66
  // 7.7 -> 10.2 mm (docs/fitting.md, fifteenth session).
  double ray_share_restart = 0.2;
  double ray_share_restart_margin = 0.1;
  // On a loss, in the one-frame search (init_iterations_per_frame = 0): the
  // tracked pose with each limb restarted in turn (the search's limb starts)
  // competes with the search's result and the warm fit, the lowest D wins.
  // A loss is often one limb gone astray while the rest still fits
  // (docs/fitting.md, tenth session, "Limb restarts on the tracked pose
  // after a loss").
  bool loss_limb_restarts = true;
  // The same limb restarts on the first frame's one-frame search result
  // (init_iterations_per_frame = 0), and on the budgeted search's fall-back
  // to the one-frame search (a catch-up that failed: the cartwheel's loss
  // at 10 in full mode, 16 -> 7 frames), the lower D kept: the search starts
  // from standing poses, and a limb far from them (a forearm across the
  // belly) can stay behind while the rest fits: the bend at 15 s, median
  // over six learning lengths 11.9 -> 6.8 mm (docs/fitting.md, eleventh
  // session).
  bool init_limb_restarts = true;
  // A fit whose D per residual is above this factor times the median of the
  // last good frames' (up to 16, once there are 2) is lost too (0: off).
  // Right fits stay within 1.65 x on
  // every shared clip; a wrong pose that passes the shares above (the
  // cartwheel's tangled pose after a re-initialisation) costs 2-7 x. 2.0
  // since the tenth session: with the limb restarts a flagged frame keeps
  // its warm fit when that is the lowest, and 2.0 catches the cartwheel's
  // leg drifting 122 mm off at learning length 64 (17.8 -> 10.2 mm); every
  // other clip's figures are unchanged (docs/fitting.md, tenth session,
  // "The loss test's cost ratio: 2.5 -> 2.0").
  double loss_cost_ratio = 2.0;
  // After a re-initialisation by the one-frame search (init_iterations_per_frame
  // = 0): while the pose's D per residual stays above this factor times the
  // median of the good frames before the loss, the next frames (at most
  // reinit_suspect_frames) search again, keeping the lower D. The loss test
  // passes a body turned round 0.5 m off (the bend at 15 s, frame 25: D per
  // residual 3.5 against 1.6 before the loss); 0: off. docs/fitting.md,
  // sixth session. 1.3 since the thirteenth session: the bend at 2 s (obe
  // 40, learning length 56, loss at 10) came back with the left arm up at
  // 1.55 x and kept it 18 frames (now 1); no other induced loss measured
  // changed its frames to recover, and the scatters' medians moved by at
  // most 0.05 mm (docs/fitting.md, thirteenth session).
  double reinit_suspect_cost_ratio = 1.3;
  int reinit_suspect_frames = 10;
  double coverage_radius_m = 0.03;
  // Mesh stage distance tables.
  double mesh_table_cell_m = 0.015;
  double mesh_table_margin_m = 0.09;
  // Silhouette consistency (only with masks: FitInput / set_silhouettes).
  double silhouette_weight = 32.0;        // cost per ray per m^2 of miss distance (docs/fitting.md)
  // Model -> silhouette term: every silhouette_model_vertex_stride-th mesh
  // vertex of the model must project inside every camera's silhouette (any
  // point of a body does). A vertex whose pixel lies farther than
  // silhouette_model_tolerance_px from the nearest foreground pixel costs
  // silhouette_model_weight x (that distance beyond the tolerance, in metres
  // at the vertex's depth)^2. The rays above pull the model out to cover the
  // silhouettes; this keeps it from reaching where every camera sees
  // background (a forearm pointing forward where it lies across the belly,
  // inside the hull's phantom volume). 0: off. It needs masks that miss no
  // part of the body: the background model's doubtful pixels (kDoubtful:
  // the shadow rule's and removed specks) count as inside here, and with
  // them 64 (robust 2 cm) takes cmu_88_09 from 18.9 to 6.9 mm (medians over
  // six learning lengths). docs/fitting.md, tenth session, "The model inside
  // the silhouettes", and eleventh session, "Doubtful background".
  double silhouette_model_weight = 64.0;
  // ... in full mode only (true), or in obe mode too (false, the default
  // since the thirteenth session). In obe mode at every 16th vertex it
  // lowers every clip's median over six learning lengths, cmu_88_09's obe
  // 40 run from 20.8 to 19.1 mm. Its maps cost the box 2.4 ms per set
  // while they took the whole image (the background model's stray
  // foreground); within the voxels' bounds
  // (silhouette_model_obe_person_margin_m) about 1 ms (pipeline bench,
  // median latency 10.6 -> 11.7 ms; docs/fitting.md, thirteenth session).
  bool silhouette_model_full_mode_only = false;
  double silhouette_model_tolerance_px = 1.5;
  int silhouette_model_vertex_stride = 4;
  // ... in obe mode when the term is on there (its 2 ms budget: on the fit
  // bench's exact masks every 4th vertex cost 2.3-2.4 ms per frame, every
  // 8th 2.0-2.5).
  int silhouette_model_obe_vertex_stride = 16;
  // The excess e (metres) costs w e^2 / (1 + (e / silhouette_model_robust_m)^2)
  // (0: plain squares): a limb the masks lost (a skin-coloured forearm
  // against the beige floor, the bow's frame 21) is not pushed far.
  double silhouette_model_robust_m = 0.02;
  // In obe mode the term's maps count foreground only within the
  // projection of the voxels' bounds grown by this much (PostureTracker;
  // then the maps' plateau around it): the background model's stray
  // foreground elsewhere, which the carving does not keep, costs nothing
  // (the box's maps: the whole image, 2.5 ms per set, before). Negative:
  // the whole images, as full mode always does (there the window cost
  // held-out clips 0.1-0.4 mm, why not investigated; docs/fitting.md,
  // thirteenth session).
  double silhouette_model_obe_person_margin_m = 0.1;
  // The term also in the person search's own objective (screen, refine,
  // limb restarts) in a third pass, after the voxels-alone and the rays
  // passes (the lowest tracking objective of the three wins), not only in
  // the tracking objective: without it the search keeps cmu_88_09's forearm
  // pointing forward; in every pass it led the run's and the bend's first
  // frames astray (docs/fitting.md, eleventh session).
  bool silhouette_model_in_search = true;
  int silhouette_grid_px = 2;             // foreground pixels sampled on this grid
  // Only grid pixels near the contour (a background pixel within
  // silhouette_band_px left, right, above or below: all of a limb) are used;
  // inside, every silhouette_interior_step-th grid pixel in each direction
  // (0: none). silhouette_band_px 0: every foreground grid pixel.
  int silhouette_band_px = 6;
  int silhouette_interior_step = 0;
  // Rays also through the holes the silhouette's post-processing filled
  // (kFilledHole), as before the eighth session (false: none there).
  bool silhouette_rays_in_filled_holes = false;
  int silhouette_max_rays = 6000;         // per frame, all cameras (uniform stride above)
  double silhouette_robust_m = 0.05;      // robust scale of the ray misses (0: plain squares)
  double silhouette_axis_scale = 1.0;     // the rays test the OBEs scaled by this
  // ... and each segment's OBE again by its factor here (pelvis .. foot_r).
  std::array<double, body::kSegments> silhouette_segment_scale = default_silhouette_segment_scale();
  // The ray test tilts a segment's ellipsoid along its mesh's centre line
  // where that slopes in the segment frame (the foot): docs/fitting.md,
  // "Angle errors per DOF". false: the OBE's own axes.
  bool silhouette_tilt = true;
  // Full mode's mesh stage: a ray's miss distance from a segment is the
  // minimum over the ray of the segment's mesh distance table (the voxel
  // term's), not its ray ellipsoid's; the OBE stage and the obe mode keep the
  // ellipsoids. docs/fitting.md, "Mesh-tight silhouette rays".
  bool silhouette_mesh_rays = true;
  double silhouette_mesh_step_m = 0.01;   // smallest step of the march along a ray
  // The mesh-tight rays' weight (0: silhouette_weight). The true pose misses
  // far fewer rays of the meshes than of the ellipsoids, so the term can weigh
  // more without pulling the fit off the truth.
  double silhouette_mesh_weight = 64.0;
};

// The mesh stage's settings for sub-voxel surface points (the voxels given
// to the fit are VoxelSet::points() with CarveConfig::surface_steps > 0):
// the points lie on the hull's surface instead of anywhere within half a
// voxel of it, so the mesh stage can take a narrower robust scale and weigh
// inside and outside alike (with the centres the same pair lost the cartwheel
// and the 4-camera runs). Sets mesh_inside_weight and mesh_robust_scale_m
// where they are unset (0). docs/fitting.md, "Sub-voxel surface points".
inline constexpr double kSurfacePointMeshInsideWeight = 1.0;
inline constexpr double kSurfacePointMeshRobustScale = 0.02;
inline void use_surface_points(FitConfig& config) {
  if (config.mesh_inside_weight == 0.0) config.mesh_inside_weight = kSurfacePointMeshInsideWeight;
  if (config.mesh_robust_scale_m == 0.0) config.mesh_robust_scale_m = kSurfacePointMeshRobustScale;
}

// Constants of the silhouette term's capacity.
inline constexpr int kMaxFitCameras = 16;

// One frame's input: the voxel centres and, optionally, the silhouettes.
struct FitInput {
  std::span<const Eigen::Vector3f> voxels;
  // One mask per camera given to set_cameras(), in the same order (0 /
  // non-zero, the camera's full resolution); empty: no silhouette term.
  std::span<const ConstMaskView> masks;
  std::uint32_t cameras = 0xffffffffu;    // bit i: masks[i] is valid this frame
};

struct FitReport {
  bool initialized = false;    // this frame ran an automatic initialisation
  bool searching = false;      // a budgeted (re)initialisation is still under way
  bool lost = false;           // the fit failed the residual/coverage test
  int iterations = 0;          // total optimiser iterations this frame
  int voxels_used = 0;         // voxel centres used (capacity may clip)
  double cost = 0;             // D at the solution (weighted, m^2)
  double rms_m = 0;            // RMS of the unweighted distances of outside voxels
  double coverage = 0;         // share of voxels within coverage_radius_m
  double model_outside = 0;    // share of model vertices > coverage_radius_m outside the hull
  std::array<int, body::kSegments> voxels_per_segment{};
  int silhouette_rays = 0;     // silhouette rays used (0: no masks)
  double silhouette_missed = 0;  // share of them missing the model by > coverage_radius_m
  double silhouette_cost = 0;    // the rays' part of cost
};

struct FitWorkspace;  // sized at init; definition in core/src/fit_workspace.hpp

// State of a resumable automatic initialisation (PoseFitter::search_begin /
// search_step): fixed size, no allocation, kept by the caller between
// frames (PostureTracker does). Its fields are the fitter's business; read
// `active`, `frames` and `iterations` only.
struct InitSearchState {
  static constexpr int kKeep = 3;        // standing hypotheses refined per pass
  static constexpr int kKeepAxis = 2;    // whole-body orientation hypotheses refined per pass
  static constexpr int kKeepCrouch = 4;  // crouched hypotheses refined per pass (2 of 8: the bend at 15 s, learning length 60, 7 -> 33 mm)
  static constexpr int kKeepAll = kKeep + kKeepAxis + kKeepCrouch;
  static constexpr int kLimbCandidates = 4;  // kept hypotheses that get the limb restarts (the best standing and crouched one, the two best whole-body ones)
  static constexpr int kMaxAxisHypotheses = 72;
  bool active = false;                  // begun and not ended
  bool budgeted = true;                 // false: initialize() (one frame, no early acceptance)
  int frames = 0;                       // frames (search_step calls) the search has run on
  // Set by the caller before a search_step: this call's frame is the last
  // call's again (PostureTracker freezes the frame a search screens on), so
  // nothing the search holds is stale and nothing moves.
  bool same_frame = false;
  int stamp = 0;                        // the frame's number within the search (changes when the frame does)
  int iterations = 0;                   // LM iterations so far
  // Where the search is: phase, pass (0 voxels alone, 1 with rays), job
  // index in the phase, LM run within the job and its iterations left.
  std::uint8_t phase = 0;
  std::uint8_t pass = 0;
  bool job_started = false;
  int index = 0;
  int stage = 0;
  int remaining = 0;
  int seeds = 0;                        // starts from the last good pose
  double seed_max_cost_per_residual = 0;  // a seed's acceptance (0: the loss test alone)
  bool seed_pick_best = false;          // try every seed, the lowest accepted wins (else the first)
  int axis_hypotheses = 0;
  double root_z = 0;                    // standing root height above the floor
  double crouch_root_z = 0;             // the crouched starts' root height (feet on the floor)
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();  // of the last frame's voxels
  std::array<Eigen::Matrix3d, kMaxAxisHypotheses> axis_world_R_pelvis{};
  std::array<Eigen::Vector3d, kMaxAxisHypotheses> axis_root{};  // on the first frame
  std::array<std::uint8_t, kMaxAxisHypotheses> axis_limbs{};
  Eigen::Vector3d axis_centroid = Eigen::Vector3d::Zero();      // the first frame's centroid
  body::Pose seed = body::Pose::Zero();
  body::Pose q = body::Pose::Zero();    // the job in progress
  int q_frame = 0;                      // frame of its last LM iteration
  std::array<body::Pose, kKeepAll> keep_pose{};
  std::array<double, kKeepAll> keep_cost{};
  std::array<int, kKeepAll> keep_frame{};  // frame (of `frames`) the cost was computed on
  std::array<int, kLimbCandidates> limb_slot{};  // kept slots of the arm restarts' candidates (-1: none)
  std::uint32_t limb_improved = 0;      // bit i: candidate i was improved by a restart (then refined again)
  std::array<body::Pose, kLimbCandidates> limb_before{};  // the candidates as refined, before the restarts
  std::array<double, kLimbCandidates> limb_before_cost{};  // their search cost (1e300: none)
  body::Pose best = body::Pose::Zero();
  double best_cost = 0;
  int best_frame = 0;
  bool have_best = false;
  body::Pose chosen = body::Pose::Zero();
  double chosen_cost = 0;
  int chosen_frame = 0;
  bool have_chosen = false;
};

// Single-frame fitter: minimises D from a given start pose.
class PoseFitter {
 public:
  PoseFitter();
  ~PoseFitter();
  PoseFitter(const PoseFitter&) = delete;
  PoseFitter& operator=(const PoseFitter&) = delete;

  Status init(const body::BodyShape& shape, const FitConfig& config);
  bool initialized() const { return ws_ != nullptr; }
  const FitConfig& config() const;
  const body::BodyShape& shape() const;
  // Change the performer (calibration); rebuilds mesh, OBEs and tables.
  // Allocates (not for the per-frame path).
  Status set_shape(const body::BodyShape& shape);

  // Fit from `start` (clamped into bounds). Stages per config.mode, or only
  // the given stage with fit_stage(). No allocation.
  Status fit(std::span<const Eigen::Vector3f> voxels, const body::Pose& start, body::Pose& out,
             FitReport& report);
  enum class Stage : std::uint8_t { kObe, kMesh };
  // Runs `iterations` iterations of the configured optimiser on one stage;
  // `dof_mask[k]` false freezes DOF k (hierarchical initialisation).
  int fit_stage(Stage stage, std::span<const Eigen::Vector3f> voxels, body::Pose& pose,
                int iterations, const std::array<bool, body::kDofs>* dof_mask = nullptr);
  // D (no priors) at the pose the last fit_stage() returned, as cost() would
  // compute it, without another pass; NaN when that call ran no iteration.
  double last_stage_cost() const;

  // The distance function D of a pose (assigns voxels, no optimisation).
  double cost(Stage stage, std::span<const Eigen::Vector3f> voxels, const body::Pose& pose);
  // Residual statistics of a pose (fills rms_m, coverage, cost, voxels_per_segment).
  void evaluate(Stage stage, std::span<const Eigen::Vector3f> voxels, const body::Pose& pose,
                FitReport& report);

  // For tests: residuals r_i and their 32-column Jacobian at a pose, with the
  // voxel-to-segment assignment held fixed. Rows: min(voxels, max_voxels)
  // voxel residuals, then (model term on) one per mesh vertex, then one per
  // silhouette ray, then (silhouette_model_weight > 0 and masks set) one per
  // silhouette_model_vertex_stride-th mesh vertex.
  int residuals_and_jacobian(Stage stage, std::span<const Eigen::Vector3f> voxels,
                             const body::Pose& pose, Eigen::VectorXd& residuals,
                             Eigen::MatrixXd& jacobian);
  // Residuals with the assignment computed at `assignment_pose`.
  int residuals_at(Stage stage, std::span<const Eigen::Vector3f> voxels,
                   const body::Pose& assignment_pose, const body::Pose& pose,
                   Eigen::VectorXd& residuals);

  // Automatic initialisation: no start pose needed. Finds the person in the
  // volume and searches headings from a standing pose. No allocation.
  Status initialize(std::span<const Eigen::Vector3f> voxels, body::Pose& out, FitReport& report);
  // The same search, resumable over frames (the real-time budget):
  // search_begin() arms it (no work; `last_good`: a pose to try first, or
  // null); each search_step() advances it by at most `budget` LM iterations
  // on this frame's voxels (and rays; each cost evaluation counts as one
  // iteration against the budget, not in report.iterations). Hypotheses
  // continue on the newer frames (moved with the voxels' centroid); kept
  // ones are re-evaluated on the current frame before costs are compared.
  // `done` true: `out` is the result (report.initialized); else `out` is
  // the best pose so far when `have_out` (report.searching, report.lost).
  // initialize() = search_begin + search_step with an unlimited budget.
  // No allocation.
  void search_begin(InitSearchState& state, const body::Pose* last_good) const;
  Status search_step(InitSearchState& state, std::span<const Eigen::Vector3f> voxels, int budget,
                     body::Pose& out, bool& have_out, bool& done, FitReport& report);

  // Silhouette term. set_cameras() precomputes the viewing rays of the
  // sampled pixel grid of every camera (at start-up: allocates). Then per
  // frame set_silhouettes() selects the rays of foreground pixels (no
  // allocation); every cost, fit and report includes the term until
  // clear_silhouettes(). Returns the number of rays selected. `person`
  // (optional, world metres): the model -> silhouette term's maps take
  // foreground only within its projection (with the maps' plateau around
  // it): stray foreground elsewhere, which the volume does not keep, costs
  // nothing and pulls nothing.
  Status set_cameras(std::span<const Camera> cameras);
  int set_silhouettes(std::span<const ConstMaskView> masks, std::uint32_t enabled,
                      const Eigen::AlignedBox3f* person = nullptr);
  void clear_silhouettes();
  int camera_count() const;

 private:
  int run_stage(Stage stage, std::span<const Eigen::Vector3f> voxels, body::Pose& pose, int iterations,
                const std::array<bool, body::kDofs>* dof_mask);
  void evaluate_built(Stage stage, std::span<const Eigen::Vector3f> voxels, const body::Pose& pose,
                      FitReport& report);
  std::unique_ptr<FitWorkspace> ws_;
};

// Frame-to-frame tracking with warm start, prediction, loss detection and
// automatic (re)initialisation.
class PostureTracker {
 public:
  Status init(const body::BodyShape& shape, const FitConfig& config);
  // Another body (a performer calibration): the pose is kept as the next
  // frame's start, the loss test's reference (what a right pose costs)
  // starts again with this body, and a budgeted search under way starts
  // again. No allocation in obe mode.
  Status set_shape(const body::BodyShape& shape);
  // One frame. On the first frame and after a loss it initialises
  // automatically (report.initialized). No allocation.
  Status track(std::span<const Eigen::Vector3f> voxels, body::Pose& out, FitReport& report);
  // The same with the silhouettes (after set_cameras()); without masks it
  // is the call above. No allocation.
  Status track(const FitInput& input, body::Pose& out, FitReport& report);
  // Allocates the ray tables and the frozen frame's masks (start-up only).
  Status set_cameras(std::span<const Camera> cameras);
  // The next track() call's frame comes `frames` frame periods after the
  // previous call's (default 1: every frame; the box passes the sets it
  // skipped, so that the prediction is by elapsed time, not by call).
  void set_frame_step(double frames) { pending_step_ = frames > 0 ? frames : 1.0; }
  // Forget the history: the next frame initialises.
  void reset();
  // Force a loss (tests and the eval's induced-loss run): the next frame
  // starts from `wrong_pose` without the prediction, as if tracking had
  // drifted there; loss detection must notice and re-initialise.
  void inject_pose(const body::Pose& wrong_pose);
  PoseFitter& fitter() { return fitter_; }
  bool tracking() const { return have_previous_; }
  // A budgeted (re)initialisation is under way (FitConfig::init_iterations_per_frame).
  bool searching() const { return search_.active; }

 private:
  void reseed_arms(std::span<const Eigen::Vector3f> voxels, body::Pose& out, FitReport& report);
  void reseed_legs(std::span<const Eigen::Vector3f> voxels, body::Pose& out, FitReport& report);
  // Each limb of `from` restarted in turn; the lowest result replaces
  // out / report when its D is lower. `iterations` gets the restarts' own.
  Status restart_limbs(std::span<const Eigen::Vector3f> voxels, const body::Pose& from, body::Pose& out,
                       FitReport& report, int& iterations, double margin = 0.0);
  // The one-frame person search, then (FitConfig::init_limb_restarts) its
  // result's limbs restarted: the first frame without a budget, and a
  // budgeted search's fall-back.
  Status search_one_frame(std::span<const Eigen::Vector3f> voxels, body::Pose& out, FitReport& report);
  Status track_frame(std::span<const Eigen::Vector3f> voxels, body::Pose& out, FitReport& report);
  PoseFitter fitter_;
  body::Pose previous_ = body::Pose::Zero();
  body::Pose before_previous_ = body::Pose::Zero();
  bool have_previous_ = false;
  bool have_velocity_ = false;
  int reseed_turn_ = 0;
  double previous_cost_per_residual_ = 0;
  // A re-initialised pose that costs too much (FitConfig::reinit_suspect_cost_ratio):
  // frames left to search again, against the reference of before the loss.
  int suspect_frames_left_ = 0;
  double suspect_reference_ = 0;
  // Budgeted (re)initialisation (init_iterations_per_frame > 0).
  Status search_frame(std::span<const Eigen::Vector3f> voxels, int budget, body::Pose& out, FitReport& report);
  InitSearchState search_;
  body::Pose last_good_ = body::Pose::Zero();
  bool have_last_good_ = false;
  // D per residual of the last kGoodHistory frames that passed the loss
  // test: their median is what a right pose costs here (the frames right
  // before a loss already drift, so the last frame's is no reference).
  static constexpr int kGoodHistory = 16;
  std::array<double, kGoodHistory> good_cost_per_residual_{};
  int good_count_ = 0;
  int good_next_ = 0;
  double reference_cost_per_residual() const;
  // A budgeted search screens and refines on ONE frame, frozen when its
  // screen begins (voxels and masks copied; sized at init / set_cameras):
  // hypotheses fitted on different frames of a moving person are not
  // comparable. Its result is then carried to the live frame by seeded
  // starts (catch-up), accepted at a D per residual near the result's own.
  void freeze_frame(std::span<const Eigen::Vector3f> voxels);
  // The fitter back on this frame's own silhouettes (or none) after the frozen ones.
  void use_live_silhouettes();
  std::vector<Eigen::Vector3f> frozen_voxels_;
  int frozen_count_ = 0;
  std::vector<Image<std::uint8_t>> frozen_masks_;
  std::vector<ConstMaskView> frozen_views_;
  std::uint32_t frozen_cameras_ = 0;
  bool frozen_ = false;
  std::uint8_t frozen_phase_ = 0;  // the search's phase when the frame was frozen
  bool catching_up_ = false;       // the seeds after a frozen search are running
  bool frozen_has_masks_ = false;
  std::span<const ConstMaskView> live_masks_;  // this call's input (valid during track())
  std::uint32_t live_cameras_ = 0;
  // The voxels' bounds (grown by silhouette_model_obe_person_margin_m),
  // for the silhouette maps' window (PoseFitter::set_silhouettes); empty:
  // the whole images.
  Eigen::AlignedBox3f live_box_, frozen_box_;
  // Prediction by elapsed frames (set_frame_step).
  double pending_step_ = 1.0;
  double previous_step_ = 1.0;
};

// The model's silhouette against foreground masks: with the mesh of
// set_shape() at `pose`, projected into every enabled camera, the pixels
// inside each camera's window (the box plus 0.35 m, projected) where the
// mask and the mesh disagree (either has the person, the other not;
// doubtful pixels skipped), and the mask's foreground pixels there. The
// calibration's objective (calibrate_shape with silhouettes); sized at
// construction and per window: not for the frame loop.
class SilhouetteAgreement {
 public:
  SilhouetteAgreement(std::span<const Camera> cameras, std::uint32_t enabled);
  ~SilhouetteAgreement();
  void set_shape(const body::BodyShape& shape);
  // Adds the frame's counts to `mismatched` and `foreground`.
  void add_frame(const body::Pose& pose, std::span<const ConstMaskView> masks, const Eigen::AlignedBox3f& box,
                 long& mismatched, long& foreground);

 private:
  bool window(const Camera& cam, const Eigen::AlignedBox3f& box, const ConstMaskView& mask, int& x0, int& y0,
              int& x1, int& y1) const;
  void fill_triangle(const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Eigen::Vector2d& c, int x0, int y0,
                     int w, int h);
  std::span<const Camera> cameras_;
  std::uint32_t enabled_;
  body::BodyShape shape_;
  std::unique_ptr<body::BodyMesh> mesh_;  // ~100 KB: not on the stack
  std::vector<Eigen::Vector3d> world_;
  std::vector<Eigen::Vector2d> pixel_;
  std::vector<char> in_front_;
  std::vector<std::uint8_t> cover_;
};

// A performer's build as a technician would state it: the standing height
// and scales of the default body's arm lengths, leg lengths and girth (a leg
// scale at the same stature shortens the trunk). performer_shape() is the
// body the tracker fits; its height is the stature.
constexpr double kMinStatureM = 1.0, kMaxStatureM = 2.4;
constexpr double kMinLimbScale = 0.8, kMaxLimbScale = 1.25;
constexpr double kMinGirthScale = 0.7, kMaxGirthScale = 1.4;
struct PerformerBuild {
  double stature_m = 1.80;
  double arm_scale = 1.0;
  double leg_scale = 1.0;
  double girth_scale = 1.0;
};
body::BodyShape performer_shape(const PerformerBuild& build);
// The bounds the calibration searches and a box accepts (a build outside
// them is refused with the field and the reason).
Status check_performer_build(const PerformerBuild& build);

// Performer calibration (paper section 5.2): estimate shape parameters
// (overall height, arm and leg length, girth scale) from a few frames of an
// initialisation sequence by alternating pose fits and shape search.
struct ShapeEstimate {
  body::BodyShape shape;
  PerformerBuild build;      // the same estimate: performer_shape(build) == shape
  double height_scale = 1;   // relative to the default 1.80 m shape
  double arm_scale = 1;      // arm segment lengths, relative to height-scaled
  double leg_scale = 1;      // leg segment lengths, relative to height-scaled
  double girth_scale = 1;    // widths and depths
  // The search's objective at the estimate: with silhouettes the share of
  // pixels (of the foreground's count) where model and foreground disagree;
  // without, the mean per-voxel D.
  double cost = 0;
};
struct CalibrationFrames {
  // Each frame's voxel centres.
  std::span<const std::span<const Eigen::Vector3f>> frames;
  // Optional: the cameras and, per frame, one mask per camera (bit i of
  // `cameras_enabled`: masks[f][i] valid). With them D has the silhouette
  // terms too: the rays of the foreground must hit the model and the
  // model must stay inside the foreground, and the shape is judged by how
  // well the model's projected mesh covers the foreground and nothing
  // else. On carved hulls (boundary voxels, phantom volume) the voxels
  // alone favour a model too large (docs/fitting.md, fifteenth and
  // sixteenth sessions): give the silhouettes.
  std::span<const Camera> cameras;
  std::span<const std::span<const ConstMaskView>> masks;
  std::uint32_t cameras_enabled = 0xffffffffu;
};
Result<ShapeEstimate> calibrate_shape(const CalibrationFrames& frames, const FitConfig& config,
                                      double nominal_height_m = 1.80);

// Shape from scale factors (used by calibration; exposed for tests and eval).
body::BodyShape scaled_shape(double height_m, double arm_scale, double leg_scale,
                             double girth_scale);

}  // namespace hullcap::fit
