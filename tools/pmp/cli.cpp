#include "cli.hpp"

#include <unistd.h>

#include <map>

namespace pmp::cli {

namespace {
std::map<CLI::App*, CommandBody>& bodies() {
  static std::map<CLI::App*, CommandBody> map;
  return map;
}
}  // namespace

void check(const formats::Status& status) {
  if (!status.is_ok()) throw UserError(status.message);
}

void set_body(CLI::App* sub, CommandBody body) { bodies()[sub] = std::move(body); }

bool stdout_is_terminal() { return isatty(STDOUT_FILENO) != 0; }

/// Runs the body of the deepest chosen subcommand. Used by main().
int run_chosen(CLI::App& app) {
  CLI::App* current = &app;
  for (;;) {
    auto chosen = current->get_subcommands();
    if (chosen.empty()) break;
    current = chosen.front();
  }
  auto it = bodies().find(current);
  if (it == bodies().end()) {
    std::fputs(current->help().c_str(), stdout);
    return current == &app ? kExitOk : kExitUsage;
  }
  return it->second();
}

}  // namespace pmp::cli
