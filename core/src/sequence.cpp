// The benchmark sequence file (see sequence.hpp).

#include "hullcap/core/sequence.hpp"

#include <cmath>

#include "hullcap/core/json.hpp"

namespace hullcap {

const SequenceDef* SequenceSet::find(std::string_view name) const {
  for (const SequenceDef& s : sequences)
    if (s.name == name) return &s;
  return nullptr;
}

std::string SequenceSet::names() const {
  std::string out;
  for (const SequenceDef& s : sequences) {
    if (!out.empty()) out += ", ";
    out += s.name;
  }
  return out;
}

Result<SequenceSet> parse_sequence_set(std::string_view text, std::string_view source) {
  auto doc = parse_json(text, source);
  if (!doc) return doc.error();
  const JsonValue& root = *doc;
  if (!root.is_object()) return json_error(root, source, "expected an object with \"sequences\"");
  SequenceSet set;
  if (const JsonValue* fps = root.find("fps")) {
    if (!fps->is_number() || !(fps->number() > 0 && fps->number() <= 1000))
      return json_error(*fps, source, "\"fps\" must be a number in (0, 1000]");
    set.fps = fps->number();
  }
  auto seqs = json_member(root, "sequences", JsonValue::Type::kArray, source);
  if (!seqs) return seqs.error();
  for (const JsonValue& item : (*seqs)->array()) {
    if (!item.is_object()) return json_error(item, source, "each sequence must be an object");
    SequenceDef def;
    def.fps = set.fps;
    auto name = json_member(item, "name", JsonValue::Type::kString, source);
    if (!name) return name.error();
    def.name = (*name)->string();
    if (def.name.empty()) return json_error(**name, source, "\"name\" must not be empty");
    if (set.find(def.name)) return json_error(**name, source, "sequence \"" + def.name + "\" defined twice");
    auto clip = json_member(item, "clip", JsonValue::Type::kString, source);
    if (!clip) return clip.error();
    def.clip = (*clip)->string();
    if (def.clip.empty() || def.clip.find('/') != std::string::npos || def.clip.find("..") != std::string::npos)
      return json_error(**clip, source, "\"clip\" must be a file name under data/mocap/");
    auto start = json_number(item, "start_s", source, 0.0, 1e6);
    if (!start) return start.error();
    def.start_s = *start;
    auto frames = json_number(item, "frames", source, 1.0, 1e6);
    if (!frames) return frames.error();
    if (*frames != std::floor(*frames))
      return json_error(*item.find("frames"), source, "\"frames\" must be a whole number");
    def.frames = static_cast<int>(*frames);
    if (const JsonValue* fps = item.find("fps")) {
      if (!fps->is_number() || !(fps->number() > 0 && fps->number() <= 1000))
        return json_error(*fps, source, "\"fps\" must be a number in (0, 1000]");
      def.fps = fps->number();
    }
    if (const JsonValue* paper = item.find("paper"); paper && paper->is_string()) def.paper = paper->string();
    set.sequences.push_back(std::move(def));
  }
  if (set.sequences.empty()) return json_error(**seqs, source, "\"sequences\" is empty");
  return set;
}

}  // namespace hullcap
