#pragma once
// `hullcap` subcommands. Each lives in its own tools/src/cmd_<name>.cpp and
// registers itself with HULLCAP_COMMAND, so adding one touches no shared file.
//
//   static int run_studio(hullcap::tools::Args& args);
//   HULLCAP_COMMAND("studio", "render a sequence in the virtual studio", run_studio);
//
// Exit status: 0 success, 1 the work failed (a goal not met, a device error),
// 2 bad input (arguments, files) with a one-line error on stderr.

#include <string>
#include <vector>

#include "cli.hpp"

namespace hullcap::tools {

using CommandFn = int (*)(Args& args);

struct Command {
  const char* name;
  const char* summary;
  CommandFn run;
};

const std::vector<Command>& commands();
struct CommandRegistrar {
  CommandRegistrar(const char* name, const char* summary, CommandFn run);
};

}  // namespace hullcap::tools

#define HULLCAP_CONCAT_INNER(a, b) a##b
#define HULLCAP_CONCAT(a, b) HULLCAP_CONCAT_INNER(a, b)
#define HULLCAP_COMMAND(name, summary, fn) \
  static ::hullcap::tools::CommandRegistrar HULLCAP_CONCAT(hullcap_command_, __LINE__)(name, summary, fn)
