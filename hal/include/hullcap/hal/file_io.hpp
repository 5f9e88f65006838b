#pragma once
// Reading and writing whole files. Writes are atomic: a temporary file in the
// same folder, fsync, rename over the target, fsync of the folder, so a crash
// leaves either the old or the new file, never half of one.

#include <string>
#include <string_view>

#include "hullcap/core/result.hpp"

namespace hullcap::hal {

Result<std::string> read_file(const std::string& path);
Status write_file_atomic(const std::string& path, std::string_view bytes);
// Creates the folder and its parents (like mkdir -p).
Status make_directories(const std::string& path);

}  // namespace hullcap::hal
