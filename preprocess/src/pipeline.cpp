#include "pmp/preprocess/pipeline.hpp"

#include <algorithm>
#include <climits>
#include <string>
#include <vector>

namespace pmp::preprocess {

namespace {

bool has_all(const formats::EpisodeInfo& e, const std::vector<formats::StreamSpec>& outputs) {
  for (const auto& s : outputs)
    if (!e.has_stream(s.name)) return false;
  return true;
}

/// Checks that `out` holds every output with its declared dtype and shape, and nothing else.
Status check_outputs(const formats::EpisodeInfo& e, const std::vector<formats::StreamSpec>& outputs,
                     const EpisodeOutputs& out) {
  for (const auto& [name, _] : out.streams) {
    const bool declared = std::any_of(outputs.begin(), outputs.end(),
                                      [&](const formats::StreamSpec& s) { return s.name == name; });
    if (!declared)
      return pmp::make_error(
          StatusCode::kInvalidArgument,
          formats::episode_label(e) + ": output '" + name + "' is not a declared output");
  }
  for (const auto& s : outputs) {
    auto it = out.streams.find(s.name);
    if (it == out.streams.end())
      return pmp::make_error(StatusCode::kInvalidArgument,
                             formats::episode_label(e) + ": no output for stream '" + s.name + "'");
    const auto& a = it->second;
    std::vector<int64_t> expected{e.num_steps};
    expected.insert(expected.end(), s.shape.begin(), s.shape.end());
    if (a.dtype != s.dtype || a.shape != expected)
      return pmp::make_error(
          StatusCode::kInvalidArgument,
          formats::episode_label(e) + ": output '" + s.name + "' has the wrong dtype or shape");
  }
  return OkStatus();
}

/// Writes one episode's (checked) outputs through an EpisodeWriter.
Status write_outputs(formats::DatasetWriter& writer, const formats::EpisodeInfo& e,
                     const std::vector<formats::StreamSpec>& outputs, EpisodeOutputs& out) {
  std::vector<std::string> names;
  for (const auto& s : outputs) names.push_back(s.name);
  auto ep = writer.extend_episode(e.index, names);
  if (!ep.ok()) return ep.status();
  for (const auto& [name, camera] : out.cameras) (*ep)->set_camera(name, camera);
  for (const auto& s : outputs) {
    const auto& a = out.streams.at(s.name);
    PMP_RETURN_IF_ERROR((*ep)->append(s.name, a.bytes.data(), a.bytes.size()));
  }
  return (*ep)->finish();
}

}  // namespace

pmp::Result<int64_t> add_streams(const std::filesystem::path& dataset_path,
                                 const std::vector<formats::StreamSpec>& outputs,
                                 const EpisodeFunction& compute, const PipelineOptions& options) {
  auto dataset = formats::Dataset::open(dataset_path);
  if (!dataset.ok()) return dataset.status();
  const auto& episodes = (*dataset)->episodes();
  std::vector<const formats::EpisodeInfo*> todo;
  for (const auto& e : episodes)
    if (!has_all(e, outputs)) todo.push_back(&e);
  for (const auto* e : todo)
    for (const auto& s : outputs)
      if (e->has_stream(s.name))
        return pmp::make_error(StatusCode::kAlreadyExists,
                               formats::episode_context(dataset_path, e->index, e->key) +
                                   " already has '" + s.name + "' but not every output");
  if (todo.empty()) return int64_t{0};

  auto fail = [&](const Status& s) {
    if (s.message.rfind("dataset ", 0) == 0) return s;  // already names it (reader, writer)
    return pmp::make_error(s.code, "dataset " + dataset_path.string() + ": " + s.message);
  };
  std::vector<EpisodeOutputs> computed;
  if (options.validate_all_first) {
    for (size_t i = 0; i < todo.size(); ++i) {
      auto out = compute(**dataset, *todo[i]);
      if (!out.ok()) return fail(out.status());
      Status st = check_outputs(*todo[i], outputs, *out);
      if (!st.ok()) return fail(st);
      computed.push_back(std::move(out).value());
    }
  }

  formats::WriterOptions writer_options;
  writer_options.writer = options.writer;
  // All or nothing: one commit at the end. Otherwise one per episode, so a re-run resumes.
  if (options.validate_all_first) writer_options.commit_every_episodes = INT_MAX;
  auto writer = formats::DatasetWriter::open(dataset_path, writer_options);
  if (!writer.ok()) return writer.status();
  if ((*writer)->manifest().version != (*dataset)->version())
    return pmp::make_error(StatusCode::kBusy, "dataset " + dataset_path.string() +
                                                  ": changed while preprocessing; run again");
  // Streams are declared just before the first episode is written: a declaration alone marks
  // the writer dirty, and the writer commits on close, so declaring up front would commit a
  // new (empty) version even when the first episode's input is bad.
  bool declared = false;
  for (size_t i = 0; i < todo.size(); ++i) {
    EpisodeOutputs out;
    if (options.validate_all_first) {
      out = std::move(computed[i]);
    } else {
      auto r = compute(**dataset, *todo[i]);
      if (!r.ok()) {
        (void)(*writer)->close();  // what was finished so far stays committed: a re-run resumes
        return fail(r.status());
      }
      out = std::move(r).value();
    }
    Status st = check_outputs(*todo[i], outputs, out);
    if (st.ok() && !declared) {
      for (const auto& s : outputs) {
        st = (*writer)->declare_stream(s);
        if (!st.ok()) break;
      }
      declared = st.ok();
    }
    if (st.ok()) st = write_outputs(**writer, *todo[i], outputs, out);
    if (!st.ok()) {
      (void)(*writer)->close();
      return fail(st);
    }
    if (options.progress) options.progress(i + 1, todo.size());
  }
  Status st = (*writer)->close();
  if (!st.ok()) return st;
  return static_cast<int64_t>(todo.size());
}

}  // namespace pmp::preprocess
