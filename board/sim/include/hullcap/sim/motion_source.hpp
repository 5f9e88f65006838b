#pragma once
// Ground-truth motion for the virtual studio: a benchmark sequence by name
// (../shared/benchmark/paper_sequences.json) or any CMU-style BVH file,
// read, retargeted onto the 32-DOF body model, resampled to 25 fps and
// placed in the active area. This is where files are opened (board/sim may
// do I/O); the parsing and the retargeting are in core (bvh.hpp,
// retarget.hpp, sequence.hpp).
//
//   auto motion = sim::load_benchmark_sequence("linear_walk", "/work/shared");
//   if (!motion) { fprintf(stderr, "%s\n", motion.error().text().c_str()); return 2; }
//   for (const body::Pose& pose : motion->poses) studio.render(cam, pose, ...);
//
//   auto clip = sim::load_bvh_motion("walk.bvh", 1.0, 50);   // 2 s at 25 fps from t = 1 s
//
// Placement: for a benchmark sequence the root's ground-plane path over the
// window is centred on the active area's centre (the origin of the paper
// rig); for a plain BVH the same (centred). The heading is the clip's own.
// The performer is `shape` (the default 1.80 m body unless asked otherwise);
// the source skeleton is scaled to its height.

#include <optional>
#include <string>
#include <vector>

#include "hullcap/core/body_model.hpp"
#include "hullcap/core/result.hpp"

namespace hullcap::sim {

struct GroundTruthMotion {
  std::string name;                  // sequence name, or the BVH file's stem
  double fps = 25.0;                 // rate of `poses`
  body::BodyShape shape;             // the performer the poses are for
  std::vector<body::Pose> poses;     // one per frame, clamped to the DOF bounds
  std::string clip;                  // source file name (e.g. cmu_02_01_walk.bvh)
  double start_s = 0;                // window start in the clip (after its T-pose frame)
  std::string paper;                 // the sequence file's description ("" for a plain BVH)
  // Retargeting loss over the window (joint centres of the source scaled to
  // the performer vs. the model's FK, root-relative): mean and max in mm.
  double retarget_mean_mm = 0;
  double retarget_max_mm = 0;
};

struct MotionOptions {
  double height_m = 1.80;            // performer height (default: the paper's dummy)
  // Leg segments (thighs, shins) this much longer than the height's default
  // body (fit::scaled_shape: the performer stands taller by the gain).
  double leg_scale = 1.0;
  double fps = 25.0;                 // output rate
  double centre_x = 0, centre_y = 0;  // where the ground path is centred (world, metres)
};

// `shared_dir` holds benchmark/paper_sequences.json and data/mocap/.
// Errors: unknown sequence (the message lists the names), a missing or
// malformed file (source:line: reason), a window beyond the clip.
Result<GroundTruthMotion> load_benchmark_sequence(const std::string& name, const std::string& shared_dir,
                                                  const MotionOptions& options = {});

// Any BVH in the CMU conventions (MotionBuilder-friendly or Daz-friendly).
// `start_s`: seconds into the clip (after the T-pose frame when the file has
// one); `frames`: count at options.fps (the rest of the clip when omitted).
Result<GroundTruthMotion> load_bvh_motion(const std::string& path, std::optional<double> start_s = std::nullopt,
                                          std::optional<int> frames = std::nullopt,
                                          const MotionOptions& options = {});

// The benchmark sequence names, in the file's order (for --help and errors).
Result<std::vector<std::string>> benchmark_sequence_names(const std::string& shared_dir);

}  // namespace hullcap::sim
