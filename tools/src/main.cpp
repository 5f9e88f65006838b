// hullcap: the host program for people (studio, eval, bench, calibrate,
// render, decode, ...). Subcommands register themselves (command.hpp).
#include <algorithm>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "command.hpp"
// Counting allocation hooks, once per program (hullcap bench reports allocations per frame).
#define HULLCAP_INSTALL_ALLOCATION_HOOKS
#include "hullcap/core/alloc_counter.hpp"

using hullcap::tools::Args;
using hullcap::tools::commands;

static void print_help() {
  std::printf("usage: hullcap COMMAND [OPTIONS]   (hullcap COMMAND --help for its options)\n\ncommands:\n");
  auto list = commands();
  std::sort(list.begin(), list.end(), [](auto& a, auto& b) { return std::strcmp(a.name, b.name) < 0; });
  for (auto& c : list) std::printf("  %-18s %s\n", c.name, c.summary);
}

int main(int argc, char** argv) {
  if (argc < 2 || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h") || !std::strcmp(argv[1], "help")) {
    print_help();
    return argc < 2 ? 2 : 0;
  }
  for (auto& c : commands()) {
    if (std::strcmp(c.name, argv[1]) == 0) {
      Args args(c.name, std::vector<std::string>(argv + 2, argv + argc));
      return c.run(args);
    }
  }
  std::fprintf(stderr, "hullcap: unknown command '%s' (hullcap --help lists them)\n", argv[1]);
  return 2;
}
