#include "config_store.hpp"

#include <dirent.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <utility>

#include "hullcap/core/config_format.hpp"
#include "hullcap/hal/file_io.hpp"

namespace hullcap::fw {
namespace {

const char* slot_letter(int slot) { return slot == 0 ? "A" : "B"; }

bool file_exists(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0;
}

struct SlotState {
  bool exists = false;
  bool valid = false;
  config::ConfigFile file;
  std::string problem;
};

SlotState read_slot(const std::string& path) {
  SlotState s;
  s.exists = file_exists(path);
  if (!s.exists) return s;
  auto text = hal::read_file(path);
  if (!text) {
    s.problem = text.error().text();
    return s;
  }
  auto parsed = config::parse_config(*text, path);
  if (!parsed) {
    s.problem = parsed.error().text();
    return s;
  }
  s.valid = true;
  s.file = std::move(*parsed);
  return s;
}

}  // namespace

std::string LoadReport::summary() const {
  std::string s;
  if (source == LoadSource::kDefaults) {
    s = first_boot ? "configuration: no saved configuration, using defaults"
                   : "configuration: WARNING no valid saved configuration, using defaults";
  } else {
    s = std::string("configuration: loaded slot ") + (source == LoadSource::kSlotA ? "A" : "B") + " generation " +
        std::to_string(generation);
    if (fallback) s += " (WARNING: fell back)";
  }
  for (const std::string& n : notes) s += "; " + n;
  return s;
}

ConfigStore::ConfigStore(std::string folder) : folder_(std::move(folder)) {}

std::string ConfigStore::slot_path(int slot) const {
  return folder_ + "/hullcap.conf." + (slot == 0 ? "a" : "b");
}

LoadReport ConfigStore::load(Settings& out) {
  LoadReport report;
  remove_stale_temporaries();
  out.reset_to_defaults();
  SlotState slots[2] = {read_slot(slot_path(0)), read_slot(slot_path(1))};
  for (int i = 0; i < 2; ++i) {
    if (slots[i].exists && !slots[i].valid) {
      report.notes.push_back(std::string("slot ") + slot_letter(i) + " unusable: " + slots[i].problem);
      report.fallback = true;
    }
  }
  int best = -1;
  for (int i = 0; i < 2; ++i) {
    if (!slots[i].valid) continue;
    if (best < 0 || slots[i].file.generation > slots[best].file.generation) best = i;
  }
  if (best < 0) {
    report.source = LoadSource::kDefaults;
    report.first_boot = !slots[0].exists && !slots[1].exists;
    generation_ = 0;
    newest_slot_ = -1;
    // The newest generation we know of is still worth continuing from:
    // nothing to continue from when no slot parses.
    return report;
  }
  report.source = best == 0 ? LoadSource::kSlotA : LoadSource::kSlotB;
  report.generation = slots[best].file.generation;
  generation_ = slots[best].file.generation;
  newest_slot_ = best;
  for (const auto& [key, value] : slots[best].file.entries) {
    if (!find_setting(key)) {
      report.notes.push_back("unknown setting '" + key + "' ignored");
      continue;
    }
    if (Status st = out.set(key, value); !st) {
      report.notes.push_back(st.error().text() + " (default kept)");
    }
  }
  return report;
}

Status ConfigStore::save(const Settings& settings) {
  if (newest_slot_ < 0) {
    // Not loaded yet (or nothing valid): find out which slot is newest so
    // that this save does not overwrite the last good one.
    SlotState slots[2] = {read_slot(slot_path(0)), read_slot(slot_path(1))};
    for (int i = 0; i < 2; ++i) {
      if (slots[i].valid && (newest_slot_ < 0 || slots[i].file.generation > generation_)) {
        newest_slot_ = i;
        generation_ = slots[i].file.generation;
      }
    }
  }
  if (Status st = hal::make_directories(folder_); !st) return st;
  config::ConfigFile file;
  file.generation = generation_ + 1;
  file.entries = settings.entries();
  const int target = newest_slot_ == 0 ? 1 : 0;
  if (Status st = hal::write_file_atomic(slot_path(target), config::format_config(file)); !st) return st;
  generation_ = file.generation;
  newest_slot_ = target;
  return {};
}

void ConfigStore::remove_stale_temporaries() {
  // A writer killed between creating its temporary file and the rename
  // leaves "hullcap.conf.X.tmp.PID" behind; the slots themselves are intact.
  DIR* d = ::opendir(folder_.c_str());
  if (!d) return;
  while (dirent* e = ::readdir(d)) {
    const std::string name = e->d_name;
    const size_t tmp = name.find(".tmp.");
    if (name.rfind("hullcap.conf.", 0) != 0 || tmp == std::string::npos) continue;
    // only when its writer is gone (another process may be saving right now)
    const long pid = std::strtol(name.c_str() + tmp + 5, nullptr, 10);
    if (pid > 0 && ::kill(static_cast<pid_t>(pid), 0) != 0 && errno == ESRCH) ::unlink((folder_ + "/" + name).c_str());
  }
  ::closedir(d);
}

Status ConfigStore::erase() {
  for (int i = 0; i < 2; ++i) {
    const std::string p = slot_path(i);
    if (::unlink(p.c_str()) != 0 && errno != ENOENT) return make_error(p, "", "cannot remove");
  }
  generation_ = 0;
  newest_slot_ = -1;
  return {};
}

}  // namespace hullcap::fw
