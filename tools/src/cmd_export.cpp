// `hullcap export`: a motion (for now the studio's ground truth: a benchmark
// sequence or a retargeted BVH) as BVH of the 32-DOF model and as CSV of
// named joint angles. The writers live in core (motion_export.hpp) so that
// decode and eval can export recovered motion the same way.
#include <cstdio>
#include <optional>
#include <string>

#include "command.hpp"
#include "hullcap/core/motion_export.hpp"
#include "hullcap/hal/file_io.hpp"
#include "hullcap/sim/motion_source.hpp"

namespace {

using hullcap::tools::Args;

constexpr const char* kHelp =
    "usage: hullcap export (--sequence NAME | --motion FILE.bvh [--start SECONDS] [--frames N])\n"
    "                      [--bvh OUT.bvh] [--csv OUT.csv] [--height METRES] [--shared DIR]\n"
    "Writes the ground-truth motion of the 32-DOF body model (retargeted from CMU motion, 25 fps):\n"
    "  --bvh OUT     BVH of the model (Y up, centimetres, one channel per DOF; opens in Blender/assimp)\n"
    "  --csv OUT     CSV: frame, time_s, then every DOF by name, positions in mm, angles in degrees\n"
    "  --sequence    a benchmark sequence of ../shared/benchmark/paper_sequences.json\n"
    "  --motion      any CMU-style BVH (MotionBuilder- or Daz-friendly), centred in the active area\n"
    "  --start/--frames  window of --motion: seconds into the clip, frame count at 25 fps (default: all)\n"
    "  --height      performer height in metres (default 1.80, the paper's dummy)\n"
    "At least one of --bvh, --csv. Errors: one line naming the file and the reason, exit status 2;\n"
    "files are written atomically (never half-written).\n"
    "See docs/body-model.md for the DOF table and the BVH channel layout.\n";

int run_export(Args& args) {
  if (args.help_requested()) {
    std::printf("%s", kHelp);
    return 0;
  }
  const auto sequence = args.value("sequence");
  const auto motion = args.value("motion");
  const auto start = args.number("start", 0.0, 1e6);
  const auto frames = args.integer("frames", 1, 1000000);
  const auto height = args.number("height", 1.0, 2.5);
  const auto bvh_out = args.value("bvh");
  const auto csv_out = args.value("csv");
  const std::string shared = args.value_or("shared", hullcap::tools::shared_dir());
  if (!args.finish()) return hullcap::tools::usage_error(args, args.error());
  if (!args.positional().empty()) return hullcap::tools::usage_error(args, "unexpected argument '" + args.positional()[0] + "'");
  if (sequence.has_value() == motion.has_value())
    return hullcap::tools::usage_error(args, "give exactly one of --sequence NAME or --motion FILE.bvh");
  if (sequence && (start || frames))
    return hullcap::tools::usage_error(args, "--start/--frames apply to --motion (a sequence has its own window)");
  if (!bvh_out && !csv_out) return hullcap::tools::usage_error(args, "nothing to write: give --bvh OUT and/or --csv OUT");

  hullcap::sim::MotionOptions options;
  if (height) options.height_m = *height;
  auto gt = sequence ? hullcap::sim::load_benchmark_sequence(*sequence, shared, options)
                     : hullcap::sim::load_bvh_motion(*motion, start, frames ? std::optional<int>(static_cast<int>(*frames))
                                                                           : std::nullopt,
                                                     options);
  if (!gt) return hullcap::tools::input_error(gt.error().text());

  // Both texts first, then the writes (each atomic).
  std::string bvh_text, csv_text;
  if (bvh_out) bvh_text = hullcap::motion_export::format_model_bvh(gt->shape, gt->poses, gt->fps);
  if (csv_out) csv_text = hullcap::motion_export::format_joint_csv(gt->poses, gt->fps);
  if (bvh_out) {
    if (auto s = hullcap::hal::write_file_atomic(*bvh_out, bvh_text); !s) return hullcap::tools::input_error(s.error().text());
    std::printf("wrote %s (BVH, %zu frames at %g fps, %d joints)\n", bvh_out->c_str(), gt->poses.size(), gt->fps,
                hullcap::body::kSegments);
  }
  if (csv_out) {
    if (auto s = hullcap::hal::write_file_atomic(*csv_out, csv_text); !s) return hullcap::tools::input_error(s.error().text());
    std::printf("wrote %s (CSV, %zu rows, %d DOF: mm and degrees)\n", csv_out->c_str(), gt->poses.size(),
                hullcap::body::kDofs);
  }
  std::printf("motion: %s (%s from %.2f s), performer %.2f m; retarget loss vs the CMU joints %.1f mm mean, %.1f mm max\n",
              gt->name.c_str(), gt->clip.c_str(), gt->start_s, gt->shape.height, gt->retarget_mean_mm,
              gt->retarget_max_mm);
  return 0;
}

}  // namespace

HULLCAP_COMMAND("export", "write a motion as BVH of the body model and CSV of joint angles", run_export);
