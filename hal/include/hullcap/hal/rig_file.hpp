#pragma once
// Rig files on disk. The project's own format (docs/rig-format.md) is what
// save_rig_file writes; load_rig_file reads it and also the paper's JSON
// layout (../shared/benchmark/paper_rig.json), told apart by content (a JSON
// document starts with '{').
//
//   auto rig = hullcap::hal::load_rig_file(hullcap::hal::default_rig_path());
//   if (!rig) { fprintf(stderr, "%s\n", rig.error().text().c_str()); return 2; }
//   hullcap::hal::save_rig_file("out.rig", *rig);   // atomic: old or new file, never half
//
// default_rig_path(): the project's copy of the paper rig,
// data/rigs/paper-5cam.rig, looked up in this order:
//   1. $HULLCAP_RIG (a rig file chosen by the user), if set;
//   2. $HULLCAP_SOURCE_DIR/data/rigs/paper-5cam.rig, if HULLCAP_SOURCE_DIR is set;
//   3. <prefix>/share/hullcap/rigs/paper-5cam.rig beside the running program
//      (<prefix>/bin/<program>), if that file exists (an installed box);
//   4. the source tree this library was compiled from (data/rigs/ there).

#include <string>

#include "hullcap/core/result.hpp"
#include "hullcap/core/rig.hpp"

namespace hullcap::hal {

Result<Rig> load_rig_file(const std::string& path);
Status save_rig_file(const std::string& path, const Rig& rig);
std::string default_rig_path();

}  // namespace hullcap::hal
