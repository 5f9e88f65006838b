#include "hullcap/hal/rig_file.hpp"

#include <unistd.h>

#include <cstdlib>
#include <string_view>

#include "hullcap/hal/file_io.hpp"

namespace hullcap::hal {

namespace {

constexpr const char* kDefaultRigRelative = "data/rigs/paper-5cam.rig";

bool file_exists(const std::string& path) { return ::access(path.c_str(), R_OK) == 0; }

std::string executable_dir() {
  char buf[4096];
  const ssize_t n = ::readlink("/proc/self/exe", buf, sizeof buf - 1);
  if (n <= 0) return {};
  std::string path(buf, static_cast<size_t>(n));
  const auto slash = path.rfind('/');
  return slash == std::string::npos ? std::string() : path.substr(0, slash);
}

// The source tree this file was compiled from (CMake passes absolute paths).
std::string compiled_source_dir() {
  std::string_view file = __FILE__;
  constexpr std::string_view suffix = "hal/src/rig_file.cpp";
  if (file.size() > suffix.size() && file.substr(file.size() - suffix.size()) == suffix)
    return std::string(file.substr(0, file.size() - suffix.size()));
  return "./";
}

}  // namespace

Result<Rig> load_rig_file(const std::string& path) {
  auto text = read_file(path);
  if (!text) return text.error();
  const auto first = text->find_first_not_of(" \t\r\n");
  if (first != std::string::npos && (*text)[first] == '{') return import_paper_rig_json(*text, path);
  return parse_rig(*text, path);
}

Status save_rig_file(const std::string& path, const Rig& rig) {
  const std::string text = format_rig(rig);
  // Never write a file this build could not read back.
  auto check = parse_rig(text, path);
  if (!check) return make_error(path, "", "refusing to write an unreadable rig: " + check.error().reason);
  return write_file_atomic(path, text);
}

std::string default_rig_path() {
  if (const char* env = std::getenv("HULLCAP_RIG"); env && *env) return env;
  if (const char* env = std::getenv("HULLCAP_SOURCE_DIR"); env && *env)
    return std::string(env) + "/" + kDefaultRigRelative;
  const std::string exe_dir = executable_dir();
  if (!exe_dir.empty()) {
    const std::string installed = exe_dir + "/../share/hullcap/rigs/paper-5cam.rig";
    if (file_exists(installed)) return installed;
  }
  return compiled_source_dir() + kDefaultRigRelative;
}

}  // namespace hullcap::hal
