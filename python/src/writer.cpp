// pmp.DatasetWriter's C++ half: the one writer of a dataset directory and its episode writers.
// python/pmp/_writer.py adds the context managers and the NumPy conversions (one step or many,
// dtype casts); the calls here take arrays already in the stream's dtype and layout.
#include <map>
#include <mutex>
#include <shared_mutex>

#include "common.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::python {

namespace {

namespace fs = std::filesystem;

/// Shared by a writer and its episode writers, so that an episode writer keeps the C++ writer
/// alive. Calls into the writer take `mutex` shared (the writer synchronises them itself);
/// reading its manifest(), which the writer does not synchronise, takes it exclusively.
struct WriterState {
  std::unique_ptr<formats::DatasetWriter> writer;
  fs::path path;
  std::shared_mutex mutex;
  bool closed = false;

  void check_open() const {
    if (closed)
      raise(StatusCode::kInvalidArgument, "dataset writer " + path.string() + " is closed");
  }
};

struct PyDatasetWriter {
  std::shared_ptr<WriterState> state;
};

struct PyEpisodeWriter {
  std::shared_ptr<WriterState> state;  // declared first: destroyed after `episode`
  std::unique_ptr<formats::EpisodeWriter> episode;
  std::string key;
  int64_t extends = -1;  ///< the episode index for extend_episode, else -1
  std::map<std::string, formats::StreamSpec> specs;
  std::map<std::string, int64_t> steps;  ///< steps appended per stream
  bool finished = false;

  std::string where() const {
    return "dataset writer " + state->path.string() + ": episode '" + key + "'";
  }
  formats::EpisodeWriter& get() {
    state->check_open();
    if (!episode)
      raise(StatusCode::kInvalidArgument,
            where() + (finished ? " is already finished" : " was abandoned"));
    return *episode;
  }
};

/// Runs `f` on the writer's manifest under the exclusive lock, with the GIL released while
/// waiting (a thread appending holds the lock shared and may need the GIL afterwards).
template <class F>
auto with_manifest(WriterState& state, F&& f) {
  state.check_open();
  py::gil_scoped_release release;
  std::unique_lock lock(state.mutex);
  return f(state.writer->manifest());
}

std::string shape_text(const std::vector<int64_t>& shape) {
  std::string s = "[";
  for (size_t i = 0; i < shape.size(); ++i) s += (i ? "," : "") + std::to_string(shape[i]);
  return s + "]";
}

PyEpisodeWriter begin(PyDatasetWriter& self, const std::string& key,
                      std::optional<std::vector<std::string>> streams, py::handle metadata) {
  WriterState& st = *self.state;
  st.check_open();
  PyEpisodeWriter ep;
  ep.state = self.state;
  ep.key = key;
  auto specs = with_manifest(st, [](const formats::Manifest& m) { return m.streams; });
  std::vector<std::string> names;
  if (streams) {
    names = *streams;
  } else {
    for (const auto& [name, _] : specs) names.push_back(name);
  }
  for (const auto& n : names) {
    auto it = specs.find(n);
    if (it == specs.end())
      raise(StatusCode::kInvalidArgument,
            ep.where() + ": stream '" + n + "' is not declared (declare_stream first)");
    ep.specs[n] = it->second;
    ep.steps[n] = 0;
  }
  nlohmann::json meta = nlohmann::json::object();
  if (!metadata.is_none()) meta = from_python(metadata, "metadata");
  if (!meta.is_object()) raise(StatusCode::kInvalidArgument, "metadata must be a dict");
  {
    std::shared_lock lock(st.mutex);
    ep.episode = check(st.writer->begin_episode(key, names));
  }
  ep.episode->set_metadata(std::move(meta));
  return ep;
}

void append(PyEpisodeWriter& self, const std::string& stream, const py::array& array) {
  formats::EpisodeWriter& w = self.get();
  auto it = self.specs.find(stream);
  if (it == self.specs.end()) {
    std::string names;
    for (const auto& [n, _] : self.specs) names += (names.empty() ? "" : ", ") + n;
    raise(StatusCode::kInvalidArgument, self.where() + ", stream '" + stream +
                                            "': not one of the streams this episode was begun "
                                            "with (" +
                                            names + ")");
  }
  const formats::StreamSpec& spec = it->second;
  const std::string what = self.where() + ", stream '" + stream + "'";
  if (dtype_from_python(array.dtype()) != spec.dtype)
    raise(StatusCode::kInvalidArgument, what + ": dtype " + std::string(py::str(array.dtype())) +
                                            ", the stream is " +
                                            std::string(formats::dtype_name(spec.dtype)));
  bool shape_ok = size_t(array.ndim()) == spec.shape.size() + 1;
  for (size_t i = 0; shape_ok && i < spec.shape.size(); ++i)
    shape_ok = array.shape(py::ssize_t(i + 1)) == spec.shape[i];
  if (!shape_ok) {
    std::vector<int64_t> got(array.shape(), array.shape() + array.ndim());
    raise(StatusCode::kInvalidArgument, what + ": array of shape " + shape_text(got) +
                                            ", expected [steps]+" + shape_text(spec.shape));
  }
  if (!(array.flags() & py::array::c_style))
    raise(StatusCode::kInvalidArgument, what + ": array is not C-contiguous");
  const int64_t steps = array.shape(0);
  const void* data = array.data();
  const auto bytes = size_t(array.nbytes());
  Status s;
  {
    // Compression runs here, in the calling thread: several Python threads writing episodes
    // of one writer compress in parallel.
    py::gil_scoped_release release;
    std::shared_lock lock(self.state->mutex);
    s = w.append(stream, data, bytes);
  }
  check(s);
  self.steps[stream] += steps;
}

std::vector<formats::LanguageSegment> segments_from(py::handle segments) {
  std::vector<formats::LanguageSegment> out;
  for (auto s : segments) out.push_back(s.cast<formats::LanguageSegment>());
  return out;
}

}  // namespace

void init_writer(py::module_& m) {
  py::class_<PyDatasetWriter>(m, "DatasetWriter", R"doc(
The one writer of a dataset directory (the C++ formats::DatasetWriter). Creates the dataset
if absent, or opens it to add episodes (a re-run job skips the keys has_episode() reports).

DatasetWriter(path, chunk_bytes=8 MiB, data_file_bytes=1 GiB, commit_every_episodes=1,
              commit_every_seconds=0, keep_versions=16, writer="pmp python")

  chunk_bytes            target raw bytes per chunk (all streams of an episode together)
  data_file_bytes        a new data file starts past this size
  commit_every_episodes  commit after this many finished episodes
  commit_every_seconds   also commit once this many seconds passed since the last (0: off)
  keep_versions          at least this many newest versions stay openable
  writer                 the program name recorded in each commit

Commits are atomic: a crash leaves the dataset readable at its last commit. Holds the
dataset's LOCK until close() (pmp.BusyError if another writer holds it).
)doc")
      .def(py::init([](const fs::path& path, uint64_t chunk_bytes, uint64_t data_file_bytes,
                       int commit_every_episodes, double commit_every_seconds, int keep_versions,
                       std::string writer) {
             formats::WriterOptions o;
             o.chunk_bytes = chunk_bytes;
             o.data_file_bytes = data_file_bytes;
             o.commit_every_episodes = commit_every_episodes;
             o.commit_every_seconds = commit_every_seconds;
             o.keep_versions = keep_versions;
             o.writer = std::move(writer);
             auto state = std::make_shared<WriterState>();
             state->path = path;
             Result<std::unique_ptr<formats::DatasetWriter>> w =
                 make_error(StatusCode::kInternal, "unset");
             {
               py::gil_scoped_release release;
               w = formats::DatasetWriter::open(path, o);
             }
             state->writer = check(std::move(w));
             return PyDatasetWriter{state};
           }),
           py::arg("path"), py::arg("chunk_bytes") = uint64_t(8) << 20,
           py::arg("data_file_bytes") = uint64_t(1) << 30, py::arg("commit_every_episodes") = 1,
           py::arg("commit_every_seconds") = 0.0, py::arg("keep_versions") = 16,
           py::arg("writer") = "pmp python")
      .def_property_readonly(
          "path", [](const PyDatasetWriter& self) { return self.state->path; },
          "The dataset directory (pathlib.Path).")
      .def_property_readonly(
          "closed", [](const PyDatasetWriter& self) { return self.state->closed; },
          "True after close().")
      .def(
          "declare_stream",
          [](PyDatasetWriter& self, const std::string& name, py::handle dtype,
             std::vector<int64_t> shape, const std::string& codec, int level,
             const std::string& filter, py::handle attrs) {
            WriterState& st = *self.state;
            st.check_open();
            formats::StreamSpec spec;
            spec.name = name;
            spec.dtype = dtype_from_python(dtype);
            spec.shape = std::move(shape);
            const auto c = formats::codec_from_name(codec);
            if (!c)
              raise(StatusCode::kInvalidArgument, "stream '" + name + "': unknown codec '" + codec +
                                                      "' (none, zstd, lz4, png, jpeg)");
            spec.codec = *c;
            spec.level = level;
            const auto f = formats::filter_from_name(filter);
            if (!f)
              raise(StatusCode::kInvalidArgument, "stream '" + name + "': unknown filter '" +
                                                      filter +
                                                      "' (none, shuffle, delta, delta+shuffle)");
            spec.filter = *f;
            if (!attrs.is_none()) spec.attrs = from_python(attrs, "stream '" + name + "' attrs");
            if (!spec.attrs.is_object())
              raise(StatusCode::kInvalidArgument, "stream '" + name + "': attrs must be a dict");
            Status s;
            {
              py::gil_scoped_release release;
              std::shared_lock lock(st.mutex);
              s = st.writer->declare_stream(spec);
            }
            check(s);
            return with_manifest(st,
                                 [&](const formats::Manifest& m) { return m.streams.at(name); });
          },
          py::arg("name"), py::arg("dtype"), py::arg("shape") = std::vector<int64_t>{},
          py::arg("codec") = "zstd", py::arg("level") = 3, py::arg("filter") = "none",
          py::arg("attrs") = py::none(), R"doc(
Declares a stream, or checks that an existing declaration matches in dtype and shape.

  name    a path of letters, digits, _ - . / (SPEC.md fixes the types of rgb/<cam> uint8
          [H,W,3], depth/<cam> float32 or uint16 [H,W], pointmap/<cam> float32/float16 [H,W,3],
          extrinsics/<cam> [4,4], actions float32 [A], state float32 [S], timestamp int64 [])
  dtype   anything numpy.dtype() accepts: np.float32, "uint8", ...
  shape   per-step shape, e.g. (96, 96, 3); () for a scalar per step
  codec   "zstd" (default), "lz4", "none", "png" (uint8 [H,W], [H,W,1|3|4]; uint16 [H,W]),
          "jpeg" (lossy; uint8 [H,W], [H,W,1|3])
  level   zstd level 1..19 or JPEG quality 1..100
  filter  "none", "shuffle" (floats compress better), "delta", "delta+shuffle" (counters)
  attrs   dict, e.g. {"depth_scale": 0.001} for uint16 depth in millimetres

Returns the StreamInfo as declared. ValueError for a declaration the format refuses.
)doc")
      .def_property_readonly(
          "streams",
          [](PyDatasetWriter& self) {
            return with_manifest(*self.state, [](const formats::Manifest& m) { return m.streams; });
          },
          "Declared streams: dict name -> StreamInfo.")
      .def_property_readonly(
          "num_episodes",
          [](PyDatasetWriter& self) {
            return with_manifest(
                *self.state, [](const formats::Manifest& m) { return int64_t(m.episodes.size()); });
          },
          "Episodes committed or finished (the next episode's index).")
      .def(
          "has_episode",
          [](PyDatasetWriter& self, const std::string& key) {
            self.state->check_open();
            return self.state->writer->has_episode(key);
          },
          py::arg("key"),
          "True if an episode with this key is committed or finished: a resumed job skips it.")
      .def_property_readonly(
          "attrs",
          [](PyDatasetWriter& self) {
            return to_python(
                with_manifest(*self.state, [](const formats::Manifest& m) { return m.attrs; }));
          },
          "Dataset-level metadata as it will be committed next (dict).")
      .def(
          "set_attrs",
          [](PyDatasetWriter& self, py::handle attrs) {
            self.state->check_open();
            auto j = from_python(attrs, "attrs");
            if (!j.is_object()) raise(StatusCode::kInvalidArgument, "attrs must be a dict");
            py::gil_scoped_release release;
            std::shared_lock lock(self.state->mutex);
            self.state->writer->set_attrs(std::move(j));
          },
          py::arg("attrs"),
          "Replaces the dataset-level metadata (a dict of JSON values), committed with the next "
          "commit.")
      .def("_begin_episode", &begin, py::arg("key"), py::arg("streams") = py::none(),
           py::arg("metadata") = py::none())
      .def(
          "_extend_episode",
          [](PyDatasetWriter& self, py::handle episode, std::vector<std::string> streams) {
            WriterState& st = *self.state;
            st.check_open();
            PyEpisodeWriter ep;
            ep.state = self.state;
            int64_t index = -1;
            if (PyUnicode_Check(episode.ptr())) {
              const auto key = episode.cast<std::string>();
              index = with_manifest(st, [&](const formats::Manifest& m) {
                const formats::EpisodeInfo* e = m.find_episode(key);
                return e ? e->index : int64_t(-1);
              });
              if (index < 0)
                raise(StatusCode::kNotFound,
                      "dataset writer " + st.path.string() + ": no episode with key '" + key + "'");
            } else {
              index = episode.cast<int64_t>();
            }
            auto info = with_manifest(st, [&](const formats::Manifest& m) {
              std::pair<std::string, std::map<std::string, formats::StreamSpec>> r;
              if (index >= 0 && size_t(index) < m.episodes.size())
                r.first = std::string(m.episodes.key(size_t(index)));
              r.second = m.streams;
              return r;
            });
            {
              std::shared_lock lock(st.mutex);
              ep.episode = check(st.writer->extend_episode(index, streams));
            }
            ep.key = info.first;
            ep.extends = index;
            for (const auto& n : streams) {
              ep.specs[n] = info.second.at(n);
              ep.steps[n] = 0;
            }
            return ep;
          },
          py::arg("episode"), py::arg("streams"))
      .def(
          "commit",
          [](PyDatasetWriter& self) {
            self.state->check_open();
            Status s;
            {
              py::gil_scoped_release release;
              std::shared_lock lock(self.state->mutex);
              s = self.state->writer->commit();
            }
            check(s);
          },
          "Commits every episode finished since the last commit as a new version (fsyncs data, "
          "then publishes the log record atomically). No-op if nothing changed.")
      .def(
          "close",
          [](PyDatasetWriter& self) {
            WriterState& st = *self.state;
            if (st.closed) return;
            Status s;
            {
              py::gil_scoped_release release;
              std::unique_lock lock(st.mutex);
              s = st.writer->close();
              st.closed = true;
            }
            check(s);
          },
          "Commits what is finished and releases the LOCK. Episodes still open are abandoned. "
          "Calling it again does nothing.");

  py::class_<PyEpisodeWriter>(m, "EpisodeWriter", R"doc(
Writes the streams of one episode (DatasetWriter.episode() or .extend_episode() makes one).
Streams are appended in step order, any number of steps per call; chunks are compressed in
the calling thread as soon as every stream reached them, so memory stays about one chunk.
finish() hands the episode to the writer for its next commit; an episode writer dropped
without finish() is abandoned (nothing of it is committed).
)doc")
      .def_readonly("key", &PyEpisodeWriter::key, "The episode's key.")
      .def_property_readonly(
          "extends",
          [](const PyEpisodeWriter& self) -> std::optional<int64_t> {
            if (self.extends < 0) return std::nullopt;
            return self.extends;
          },
          "The index of the episode this writer adds streams to, or None for a new episode.")
      .def_property_readonly(
          "streams", [](const PyEpisodeWriter& self) { return self.specs; },
          "The streams this episode writes: dict name -> StreamInfo.")
      .def_readonly("steps", &PyEpisodeWriter::steps,
                    "Steps appended so far, per stream (dict name -> int).")
      .def_readonly("finished", &PyEpisodeWriter::finished, "True after finish().")
      .def("_append", &append, py::arg("stream"), py::arg("array"))
      .def(
          "set_metadata",
          [](PyEpisodeWriter& self, py::handle metadata) {
            auto& w = self.get();
            if (self.extends >= 0)
              raise(StatusCode::kInvalidArgument,
                    self.where() + ": metadata is set by the episode's first writer only");
            auto j = from_python(metadata, "metadata");
            if (!j.is_object()) raise(StatusCode::kInvalidArgument, "metadata must be a dict");
            w.set_metadata(std::move(j));
          },
          py::arg("metadata"),
          "Replaces the episode's metadata (a dict of JSON values: source, robot, success, ...).")
      .def(
          "set_language",
          [](PyEpisodeWriter& self, py::handle segments) {
            auto& w = self.get();
            if (self.extends >= 0)
              raise(StatusCode::kInvalidArgument,
                    self.where() + ": language is set by the episode's first writer only");
            w.set_language(segments_from(segments));
          },
          py::arg("segments"),
          "Sets the episode's language annotations (list of LanguageSegment; their [start, end) "
          "must lie inside the episode when it finishes).")
      .def(
          "set_camera",
          [](PyEpisodeWriter& self, const std::string& name, const formats::Intrinsics& k) {
            self.get().set_camera(name, k);
          },
          py::arg("name"), py::arg("intrinsics"),
          "Records the intrinsics (pmp.Intrinsics, pixels) of camera `name` for this episode.")
      .def(
          "finish",
          [](PyEpisodeWriter& self) {
            auto& w = self.get();
            Status s;
            {
              py::gil_scoped_release release;
              std::shared_lock lock(self.state->mutex);
              s = w.finish();
            }
            check(s);
            self.finished = true;
            self.episode.reset();
          },
          "Flushes the last chunk and hands the episode to the writer, which commits it per its "
          "commit_every_* options (by default at once). ValueError if the streams hold different "
          "step counts.")
      .def(
          "abandon",
          [](PyEpisodeWriter& self) {
            if (!self.finished) self.episode.reset();
          },
          "Drops the episode without committing anything of it (its key can be begun again).");
}

}  // namespace pmp::python
