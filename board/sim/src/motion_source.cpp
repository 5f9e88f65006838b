// Ground-truth motion for the studio: files opened here, parsing and
// retargeting in core (see motion_source.hpp).

#include "hullcap/sim/motion_source.hpp"

#include <cstdio>

#include "hullcap/core/bvh.hpp"
#include "hullcap/core/fit.hpp"
#include "hullcap/core/retarget.hpp"
#include "hullcap/core/sequence.hpp"
#include "hullcap/hal/file_io.hpp"

namespace hullcap::sim {
namespace {

std::string stem(const std::string& path) {
  std::string name = path.substr(path.find_last_of('/') + 1);
  const auto dot = name.rfind('.');
  return dot == std::string::npos ? name : name.substr(0, dot);
}

std::string file_name(const std::string& path) { return path.substr(path.find_last_of('/') + 1); }

Result<SequenceSet> read_sequence_set(const std::string& shared_dir) {
  const std::string path = shared_dir + "/benchmark/paper_sequences.json";
  auto text = hal::read_file(path);
  if (!text) return text.error();
  return parse_sequence_set(*text, path);
}

Result<GroundTruthMotion> motion_from_clip(const std::string& path, double start_s, int frames,
                                           const MotionOptions& options) {
  auto text = hal::read_file(path);
  if (!text) return text.error();
  auto clip = bvh::parse_bvh(*text, path);
  if (!clip) return clip.error();
  GroundTruthMotion m;
  m.shape = options.leg_scale == 1.0 ? body::default_body_shape(options.height_m)
                                     : fit::scaled_shape(options.height_m, 1.0, options.leg_scale, 1.0);
  retarget::Options ro;
  ro.start_s = start_s;
  ro.frames = frames;
  ro.fps = options.fps;
  ro.centre = true;
  ro.centre_x = options.centre_x;
  ro.centre_y = options.centre_y;
  auto rt = retarget::retarget(*clip, m.shape, ro, path);
  if (!rt) return rt.error();
  m.name = stem(path);
  m.fps = rt->fps;
  m.poses = std::move(rt->poses);
  m.clip = file_name(path);
  m.start_s = start_s;
  m.retarget_mean_mm = rt->overall_mean_mm;
  m.retarget_max_mm = rt->overall_max_mm;
  return m;
}

}  // namespace

Result<std::vector<std::string>> benchmark_sequence_names(const std::string& shared_dir) {
  auto set = read_sequence_set(shared_dir);
  if (!set) return set.error();
  std::vector<std::string> names;
  for (const auto& s : set->sequences) names.push_back(s.name);
  return names;
}

Result<GroundTruthMotion> load_benchmark_sequence(const std::string& name, const std::string& shared_dir,
                                                  const MotionOptions& options) {
  auto set = read_sequence_set(shared_dir);
  if (!set) return set.error();
  const SequenceDef* def = set->find(name);
  if (!def)
    return make_error(shared_dir + "/benchmark/paper_sequences.json", "",
                      "no sequence named '" + name + "' (known: " + set->names() + ")");
  MotionOptions o = options;
  o.fps = def->fps;
  auto m = motion_from_clip(shared_dir + "/data/mocap/" + def->clip, def->start_s, def->frames, o);
  if (!m) return m.error();
  m->name = def->name;
  m->paper = def->paper;
  return m;
}

Result<GroundTruthMotion> load_bvh_motion(const std::string& path, std::optional<double> start_s,
                                          std::optional<int> frames, const MotionOptions& options) {
  if (start_s && !(*start_s >= 0)) return make_error(path, "", "start must be >= 0 s");
  if (frames && *frames < 1) return make_error(path, "", "frame count must be >= 1");
  return motion_from_clip(path, start_s.value_or(0.0), frames.value_or(-1), options);
}

}  // namespace hullcap::sim
