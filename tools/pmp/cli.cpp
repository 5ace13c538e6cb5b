#include "cli.hpp"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <sstream>
#include <thread>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::cli {

namespace {
std::map<CLI::App*, CommandBody>& bodies() {
  static std::map<CLI::App*, CommandBody> map;
  return map;
}
}  // namespace

void check(const pmp::Status& status) {
  if (!status.ok()) throw UserError(status.message);
}

std::string preprocess_dataset(const CLI::App* preprocess, const std::string& own, const char* op) {
  if (!own.empty()) return own;
  if (const CLI::Option* o = preprocess->get_option_no_throw("dataset"); o && o->count() > 0)
    return o->as<std::string>();
  throw UsageError(std::string("preprocess ") + op + ": the DATASET directory is required " +
                   "(pmp preprocess DATASET " + op + " ...); see --help");
}

void set_body(CLI::App* sub, CommandBody body) { bodies()[sub] = std::move(body); }

bool stdout_is_terminal() { return isatty(STDOUT_FILENO) != 0; }

sigset_t block_stop_signals() {
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  return signals;
}

ProgressBar::ProgressBar(std::string what, size_t total)
    : what_(std::move(what)), total_(total), terminal_(isatty(STDERR_FILENO) != 0) {}

ProgressBar::~ProgressBar() { clear(); }

double ProgressBar::elapsed_seconds() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

std::string ProgressBar::suffix(size_t done) const {
  std::string s;
  if (!detail_.empty()) s += ", " + detail_;
  const double elapsed = elapsed_seconds();
  if (done > 0 && done < total_ && elapsed > 1.0) {
    const auto left = static_cast<long long>(elapsed * double(total_ - done) / double(done));
    char buf[48];
    std::snprintf(buf, sizeof buf, ", ETA %lld:%02lld", left / 60, left % 60);
    s += buf;
  }
  return s;
}

void ProgressBar::update(size_t done) {
  if (total_ == 0) return;
  if (!terminal_) {
    const size_t percent = done * 100 / total_;
    if (percent >= last_line_percent_ + 10 || done == total_) {
      std::fprintf(stderr, "%s: %zu/%zu%s\n", what_.c_str(), done, total_, suffix(done).c_str());
      last_line_percent_ = percent;
    }
    return;
  }
  const auto now = std::chrono::steady_clock::now();
  if (done < total_ && now - last_draw_ < std::chrono::milliseconds(100)) return;
  last_draw_ = now;
  constexpr size_t kWidth = 30;
  const size_t filled = std::min(kWidth, kWidth * done / total_);
  std::fprintf(stderr, "\r%s [%s%s] %zu/%zu%s\033[K", what_.c_str(),
               std::string(filled, '#').c_str(), std::string(kWidth - filled, '-').c_str(), done,
               total_, suffix(done).c_str());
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

const formats::EpisodeInfo& resolve_episode(const formats::Dataset& ds, const std::string& text) {
  const auto& episodes = ds.episodes();
  const bool is_index =
      !text.empty() && text.size() < 19 &&
      std::all_of(text.begin(), text.end(), [](char c) { return c >= '0' && c <= '9'; });
  if (is_index) {
    const int64_t i = std::stoll(text);
    if (i < int64_t(episodes.size())) return episodes[static_cast<size_t>(i)];
  }
  if (const formats::EpisodeInfo* e = ds.manifest().find_episode(text)) return *e;
  const std::string known = episodes.empty()
                                ? "it has no episodes"
                                : std::to_string(episodes.size()) + " episodes: indices 0.." +
                                      std::to_string(episodes.size() - 1) + " or their keys";
  throw UserError("dataset " + ds.path().string() + ": no episode " +
                  (is_index ? text : "'" + text + "'") + " (" + known + ")");
}

bool parse_size(const std::string& text, int& width, int& height, int min_side, int max_side) {
  const auto x = text.find_first_of("xX");
  if (x == std::string::npos || x == 0 || x + 1 == text.size()) return false;
  try {
    size_t used_w = 0, used_h = 0;
    const std::string w = text.substr(0, x), h = text.substr(x + 1);
    width = std::stoi(w, &used_w);
    height = std::stoi(h, &used_h);
    return used_w == w.size() && used_h == h.size() && width >= min_side && height >= min_side &&
           width <= max_side && height <= max_side;
  } catch (const std::exception&) {
    return false;
  }
}

std::vector<double> parse_numbers(const std::string& text, const char* what, size_t count) {
  std::vector<double> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    std::stringstream words(item);
    std::string t;
    while (words >> t) {
      size_t used = 0;
      double v = 0;
      try {
        v = std::stod(t, &used);
      } catch (const std::exception&) {
        used = 0;
      }
      if (used != t.size() || !std::isfinite(v))
        throw UserError(std::string(what) + ": '" + t + "' is not a number");
      out.push_back(v);
    }
  }
  if (out.size() != count)
    throw UserError(std::string(what) + ": needs " + std::to_string(count) + " numbers, got " +
                    std::to_string(out.size()));
  return out;
}

Box3 parse_box(const std::string& text, const std::string& option) {
  const auto v = parse_numbers(text, option.c_str(), 6);
  Box3 box{{v[0], v[1], v[2]}, {v[3], v[4], v[5]}};
  for (int i = 0; i < 3; ++i)
    if (box.min[size_t(i)] > box.max[size_t(i)])
      throw UserError(option +
                      ": each min must be <= its max (xmin,ymin,zmin,xmax,ymax,zmax), got '" +
                      text + "'");
  return box;
}

int threads_or_cores(int requested) {
  return requested > 0 ? requested : int(std::max(1u, std::thread::hardware_concurrency()));
}

}  // namespace pmp::cli
