#include "results_pages.hpp"

#include <algorithm>
#include <fstream>
#include <map>
#include <regex>
#include <system_error>

#include "pmp/core/file.hpp"
#include "pmp/evaluate/results.hpp"

namespace pmp::view {

namespace fs = std::filesystem;
using nlohmann::json;

Reply run_page(const fs::path& run_dir, size_t max_rows) {
  json out = {{"path", run_dir.string()}};
  json config = nullptr;
  if (fs::exists(run_dir / "config.json")) {
    auto text = read_file(run_dir / "config.json");
    if (!text.ok()) throw std::runtime_error(text.status().message);
    config = json::parse(*text, nullptr, false);
    if (config.is_discarded())
      throw std::runtime_error((run_dir / "config.json").string() + ": not valid JSON");
  }
  out["config"] = config;
  // Every numeric field of every line: the trainer logs loss, val_loss, lr, grad_norm, probe
  // losses... and the page plots whichever the user picks. A line that does not parse (a run
  // still writing its last line) is counted, not fatal.
  std::vector<json> rows;
  size_t bad_lines = 0;
  if (std::ifstream in(run_dir / "metrics.jsonl"); in) {
    std::string line;
    while (std::getline(in, line)) {
      if (line.empty()) continue;
      json row = json::parse(line, nullptr, false);
      if (row.is_discarded() || !row.is_object() || !row.contains("step")) {
        ++bad_lines;
        continue;
      }
      rows.push_back(std::move(row));
    }
  }
  const size_t stride = rows.size() > max_rows ? (rows.size() + max_rows - 1) / max_rows : 1;
  std::map<std::string, json> columns;
  std::vector<size_t> kept;
  for (size_t i = 0; i < rows.size(); ++i)
    if (i % stride == 0 || i + 1 == rows.size()) kept.push_back(i);
  for (size_t i : kept)
    for (const auto& [key, value] : rows[i].items())
      if (value.is_number()) columns.emplace(key, json::array());
  for (size_t i : kept)
    for (auto& [key, column] : columns) {
      auto it = rows[i].find(key);
      column.push_back(it != rows[i].end() && it->is_number() ? *it : json(nullptr));
    }
  out["metrics"] = {
      {"rows", rows.size()}, {"stride", stride}, {"bad_lines", bad_lines}, {"columns", columns}};
  json checkpoints = json::array();
  std::error_code ec;
  static const std::regex step_name(R"(step_(\d+)\.pt)");
  for (fs::directory_iterator it(run_dir / "checkpoints", ec), end; !ec && it != end;
       it.increment(ec)) {
    const std::string name = it->path().filename().string();
    std::smatch m;
    if (!std::regex_match(name, m, step_name)) continue;
    std::error_code sz;
    checkpoints.push_back(
        {{"file", name}, {"step", std::stoll(m[1])}, {"bytes", it->file_size(sz)}});
  }
  std::sort(checkpoints.begin(), checkpoints.end(),
            [](const json& a, const json& b) { return a["step"] < b["step"]; });
  out["checkpoints"] = checkpoints;
  json images = json::array();
  for (const char* png : {"loss.png"})
    if (fs::exists(run_dir / png)) images.push_back(png);
  out["images"] = images;
  return json_reply(out);
}

Reply eval_page(const fs::path& eval_dir) {
  // read_results checks every field and names the bad one; the page gets the record as written.
  const evaluate::EvalResults results = evaluate::read_results(eval_dir / "results.json");
  json out = evaluate::to_json(results);
  json media = json::array();
  for (const auto& m : results.rollouts) {
    json files = json::array();
    for (const auto& f : m.files)
      if (fs::exists(eval_dir / f)) files.push_back(f);
    media.push_back({{"task", m.task}, {"seed", m.seed}, {"success", m.success}, {"files", files}});
  }
  out["media"] = media;
  out["path"] = eval_dir.string();
  return json_reply(out);
}

Reply file_under(const fs::path& root, const std::string& relative) {
  if (relative.empty()) throw HttpError(400, "query parameter 'path' is required");
  const fs::path rel(relative);
  if (rel.is_absolute()) throw HttpError(403, "path '" + relative + "' is not relative");
  std::error_code ec;
  const fs::path base = fs::canonical(root, ec);
  const fs::path target = fs::weakly_canonical(base / rel, ec);
  // Compared after resolving "..", "." and symbolic links, so no spelling escapes the root.
  const auto mismatch = std::mismatch(base.begin(), base.end(), target.begin(), target.end());
  if (ec || mismatch.first != base.end())
    throw HttpError(403, "path '" + relative + "' is outside the viewed directory");
  if (!fs::is_regular_file(target, ec)) throw HttpError(404, "no file '" + relative + "'");
  static const std::map<std::string, std::string> types = {{".png", "image/png"},
                                                           {".gif", "image/gif"},
                                                           {".jpg", "image/jpeg"},
                                                           {".jpeg", "image/jpeg"},
                                                           {".svg", "image/svg+xml"}};
  auto type = types.find(target.extension().string());
  if (type == types.end())
    throw HttpError(415, "file '" + relative + "' is not a picture (png, gif, jpeg, svg)");
  auto bytes = read_file(target);
  if (!bytes.ok()) throw std::runtime_error(bytes.status().message);
  Reply r;
  r.content_type = type->second;
  r.body = std::move(bytes).value();
  return r;
}

}  // namespace pmp::view
