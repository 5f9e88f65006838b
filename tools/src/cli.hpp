#pragma once
// Small command-line helpers shared by the host tools: option parsing with
// errors that name the option and the reason, a terminal progress bar, and
// the project's paths.

#include <cstdio>
#include <optional>
#include <string>
#include <vector>

namespace hullcap::tools {

// Options of the form --name VALUE, --name=VALUE and --flag; anything else
// is a positional argument. Every option a command reads is marked as used;
// finish() reports options the command does not know.
class Args {
 public:
  Args(std::string command, std::vector<std::string> argv);

  const std::string& command() const { return command_; }
  bool flag(const std::string& name);  // --name present (no value)
  std::optional<std::string> value(const std::string& name);
  std::string value_or(const std::string& name, const std::string& fallback);
  // Numeric options: on a malformed or out-of-range value, error() is set.
  std::optional<double> number(const std::string& name, double min, double max);
  std::optional<long> integer(const std::string& name, long min, long max);
  // Comma-separated integers ("0,1,2").
  std::optional<std::vector<int>> int_list(const std::string& name, int min, int max);
  const std::vector<std::string>& positional() const { return positional_; }

  // True when --help or -h was given.
  bool help_requested() const { return help_; }
  // Call after reading every option: false (with error() set) when an
  // unknown option was given or a value was malformed.
  bool finish();
  bool failed() const { return !error_.empty(); }
  const std::string& error() const { return error_; }
  void fail(const std::string& message);

 private:
  struct Option {
    std::string name;
    std::optional<std::string> value;
    bool used = false;
  };
  Option* find(const std::string& name);
  std::string command_;
  std::vector<Option> options_;
  std::vector<std::string> positional_;
  std::string error_;
  bool help_ = false;
};

// Prints "hullcap <command>: <message>" to stderr and returns 2 (bad input).
int usage_error(const Args& args, const std::string& message);
// Prints the one-line error and returns 2.
int input_error(const std::string& message);

// A progress bar on stderr when it is a terminal; silent otherwise (logs).
class ProgressBar {
 public:
  ProgressBar(std::string label, long total);
  ~ProgressBar();
  void update(long done);
  void finish();

 private:
  std::string label_;
  long total_;
  long last_ = -1;
  bool tty_;
  bool finished_ = false;
};

// The project's folders: source tree (for data/), ../shared beside it.
std::string source_dir();
std::string shared_dir();

}  // namespace hullcap::tools
