#include "pmp/view/catalog.hpp"

#include <algorithm>
#include <deque>
#include <system_error>

#include "pmp/formats/dataset.hpp"

namespace pmp::view {

namespace fs = std::filesystem;

const char* source_kind_name(SourceKind kind) {
  switch (kind) {
    case SourceKind::kDataset:
      return "dataset";
    case SourceKind::kRun:
      return "run";
    case SourceKind::kEval:
      return "eval";
  }
  return "?";
}

namespace {

bool is_file(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}

bool is_dir(const fs::path& p) {
  std::error_code ec;
  return fs::is_directory(p, ec);
}

/// A dataset has committed versions; an interrupted first ingest (no version yet) is not one.
bool is_dataset(const fs::path& dir) {
  if (!is_dir(dir / "data") && !is_dir(dir / "log") && !is_dir(dir / "versions")) return false;
  return !formats::list_versions(dir).empty();
}

bool is_run(const fs::path& dir) {
  return is_file(dir / "metrics.jsonl") ||
         (is_file(dir / "config.json") && is_dir(dir / "checkpoints"));
}

bool is_eval(const fs::path& dir) { return is_file(dir / "results.json"); }

}  // namespace

Result<std::vector<Source>> discover_sources(const fs::path& root, const CatalogOptions& options) {
  std::error_code ec;
  const fs::path base = fs::canonical(root, ec);
  if (ec || !is_dir(base))
    return make_error(StatusCode::kNotFound, root.string() + ": no such directory");
  std::vector<Source> found;
  auto add = [&](SourceKind kind, const fs::path& dir) {
    Source s;
    s.kind = kind;
    s.path = dir;
    s.relative = dir == base ? std::string(".") : dir.lexically_relative(base).string();
    found.push_back(std::move(s));
  };
  // Breadth first, so that a deep unrelated tree cannot hide a shallow source behind the
  // directory limit.
  std::deque<std::pair<fs::path, int>> queue{{base, 0}};
  int visited = 0;
  while (!queue.empty() && visited < options.max_directories) {
    auto [dir, depth] = queue.front();
    queue.pop_front();
    ++visited;
    if (is_dataset(dir)) {
      add(SourceKind::kDataset, dir);
      continue;  // its data/, log/ and checkpoints/ hold nothing else to show
    }
    if (is_run(dir)) add(SourceKind::kRun, dir);
    if (is_eval(dir)) add(SourceKind::kEval, dir);
    if (depth >= options.max_depth) continue;
    std::vector<fs::path> children;
    for (fs::directory_iterator it(dir, fs::directory_options::skip_permission_denied, ec), end;
         !ec && it != end; it.increment(ec)) {
      std::error_code sub;
      // Symbolic links are not followed: a link out of the root must not widen what is served.
      if (it->is_directory(sub) && !it->is_symlink(sub)) children.push_back(it->path());
    }
    std::sort(children.begin(), children.end());
    for (auto& child : children) queue.emplace_back(std::move(child), depth + 1);
  }
  if (found.empty())
    return make_error(StatusCode::kNotFound,
                      root.string() +
                          ": no dataset, training run (metrics.jsonl) or evaluation output "
                          "(results.json) here or in the " +
                          std::to_string(options.max_depth) + " directory levels below");
  std::sort(found.begin(), found.end(), [](const Source& a, const Source& b) {
    // Component-wise, so that runs/pmp/eval follows runs/pmp, not runs/pmp-xyz.
    const fs::path pa(a.relative), pb(b.relative);
    return pa != pb ? pa < pb : a.kind < b.kind;
  });
  for (size_t i = 0; i < found.size(); ++i) found[i].id = static_cast<int>(i);
  return found;
}

}  // namespace pmp::view
