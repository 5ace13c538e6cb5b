// merge_datasets: joins datasets by linking their immutable data files and renumbering block
// references in one new manifest. No block is decoded.
#include <set>

#include "checkpoint.hpp"
#include "file_io.hpp"
#include "layout.hpp"
#include "pmp/core/file.hpp"
#include "pmp/core/time.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

namespace fs = std::filesystem;

namespace {

Status merge_error(const fs::path& out, const std::string& message) {
  return make_error(StatusCode::kInvalidArgument, "merge into " + out.string() + ": " + message);
}

bool same_encoding(const StreamSpec& a, const StreamSpec& b) {
  return a.dtype == b.dtype && a.shape == b.shape && a.codec == b.codec && a.filter == b.filter;
}

}  // namespace

Result<MergeReport> merge_datasets(const fs::path& out, const std::vector<fs::path>& inputs,
                                   const std::string& writer,
                                   const std::function<void(size_t, size_t)>& progress) {
  if (inputs.empty()) return merge_error(out, "no input datasets");
  std::error_code ec;
  if (fs::exists(out, ec) && !fs::is_empty(out, ec))
    return merge_error(out, "the output exists and is not empty");

  // Open and check every input before anything is written.
  std::vector<std::shared_ptr<Dataset>> sources;
  Manifest merged;
  std::set<std::string> keys;
  size_t files_total = 0;
  for (const auto& in : inputs) {
    auto dataset = Dataset::open(in, {.cache_bytes = 0});
    if (!dataset.ok()) return dataset.status();
    const Manifest& m = (*dataset)->manifest();
    for (const auto& [name, spec] : m.streams) {
      auto [it, inserted] = merged.streams.emplace(name, spec);
      if (!inserted && !same_encoding(it->second, spec))
        return merge_error(out, "stream '" + name + "' of " + in.string() +
                                    " differs in dtype, shape, codec or filter from an earlier "
                                    "input's");
    }
    for (const auto& e : m.episodes)
      if (!keys.insert(e.key).second)
        return merge_error(
            out, "episode '" + e.key + "' of " + in.string() + " is also in an earlier input");
    files_total += m.files.size();
    sources.push_back(std::move(dataset).value());
  }

  fs::create_directories(out / layout::kDataDir, ec);
  if (ec) return merge_error(out, "cannot create: " + ec.message());
  auto lock = detail::lock_dataset(out, "merging into it");
  if (!lock.ok()) return lock.status();

  MergeReport report;
  nlohmann::json merged_from = nlohmann::json::array();
  std::set<std::string> names;
  size_t files_done = 0;
  std::vector<uint32_t> file_bases;  // per input: its first file's index in the merged list
  for (size_t k = 0; k < sources.size(); ++k) {
    const Manifest& m = sources[k]->manifest();
    // Link the input's data files, renaming on a clash (inputs written by one job share none).
    const auto file_base = static_cast<uint32_t>(merged.files.size());
    for (const auto& file : m.files) {
      std::string name = file;
      for (int n = 1; names.count(name); ++n) name = "m" + std::to_string(n) + "-" + file;
      names.insert(name);
      const fs::path from = sources[k]->path() / layout::kDataDir / file;
      const fs::path to = out / layout::kDataDir / name;
      fs::create_hard_link(from, to, ec);
      if (ec) {
        ec.clear();
        fs::copy_file(from, to, ec);
        if (ec)
          return merge_error(out, "cannot link or copy " + from.string() + ": " + ec.message());
        PMP_RETURN_IF_ERROR(pmp::fsync_path(to));
        ++report.files_copied;
      } else {
        ++report.files_linked;
      }
      report.bytes += fs::file_size(to, ec);
      merged.files.push_back(name);
      if (progress) progress(++files_done, files_total);
    }
    file_bases.push_back(file_base);
    report.episodes += int64_t(m.episodes.size());
    for (const auto& [stream, stats] : m.stats) merged.stats[stream].merge(stats);
    if (k == 0) merged.attrs = m.attrs;
    merged_from.push_back({{"path", fs::absolute(inputs[k]).string()},
                           {"version", m.version},
                           {"episodes", static_cast<int64_t>(m.episodes.size())}});
  }
  // Normalisers are derived from statistics of one input; the merged ones differ.
  if (merged.attrs.is_object() && merged.attrs.contains("normalizers")) {
    merged.attrs.erase("normalizers");
    report.notes.push_back("stored normalisers dropped: recompute them with `pmp preprocess " +
                           out.string() + " stats`");
  }
  if (!merged.attrs.is_object()) merged.attrs = nlohmann::json::object();
  merged.attrs["merged_from"] = merged_from;
  merged.version = 1;
  merged.created_utc = pmp::utc_now();
  merged.writer = writer;

  // One checkpoint holds the merged version: the inputs' checkpoint rows are copied with
  // their file indices shifted, so no episode is decoded where an input was compacted.
  PMP_RETURN_IF_ERROR(pmp::fsync_path(out / layout::kDataDir));
  detail::CheckpointBuilder builder(merged);
  for (size_t k = 0; k < sources.size(); ++k)
    builder.add_table(sources[k]->episodes(), file_bases[k]);
  fs::create_directories(out / layout::kCheckpointsDir, ec);
  if (ec) return merge_error(out, "cannot create: " + ec.message());
  PMP_RETURN_IF_ERROR(write_file_atomic(layout::checkpoint_path(out, 1), builder.finish()));
  PMP_RETURN_IF_ERROR(pmp::fsync_path(out));
  return report;
}

}  // namespace pmp::formats
