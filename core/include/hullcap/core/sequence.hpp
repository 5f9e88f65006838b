#pragma once
// The benchmark sequence file (../shared/benchmark/paper_sequences.json):
// the paper's sequences as windows of the shared CMU clips. Parses text;
// board/sim/motion_source.hpp opens the files.
//
//   auto set = parse_sequence_set(text, "paper_sequences.json");
//   const SequenceDef* walk = set->find("linear_walk");

#include <string>
#include <string_view>
#include <vector>

#include "hullcap/core/result.hpp"

namespace hullcap {

struct SequenceDef {
  std::string name;    // "linear_walk"
  std::string clip;    // file name under data/mocap/ ("cmu_02_01_walk.bvh")
  double start_s = 0;  // window start, seconds into the clip after its T-pose frame
  int frames = 0;      // window length at `fps`
  double fps = 25;     // the file's rate (top-level "fps", per-sequence override allowed)
  std::string paper;   // what the paper calls it
};

struct SequenceSet {
  double fps = 25;
  std::vector<SequenceDef> sequences;
  const SequenceDef* find(std::string_view name) const;
  std::string names() const;  // "linear_walk, circular_walk, ..."
};

// Strict: "sequences" must be an array of objects with a unique non-empty
// "name", a "clip", "start_s" >= 0 and "frames" >= 1; errors name the line.
Result<SequenceSet> parse_sequence_set(std::string_view text, std::string_view source);

}  // namespace hullcap
