// pmp.Dataset's C++ half: opening a committed version, its declarations and episodes, reads
// into NumPy arrays (the GIL released while blocks are read and decoded), verification,
// summary and identity. python/pmp/_dataset.py adds the episode and slice views.
#include "pmp/formats/dataset.hpp"

#include <stdexcept>

#include "common.hpp"
#include "pmp/formats/identity.hpp"
#include "pmp/formats/summary.hpp"

namespace pmp::python {

namespace {

namespace fs = std::filesystem;
using formats::Dataset;

/// The Python object: a shared handle, so that a read in progress (GIL released) keeps the
/// dataset alive if another thread closes it.
struct PyDataset {
  std::shared_ptr<const Dataset> ds;

  std::shared_ptr<const Dataset> get() const {
    if (!ds) raise(StatusCode::kInvalidArgument, "dataset is closed");
    return ds;
  }
};

std::string dataset_name(const Dataset& ds) { return "dataset " + ds.path().string(); }

/// Episode index from an index (negative counts from the end) or a key.
int64_t resolve_episode(const Dataset& ds, py::handle episode) {
  const auto n = int64_t(ds.episodes().size());
  if (PyUnicode_Check(episode.ptr())) {
    const auto key = episode.cast<std::string>();
    const formats::EpisodeInfo* e = ds.episodes().find(key);
    if (!e) raise(StatusCode::kNotFound, dataset_name(ds) + ": no episode with key '" + key + "'");
    return e->index;
  }
  if (PyBool_Check(episode.ptr()) || !PyIndex_Check(episode.ptr()))
    raise(StatusCode::kInvalidArgument,
          "episode must be an index (int) or a key (str), got " + std::string(py::repr(episode)));
  auto as_int = py::reinterpret_steal<py::object>(PyNumber_Index(episode.ptr()));
  if (!as_int) throw py::error_already_set();
  const auto i = as_int.cast<int64_t>();
  const int64_t index = i < 0 ? i + n : i;
  if (index < 0 || index >= n)
    raise(StatusCode::kNotFound, dataset_name(ds) + ": episode " + std::to_string(i) +
                                     " does not exist (" + std::to_string(n) + " episodes)");
  return index;
}

/// The decoded episode. A checkpoint row that cannot be decoded (its CRC passed, so this
/// means a bug or a broken writer) becomes CorruptDataError instead of a RuntimeError.
const formats::EpisodeInfo& episode_at(const Dataset& ds, int64_t index) {
  try {
    return ds.episodes()[size_t(index)];
  } catch (const std::exception& e) {
    raise(StatusCode::kCorrupt, dataset_name(ds) + ": " + e.what());
  }
}

std::string stream_list(const Dataset& ds) {
  std::string names;
  for (const auto& [name, _] : ds.manifest().streams) names += (names.empty() ? "" : ", ") + name;
  return names.empty() ? "none" : names;
}

py::array read(const PyDataset& self, py::handle episode, const std::string& stream, int64_t start,
               std::optional<int64_t> stop) {
  const auto ds = self.get();
  const int64_t e = resolve_episode(*ds, episode);
  const formats::StreamSpec* spec = ds->stream(stream);
  if (!spec)
    raise(StatusCode::kNotFound,
          dataset_name(*ds) + ": no stream '" + stream + "' (streams: " + stream_list(*ds) + ")");
  const formats::EpisodeInfo& info = episode_at(*ds, e);
  if (!info.has_stream(stream))
    raise(StatusCode::kNotFound,
          formats::episode_context(*ds, info) + " has no stream '" + stream + "'");
  const int64_t steps = info.num_steps;
  // Negative bounds count from the end, as in a slice; out of range is an error, not clamped.
  const int64_t begin = start < 0 ? start + steps : start;
  const int64_t end = !stop ? steps : (*stop < 0 ? *stop + steps : *stop);
  if (begin < 0 || end < begin || end > steps)
    raise(StatusCode::kInvalidArgument, formats::episode_context(*ds, info) + ", stream '" +
                                            stream + "': steps [" + std::to_string(start) + ", " +
                                            (stop ? std::to_string(*stop) : "end") +
                                            ") outside [0, " + std::to_string(steps) + ")");
  std::vector<py::ssize_t> shape{py::ssize_t(end - begin)};
  for (int64_t d : spec->shape) shape.push_back(py::ssize_t(d));
  py::array out(to_numpy(spec->dtype), shape);
  void* data = out.mutable_data();
  const auto bytes = size_t(out.nbytes());
  Status s;
  {
    py::gil_scoped_release release;  // reading and decoding touch no Python object
    s = ds->read(e, stream, begin, end, data, bytes);
  }
  check(s);
  return out;
}

}  // namespace

void init_dataset(py::module_& m) {
  py::class_<PyDataset>(m, "Dataset", R"doc(
A committed version of a pmp dataset, opened read-only (the C++ formats::Dataset).

Dataset(path, version=None, cache_bytes=64 MiB)

  path         the dataset directory (str or os.PathLike)
  version      the committed version to open (see .versions); None: the latest
  cache_bytes  bytes of decoded blocks kept for reads that cover part of a block; 0: none

Any number of threads may read at once; reads release the GIL while blocks are read, checked
and decoded. A writer may commit newer versions meanwhile: this object keeps reading the
version it opened. Raises pmp.NotFoundError for a missing dataset or version,
pmp.CorruptDataError for an index that fails its checksum, pmp.FormatError for one written by
a newer pmp.
)doc")
      .def(py::init([](const fs::path& path, std::optional<int64_t> version, size_t cache_bytes) {
             formats::OpenOptions options;
             options.version = version.value_or(-1);
             options.cache_bytes = cache_bytes;
             Result<std::shared_ptr<Dataset>> ds = make_error(StatusCode::kInternal, "unset");
             {
               py::gil_scoped_release release;
               ds = Dataset::open(path, options);
             }
             if (!ds.ok()) throw StatusError{ds.status(), formats::list_versions(path).empty()};
             return PyDataset{std::move(ds).value()};
           }),
           py::arg("path"), py::arg("version") = py::none(), py::arg("cache_bytes") = 64u << 20)
      .def_property_readonly(
          "path", [](const PyDataset& self) { return self.get()->path(); },
          "The dataset directory as it was opened (pathlib.Path).")
      .def_property_readonly(
          "version", [](const PyDataset& self) { return self.get()->version(); },
          "The committed version this object reads (1 for the first commit).")
      .def_property_readonly(
          "format_version",
          [](const PyDataset& self) { return self.get()->manifest().format_version; },
          "Format of the version's index: 1 (one JSON manifest per version) or 2 (log + "
          "checkpoints).")
      .def_property_readonly(
          "created_utc", [](const PyDataset& self) { return self.get()->manifest().created_utc; },
          "ISO 8601 time of the version's commit.")
      .def_property_readonly(
          "writer", [](const PyDataset& self) { return self.get()->manifest().writer; },
          "The program that committed the version, e.g. 'pmp generate synthetic'.")
      .def_property_readonly(
          "versions",
          [](const PyDataset& self) { return formats::list_versions(self.get()->path()); },
          "The committed versions on disk that can be opened, ascending (list of int; read "
          "from the directory now, so it includes versions committed after this open).")
      .def_property_readonly(
          "num_episodes",
          [](const PyDataset& self) { return int64_t(self.get()->episodes().size()); },
          "Episodes in this version (also len(ds)).")
      .def_property_readonly(
          "total_steps", [](const PyDataset& self) { return self.get()->total_steps(); },
          "Steps over all episodes.")
      .def_property_readonly(
          "attrs", [](const PyDataset& self) { return to_python(self.get()->manifest().attrs); },
          "Dataset-level metadata (dict; e.g. 'normalizers' written by `pmp preprocess stats`).")
      .def_property_readonly(
          "streams",
          [](const PyDataset& self) {
            py::dict d;
            for (const auto& [name, spec] : self.get()->manifest().streams) d[py::str(name)] = spec;
            return d;
          },
          "Every declared stream: dict name -> StreamInfo (dtype as numpy.dtype, per-step shape, "
          "codec, filter, attrs), in name order.")
      .def(
          "stream",
          [](const PyDataset& self, const std::string& name) {
            const auto ds = self.get();
            const formats::StreamSpec* spec = ds->stream(name);
            if (!spec)
              raise(StatusCode::kNotFound, dataset_name(*ds) + ": no stream '" + name +
                                               "' (streams: " + stream_list(*ds) + ")");
            return *spec;
          },
          py::arg("name"),
          "The StreamInfo of one stream; pmp.NotFoundError (a KeyError) if it is not declared.")
      .def_property_readonly(
          "cameras", [](const PyDataset& self) { return self.get()->cameras(); },
          "Camera names: those with intrinsics in any episode and those of '<kind>/<camera>' "
          "streams (list of str).")
      .def(
          "episode_index",
          [](const PyDataset& self, py::handle episode) {
            return resolve_episode(*self.get(), episode);
          },
          py::arg("episode"),
          "The index of an episode given by index (negative counts from the end) or key; "
          "pmp.NotFoundError (a KeyError) if there is none.")
      .def(
          "_episode_key",
          [](const PyDataset& self, int64_t i) {
            const auto ds = self.get();
            return std::string(ds->episodes().key(size_t(resolve_episode(*ds, py::int_(i)))));
          },
          py::arg("index"))
      .def(
          "_episode_num_steps",
          [](const PyDataset& self, int64_t i) {
            const auto ds = self.get();
            return ds->episodes().num_steps(size_t(resolve_episode(*ds, py::int_(i))));
          },
          py::arg("index"))
      .def(
          "_episode_metadata",
          [](const PyDataset& self, int64_t i) {
            const auto ds = self.get();
            return to_python(episode_at(*ds, resolve_episode(*ds, py::int_(i))).metadata);
          },
          py::arg("index"))
      .def(
          "_episode_cameras",
          [](const PyDataset& self, int64_t i) {
            const auto ds = self.get();
            return episode_at(*ds, resolve_episode(*ds, py::int_(i))).cameras;
          },
          py::arg("index"))
      .def(
          "_episode_language",
          [](const PyDataset& self, int64_t i) {
            const auto ds = self.get();
            return episode_at(*ds, resolve_episode(*ds, py::int_(i))).language;
          },
          py::arg("index"))
      .def(
          "_episode_streams",
          [](const PyDataset& self, int64_t i) {
            const auto ds = self.get();
            std::vector<std::string> names;
            for (const auto& [name, _] : episode_at(*ds, resolve_episode(*ds, py::int_(i))).blocks)
              names.push_back(name);
            return names;
          },
          py::arg("index"))
      .def("read", &read, py::arg("episode"), py::arg("stream"), py::arg("start") = 0,
           py::arg("stop") = py::none(), R"doc(
Reads steps [start, stop) of one stream of one episode into a new NumPy array.

  episode  index (int; negative counts from the end) or key (str)
  stream   stream name, e.g. "depth/static"
  start, stop  steps; negative values count from the end; stop=None: the episode's end

Returns an array of shape (stop - start, *stream.shape) and the stream's dtype (float16
streams as numpy.float16; uint16 depth as stored, in units of attrs['depth_scale'] metres).
Only the blocks holding the range are read; each is checked against its CRC32C first.
Raises pmp.NotFoundError (a KeyError) for a missing episode or stream, ValueError
(pmp.InvalidArgumentError) for a range outside the episode, pmp.CorruptDataError naming the
episode, stream, chunk, data file and offset for bytes that fail their checksum or decoding.
The GIL is released while reading.
)doc")
      .def(
          "verify",
          [](const PyDataset& self) {
            const auto ds = self.get();
            std::vector<std::string> problems;
            {
              py::gil_scoped_release release;
              ds->verify([&](const std::string& p) { problems.push_back(p); });
            }
            return problems;
          },
          R"doc(
Reads, checksums and decodes every block of this version (as `pmp verify` does for it).
Returns the problems found as a list of messages naming episode, stream, chunk and file;
an empty list means every block is intact. The GIL is released meanwhile.
)doc")
      .def(
          "verify_index",
          [](const PyDataset& self) {
            const auto ds = self.get();
            std::vector<std::string> problems;
            {
              py::gil_scoped_release release;
              formats::verify_index(ds->path(),
                                    [&](const std::string& p) { problems.push_back(p); });
            }
            return problems;
          },
          "Checks every index file on disk (manifests, log records, checkpoints, including those "
          "this open did not read). Returns the problems found (list of str).")
      .def(
          "inspect",
          [](const PyDataset& self, int64_t offset, int64_t limit, int64_t summary_episodes) {
            const auto ds = self.get();
            formats::SummaryOptions options;
            options.offset = offset;
            options.limit = limit;
            options.summary_episodes = summary_episodes;
            Result<formats::DatasetSummary> summary = make_error(StatusCode::kInternal, "unset");
            {
              py::gil_scoped_release release;
              summary = formats::summarize(*ds, options);
            }
            return to_python(formats::to_json(check(std::move(summary))));
          },
          py::arg("offset") = 0, py::arg("limit") = 0, py::arg("summary_episodes") = 10000,
          R"doc(
What this version holds, as the dict `pmp inspect --json` prints (formats::summarize):
path, version, versions, storage, attrs, streams (stored and raw bytes, ratio), cameras and
their intrinsics, language, a page of episodes and per-channel statistics (count, mean, std,
min, max, p01/p50/p99). Reads the index only, no data block.

  offset, limit     the page of episodes listed: [offset, offset + limit); limit 0: all of them
                    from offset on (as `pmp inspect --json`)
  summary_episodes  cameras and language cover an even sample of this many episodes; 0: all
)doc")
      .def(
          "identity",
          [](const PyDataset& self) {
            return to_python(formats::to_json(formats::dataset_identity(*self.get())));
          },
          "The identity of this version, as a training checkpoint records it: dict with path, "
          "uuid, version, fingerprint (FNV-1a over declarations, keys, lengths and block "
          "checksums), episodes, steps, source, attrs_ingest.")
      .def(
          "close", [](PyDataset& self) { self.ds.reset(); },
          "Releases the dataset's files and memory maps (reads in progress finish first). Later "
          "calls raise ValueError.")
      .def_property_readonly(
          "closed", [](const PyDataset& self) { return !self.ds; }, "True after close().");
}

}  // namespace pmp::python
