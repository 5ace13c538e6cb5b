#include "cli.hpp"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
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

std::string preprocess_dataset(const CLI::App* preprocess, const std::string& own,
                               const char* op) {
  if (!own.empty()) return own;
  if (const CLI::Option* o = preprocess->get_option_no_throw("dataset"); o && o->count() > 0)
    return o->as<std::string>();
  throw UsageError(std::string("preprocess ") + op + ": the DATASET directory is required " +
                   "(pmp preprocess DATASET " + op + " ...); see --help");
}

void set_body(CLI::App* sub, CommandBody body) { bodies()[sub] = std::move(body); }

bool stdout_is_terminal() { return isatty(STDOUT_FILENO) != 0; }

ProgressBar::ProgressBar(std::string what, size_t total)
    : what_(std::move(what)), total_(total), terminal_(isatty(STDERR_FILENO) != 0) {}

ProgressBar::~ProgressBar() { clear(); }

void ProgressBar::update(size_t done) {
  if (total_ == 0) return;
  if (!terminal_) {
    const size_t percent = done * 100 / total_;
    if (percent >= last_line_percent_ + 10 || done == total_) {
      std::fprintf(stderr, "%s: %zu/%zu\n", what_.c_str(), done, total_);
      last_line_percent_ = percent;
    }
    return;
  }
  const auto now = std::chrono::steady_clock::now();
  if (done < total_ && now - last_draw_ < std::chrono::milliseconds(100)) return;
  last_draw_ = now;
  constexpr size_t kWidth = 30;
  const size_t filled = std::min(kWidth, kWidth * done / total_);
  std::fprintf(stderr, "\r%s [%s%s] %zu/%zu", what_.c_str(), std::string(filled, '#').c_str(),
               std::string(kWidth - filled, '-').c_str(), done, total_);
  std::fflush(stderr);
  drawn_ = true;
}

void ProgressBar::clear() {
  if (!drawn_) return;
  std::fputc('\n', stderr);
  std::fflush(stderr);
  drawn_ = false;
}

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
