#pragma once
// The configuration store: two slots (U-Boot's redundant environment), each
// a whole file in the config_format (version, generation counter, CRC-32),
// written atomically (temporary file, fsync, rename, fsync of the folder).
// save() writes the slot that does NOT hold the newest valid configuration,
// with generation + 1, so a torn or corrupt write leaves the previous save
// intact in the other slot. load() takes the valid slot with the highest
// generation; if neither is valid, the defaults; the LoadReport says which
// and why (the console prints it).
//
//   fw::ConfigStore store("/var/lib/hullcap");
//   fw::Settings settings;
//   fw::LoadReport report = store.load(settings);   // never fails
//   if (report.fallback) LOG(Config, Warning) << report.summary();
//   ...
//   if (auto st = store.save(settings); !st) ... st.error().text();

#include <cstdint>
#include <string>
#include <vector>

#include "hullcap/core/result.hpp"
#include "settings.hpp"

namespace hullcap::fw {

enum class LoadSource : std::uint8_t { kSlotA, kSlotB, kDefaults };

struct LoadReport {
  LoadSource source = LoadSource::kDefaults;
  std::uint64_t generation = 0;   // of the loaded slot (0 for defaults)
  bool fallback = false;          // a slot was unreadable/corrupt, or defaults used although files existed
  bool first_boot = false;        // no slot file existed: defaults, not an error
  std::vector<std::string> notes; // one line per problem: "slot B (path): line 7: crc mismatch"
  std::string summary() const;    // one line for the console / log
};

class ConfigStore {
 public:
  explicit ConfigStore(std::string folder);
  // Fills `out` (defaults first, then the chosen slot's values; a value that
  // no longer validates keeps its default and is noted).
  LoadReport load(Settings& out);
  // Writes `settings` to the older slot with the next generation.
  Status save(const Settings& settings);
  // Removes both slots (factory reset of the storage itself is a save of
  // the defaults; this is for tests and `hullcap` tools).
  Status erase();

  std::string slot_path(int slot) const;  // 0 = A, 1 = B
  const std::string& folder() const { return folder_; }
  std::uint64_t generation() const { return generation_; }  // of the last load/save

 private:
  void remove_stale_temporaries();
  std::string folder_;
  std::uint64_t generation_ = 0;
  int newest_slot_ = -1;  // slot holding `generation_`, -1 = none valid
};

}  // namespace hullcap::fw
