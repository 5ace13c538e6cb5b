// run_ingest: parallel conversion with ordered finishing (see driver.hpp).
#include "pmp/ingest/driver.hpp"

#include <chrono>
#include <condition_variable>
#include <exception>
#include <map>
#include <mutex>
#include <set>
#include <thread>

namespace pmp::ingest {

namespace fs = std::filesystem;

nlohmann::json IngestSummary::to_json() const {
  nlohmann::json skipped_json = nlohmann::json::array();
  for (const auto& s : skipped)
    skipped_json.push_back({{"key", s.key}, {"origin", s.origin}, {"reason", s.reason}});
  return {{"source", source},
          {"dataset", dataset.string()},
          {"version", version},
          {"episodes_listed", episodes_listed},
          {"episodes_in_shard", episodes_in_shard},
          {"episodes_written", episodes_written},
          {"episodes_present", episodes_present},
          {"episodes_skipped", static_cast<int64_t>(skipped.size())},
          {"frames_written", frames_written},
          {"frames_skipped", frames_skipped},
          {"skipped", skipped_json},
          {"warnings", warnings},
          {"details", details},
          {"seconds", seconds},
          {"cancelled", cancelled}};
}

Result<std::pair<int, int>> parse_shard(const std::string& text) {
  const auto slash = text.find('/');
  int i = -1, n = 0;
  try {
    if (slash != std::string::npos) {
      size_t used_i = 0, used_n = 0;
      i = std::stoi(text.substr(0, slash), &used_i);
      n = std::stoi(text.substr(slash + 1), &used_n);
      if (used_i != slash || used_n != text.size() - slash - 1) n = 0;
    }
  } catch (const std::exception&) {
    n = 0;
  }
  if (n <= 0 || i < 0 || i >= n)
    return make_error(StatusCode::kInvalidArgument,
                      "shard '" + text + "': expected i/N with 0 <= i < N, e.g. 0/4");
  return std::pair{i, n};
}

namespace {

/// Converts one episode; exceptions from third-party code become errors.
Result<EpisodeReport> convert_guarded(Source& source, const SourceEpisode& episode,
                                      formats::EpisodeWriter& out) {
  try {
    return source.convert(episode, out);
  } catch (const std::exception& e) {
    return make_error(StatusCode::kCorrupt, e.what());
  }
}

std::string episode_context(const Source& source, const SourceEpisode& episode) {
  return "ingest " + source.name() + ": episode '" + episode.key + "' (" + episode.origin + ")";
}

}  // namespace

Result<IngestSummary> run_ingest(Source& source, const fs::path& out,
                                 const IngestOptions& options) {
  const auto start = std::chrono::steady_clock::now();
  if (options.shard_count < 1 || options.shard_index < 0 ||
      options.shard_index >= options.shard_count)
    return make_error(StatusCode::kInvalidArgument,
                      "ingest: shard " + std::to_string(options.shard_index) + "/" +
                          std::to_string(options.shard_count) + " is not a valid shard");
  auto listed = source.list_episodes();
  if (!listed.ok()) return listed.status();
  std::set<std::string> keys;
  for (const auto& e : *listed)
    if (!keys.insert(e.key).second)
      return make_error(StatusCode::kInvalidArgument, "ingest " + source.name() +
                                                          ": two input episodes have the key '" +
                                                          e.key + "' (" + e.origin + ")");

  IngestSummary summary;
  summary.source = source.name();
  summary.dataset = out;
  summary.episodes_listed = static_cast<int64_t>(listed->size());
  std::vector<SourceEpisode> shard;
  for (size_t i = 0; i < listed->size(); ++i)
    if (static_cast<int>(i % static_cast<size_t>(options.shard_count)) == options.shard_index)
      shard.push_back((*listed)[i]);
  if (options.max_episodes >= 0 && shard.size() > static_cast<size_t>(options.max_episodes))
    shard.resize(static_cast<size_t>(options.max_episodes));
  summary.episodes_in_shard = static_cast<int64_t>(shard.size());

  auto specs = source.streams();
  if (!specs.ok()) return specs.status();
  if (options.rgb_codec) {
    for (auto& spec : *specs)
      if (spec.name.rfind("rgb/", 0) == 0) spec.codec = *options.rgb_codec;
  }
  formats::WriterOptions writer_options = options.writer;
  if (writer_options.writer == formats::WriterOptions{}.writer)
    writer_options.writer = "pmp ingest " + source.name();
  auto opened = formats::DatasetWriter::open(out, writer_options);
  if (!opened.ok()) return opened.status();
  formats::DatasetWriter& writer = **opened;
  std::vector<std::string> names;
  for (const auto& spec : *specs) {
    PMP_RETURN_IF_ERROR(writer.declare_stream(spec));
    names.push_back(spec.name);
  }
  // A resumed job must use the options the dataset was started with, or its episodes differ.
  nlohmann::json attrs = writer.manifest().attrs;
  if (!attrs.is_object()) attrs = nlohmann::json::object();
  const nlohmann::json source_attrs = source.attrs();
  if (attrs.contains("ingest") && attrs["ingest"] != source_attrs)
    return make_error(StatusCode::kInvalidArgument,
                      "ingest " + source.name() + ": " + out.string() +
                          " was ingested with other source options (" + attrs["ingest"].dump() +
                          "); use a new output or the same options");
  attrs["source"] = source.name();
  attrs["ingest"] = source_attrs;
  writer.set_attrs(attrs);

  std::vector<SourceEpisode> todo;
  for (auto& e : shard) {
    if (writer.has_episode(e.key))
      ++summary.episodes_present;
    else
      todo.push_back(std::move(e));
  }

  // Workers take episodes in list order and convert them in parallel; finishing (which
  // assigns the episode index and commits) happens strictly in list order.
  std::mutex mutex;
  std::condition_variable turn_changed;
  size_t next = 0, turn = 0;
  bool stop = false;
  Status failure = OkStatus();
  IngestProgress progress{static_cast<size_t>(summary.episodes_present), shard.size(), 0};
  if (options.progress) options.progress(progress);

  auto cancelled = [&] { return options.cancel && options.cancel->load(); };
  auto worker = [&] {
    for (;;) {
      size_t k = 0;
      {
        std::lock_guard lock(mutex);
        if (stop || next >= todo.size() || cancelled()) return;
        k = next++;
      }
      const SourceEpisode& episode = todo[k];
      auto begun = writer.begin_episode(episode.key, names);
      Result<EpisodeReport> report = begun.ok() ? convert_guarded(source, episode, **begun)
                                                : Result<EpisodeReport>(begun.status());
      std::unique_lock lock(mutex);
      turn_changed.wait(lock, [&] { return turn == k || stop; });
      if (stop) return;
      lock.unlock();
      Status finished = report.ok() ? (*begun)->finish() : report.status();
      lock.lock();
      if (finished.ok()) {
        ++summary.episodes_written;
        summary.frames_written += report->frames;
        progress.frames_done += report->frames;
        if (!report->details.empty()) summary.details[episode.key] = report->details;
        for (const auto& w : report->warnings) summary.warnings.push_back(episode.key + ": " + w);
      } else if (options.skip_bad) {
        summary.skipped.push_back({episode.key, episode.origin, finished.message});
        summary.frames_skipped += episode.frames;
      } else {
        failure =
            make_error(finished.code, episode_context(source, episode) + ": " + finished.message);
        stop = true;
      }
      ++turn;
      ++progress.episodes_done;
      if (options.progress && !stop) options.progress(progress);
      turn_changed.notify_all();
    }
  };
  const size_t cores = std::max(1u, std::thread::hardware_concurrency());
  const size_t threads =
      std::min(todo.size(), options.threads > 0 ? static_cast<size_t>(options.threads) : cores);
  std::vector<std::thread> pool;
  for (size_t t = 0; t < threads; ++t) pool.emplace_back(worker);
  for (auto& t : pool) t.join();

  Status closed = writer.close();
  if (!failure.ok()) return failure;
  if (!closed.ok()) return closed;
  summary.cancelled = turn < todo.size();
  summary.version = writer.manifest().version;
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

}  // namespace pmp::ingest
