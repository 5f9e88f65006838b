#include "cli.hpp"

#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <sstream>

#include "command.hpp"

#ifndef HULLCAP_SOURCE_DIR_DEFAULT
#define HULLCAP_SOURCE_DIR_DEFAULT "."
#endif

namespace hullcap::tools {

Args::Args(std::string command, std::vector<std::string> argv) : command_(std::move(command)) {
  for (size_t i = 0; i < argv.size(); ++i) {
    const std::string& a = argv[i];
    if (a == "-h" || a == "--help") {
      help_ = true;
      continue;
    }
    if (a.size() > 2 && a[0] == '-' && a[1] == '-') {
      Option o;
      auto eq = a.find('=');
      if (eq != std::string::npos) {
        o.name = a.substr(2, eq - 2);
        o.value = a.substr(eq + 1);
      } else {
        o.name = a.substr(2);
        if (i + 1 < argv.size() && (argv[i + 1].rfind("--", 0) != 0 || argv[i + 1] == "--")) o.value = argv[++i];
      }
      options_.push_back(std::move(o));
    } else {
      positional_.push_back(a);
    }
  }
}

Args::Option* Args::find(const std::string& name) {
  Option* found = nullptr;
  for (auto& o : options_)
    if (o.name == name) {
      o.used = true;
      found = &o;  // the last one wins, as in most tools
    }
  return found;
}

bool Args::flag(const std::string& name) {
  Option* o = find(name);
  if (!o) return false;
  if (o->value) {
    // "--flag positional": give the word back as a positional argument.
    positional_.push_back(*o->value);
    o->value.reset();
  }
  return true;
}

std::optional<std::string> Args::value(const std::string& name) {
  Option* o = find(name);
  if (!o) return std::nullopt;
  if (!o->value) {
    fail("--" + name + " needs a value");
    return std::nullopt;
  }
  return o->value;
}

std::string Args::value_or(const std::string& name, const std::string& fallback) {
  auto v = value(name);
  return v ? *v : fallback;
}

std::optional<double> Args::number(const std::string& name, double min, double max) {
  auto v = value(name);
  if (!v) return std::nullopt;
  errno = 0;
  char* end = nullptr;
  double d = std::strtod(v->c_str(), &end);
  if (v->empty() || *end != '\0' || errno == ERANGE || !std::isfinite(d)) {
    fail("--" + name + " '" + *v + "' is not a number");
    return std::nullopt;
  }
  if (d < min || d > max) {
    std::ostringstream s;
    s << "--" << name << " " << *v << " is out of range [" << min << ", " << max << "]";
    fail(s.str());
    return std::nullopt;
  }
  return d;
}

std::optional<long> Args::integer(const std::string& name, long min, long max) {
  auto v = value(name);
  if (!v) return std::nullopt;
  errno = 0;
  char* end = nullptr;
  long n = std::strtol(v->c_str(), &end, 10);
  if (v->empty() || *end != '\0' || errno == ERANGE) {
    fail("--" + name + " '" + *v + "' is not a whole number");
    return std::nullopt;
  }
  if (n < min || n > max) {
    fail("--" + name + " " + *v + " is out of range [" + std::to_string(min) + ", " + std::to_string(max) + "]");
    return std::nullopt;
  }
  return n;
}

std::optional<std::vector<int>> Args::int_list(const std::string& name, int min, int max) {
  auto v = value(name);
  if (!v) return std::nullopt;
  std::vector<int> out;
  std::stringstream ss(*v);
  std::string item;
  while (std::getline(ss, item, ',')) {
    char* end = nullptr;
    errno = 0;
    long n = std::strtol(item.c_str(), &end, 10);
    if (item.empty() || *end != '\0' || errno == ERANGE || n < min || n > max) {
      fail("--" + name + " '" + *v + "': '" + item + "' is not a whole number in [" + std::to_string(min) + ", " +
           std::to_string(max) + "]");
      return std::nullopt;
    }
    out.push_back(static_cast<int>(n));
  }
  if (out.empty()) {
    fail("--" + name + " is empty");
    return std::nullopt;
  }
  return out;
}

void Args::fail(const std::string& message) {
  if (error_.empty()) error_ = message;
}

bool Args::finish() {
  for (auto& o : options_)
    if (!o.used) fail("unknown option --" + o.name + " (see hullcap " + command_ + " --help)");
  return error_.empty();
}

int usage_error(const Args& args, const std::string& message) {
  std::fprintf(stderr, "hullcap %s: %s\n", args.command().c_str(), message.c_str());
  return 2;
}

int input_error(const std::string& message) {
  std::fprintf(stderr, "%s\n", message.c_str());
  return 2;
}

ProgressBar::ProgressBar(std::string label, long total)
    : label_(std::move(label)), total_(total > 0 ? total : 1), tty_(::isatty(2) != 0) {}

ProgressBar::~ProgressBar() { finish(); }

void ProgressBar::update(long done) {
  if (!tty_ || finished_) return;
  long pct = done * 100 / total_;
  if (pct == last_) return;
  last_ = pct;
  constexpr int kWidth = 30;
  int filled = static_cast<int>(done * kWidth / total_);
  std::string bar(static_cast<size_t>(filled), '#');
  bar.resize(kWidth, '.');
  std::fprintf(stderr, "\r%s [%s] %3ld%% (%ld/%ld)", label_.c_str(), bar.c_str(), pct, done, total_);
  std::fflush(stderr);
}

void ProgressBar::finish() {
  if (finished_) return;
  if (tty_ && last_ >= 0) {
    update(total_);
    std::fprintf(stderr, "\n");
  }
  finished_ = true;
}

std::string source_dir() {
  if (const char* env = std::getenv("HULLCAP_SOURCE_DIR")) return env;
  return HULLCAP_SOURCE_DIR_DEFAULT;
}

std::string shared_dir() {
  if (const char* env = std::getenv("HULLCAP_SHARED_DIR")) return env;
  return source_dir() + "/../shared";
}

static std::vector<Command>& registry() {
  static std::vector<Command> r;
  return r;
}

const std::vector<Command>& commands() { return registry(); }

CommandRegistrar::CommandRegistrar(const char* name, const char* summary, CommandFn run) {
  registry().push_back(Command{name, summary, run});
}

}  // namespace hullcap::tools
