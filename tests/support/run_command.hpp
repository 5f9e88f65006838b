#pragma once
// Helpers for tests that run the project's programs as a user would.

#include <catch2/catch.hpp>

#include <sys/wait.h>

#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>

namespace hullcap::test {

struct CommandRun {
  int status;          // exit status; -1 when killed by a signal
  std::string output;  // stdout and stderr together
};

// Runs `cmd` through the shell and collects its output.
inline CommandRun run(const std::string& cmd) {
  CommandRun r{0, ""};
  FILE* p = ::popen((cmd + " 2>&1").c_str(), "r");
  REQUIRE(p);
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, p)) > 0) r.output.append(buf, n);
  const int st = ::pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

// A whole file as text ("" when it cannot be read).
inline std::string slurp(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

}  // namespace hullcap::test
