// pmp.Loader: the streaming training reader (datasets::Loader) as a Python iterator of batches,
// each a dict of NumPy arrays copied out of the loader's recycled batch buffers.
#include "pmp/datasets/loader.hpp"

#include <cstring>

#include "common.hpp"

namespace pmp::python {

namespace {

namespace fs = std::filesystem;
using datasets::Loader;

struct PyLoader {
  // Shared: a next() waiting without the GIL keeps the loader alive if another thread closes it.
  std::shared_ptr<Loader> loader;
  std::string meta_prefix;
  bool copy = true;
  bool done = false;

  const Loader& get() const {
    if (!loader) raise(StatusCode::kInvalidArgument, "loader is closed");
    return *loader;
  }
};

nlohmann::json json_argument(py::handle value, const char* what) {
  if (value.is_none()) return nlohmann::json::object();
  if (PyUnicode_Check(value.ptr())) {
    auto j = nlohmann::json::parse(value.cast<std::string>(), nullptr, /*allow_exceptions=*/false);
    if (j.is_discarded())
      raise(StatusCode::kInvalidArgument, std::string(what) + ": not valid JSON text");
    return j;
  }
  return from_python(value, what);
}

/// The batch as a dict: every tensor as a new array (copy) or as a view of the batch's storage
/// (kept alive by the arrays), plus the samples' episodes, steps, instructions and tasks under
/// "<prefix>episode", "<prefix>step", "<prefix>text", "<prefix>task".
py::dict to_dict(const datasets::Batch& batch, const std::string& prefix, bool copy) {
  py::dict d;
  if (!copy) {
    // One capsule holds a reference to the storage; every array's base is the capsule, so the
    // loader recycles the buffer once the last array is gone (its pool outlives nothing:
    // the storage's deleter frees the buffer if the loader was destroyed first).
    auto* keep = new std::shared_ptr<void>(batch.storage);
    py::capsule owner(keep, [](void* p) { delete static_cast<std::shared_ptr<void>*>(p); });
    for (const auto& [key, t] : batch.tensors) {
      std::vector<py::ssize_t> shape(t.shape.begin(), t.shape.end());
      d[py::str(key)] = py::array(to_numpy(t.dtype), shape, {}, t.data, owner);
    }
  } else {
    std::vector<std::pair<const datasets::Tensor*, py::array>> copies;
    for (const auto& [key, t] : batch.tensors) {
      std::vector<py::ssize_t> shape(t.shape.begin(), t.shape.end());
      py::array a(to_numpy(t.dtype), shape);
      d[py::str(key)] = a;
      copies.emplace_back(&t, a);
    }
    std::vector<void*> targets;
    for (auto& [t, a] : copies) targets.push_back(a.mutable_data());
    py::gil_scoped_release release;  // the copies are most of a batch's cost on this side
    for (size_t i = 0; i < copies.size(); ++i)
      std::memcpy(targets[i], copies[i].first->data, copies[i].first->bytes);
  }
  const auto b = py::ssize_t(batch.samples.size());
  py::array_t<int64_t> episode(b), step(b);
  for (py::ssize_t i = 0; i < b; ++i) {
    episode.mutable_data()[i] = batch.samples[size_t(i)].episode;
    step.mutable_data()[i] = batch.samples[size_t(i)].step;
  }
  d[py::str(prefix + "episode")] = episode;
  d[py::str(prefix + "step")] = step;
  d[py::str(prefix + "text")] = batch.text;
  d[py::str(prefix + "task")] = batch.task;
  return d;
}

}  // namespace

void init_loader(py::module_& m) {
  py::class_<PyLoader>(m, "Loader", R"doc(
The streaming training reader (datasets::Loader): worker threads read and decode chunks,
assemble samples (observation history, action chunks, pad masks, language, on-the-fly point
maps, augmentation, normalisation) and collate batches, delivered in the epoch's order
whatever the number of workers.

Loader(dataset, config=None, state=None, meta_prefix="", copy=True)

  dataset  the dataset directory
  config   the trainer's "loader" configuration (datasets::LoaderConfig::from_json): a dict or
           JSON text; absent fields keep their defaults (observations rgb/static,
           pointmap/static, rgb/gripper, pointmap/gripper, state; history 1; action chunk 10;
           batch_size 128; workers 2; shuffle "chunk_buffer"; seed 0; epochs 0 = endless;
           world_size 1, rank 0). Unknown fields are errors naming the field.
  state    a dict from state(): resumes after the last batch that state was taken at
  meta_prefix  prefix of the non-tensor keys of a batch (see below)
  copy     True: every array is a copy; False: the arrays are views of the loader's batch
           buffer (no copy), which the loader reuses only once every array of the batch is
           gone. Views save a memcpy per key; holding many batches costs a buffer each.

Iterating gives one dict per batch (B samples):
  "<key>"         the stream at the key's offsets, (B, steps, *step_shape); integer streams
                  keep their dtype (images stay uint8), float16/float64 streams and uint16
                  depth become float32 (metres for depth and point maps)
  "<key>_is_pad"  uint8 (B, steps): 1 where the step fell outside the episode
  "language_embedding", "language_is_pad"  when language is on and stored
  "episode", "step"  int64 (B,): each sample's episode index and anchor step
  "text", "task"     list of B str: each sample's instruction and task ("" without one)
Iteration ends after config["epochs"] epochs (never with epochs 0). Errors (a corrupt chunk)
raise pmp.CorruptDataError naming episode, stream and chunk; the loader stops then.
)doc")
      .def(py::init([](const fs::path& dataset, py::handle config, py::handle state,
                       std::string meta_prefix, bool copy) {
             auto cfg = check(datasets::LoaderConfig::from_json(json_argument(config, "config")));
             std::optional<datasets::Position> start;
             if (!state.is_none())
               start = check(datasets::Position::from_json(json_argument(state, "state")));
             Result<std::unique_ptr<Loader>> l = make_error(StatusCode::kInternal, "unset");
             {
               py::gil_scoped_release release;
               l = Loader::open(dataset, cfg, start);
             }
             PyLoader self{check(std::move(l)), std::move(meta_prefix), copy};
             for (const char* meta : {"episode", "step", "text", "task"})
               for (const auto& k : self.get().layout())
                 if (k.key == self.meta_prefix + meta ||
                     k.key + "_is_pad" == self.meta_prefix + meta)
                   raise(StatusCode::kInvalidArgument,
                         "key '" + k.key + "' collides with the batch's '" + self.meta_prefix +
                             meta + "': pass meta_prefix (e.g. '_')");
             return self;
           }),
           py::arg("dataset"), py::arg("config") = py::none(), py::arg("state") = py::none(),
           py::arg("meta_prefix") = "", py::arg("copy") = true)
      .def("__iter__", [](py::object self) { return self; })
      .def(
          "__next__",
          [](PyLoader& self) -> py::dict {
            if (self.done || !self.loader) throw py::stop_iteration();
            const std::shared_ptr<Loader> loader = self.loader;
            std::optional<datasets::Batch> batch;
            {
              py::gil_scoped_release release;
              batch = loader->next();  // LoaderError -> the pmp exception of its code
            }
            if (!batch) {
              self.done = true;
              throw py::stop_iteration();
            }
            return to_dict(*batch, self.meta_prefix, self.copy);
          },
          "The next batch (blocks until it is ready; the GIL is released while waiting).")
      .def(
          "state", [](const PyLoader& self) { return to_python(self.get().position().to_json()); },
          "The position after the last batch delivered: {'seed', 'epoch', 'sample_in_epoch'}. "
          "Loader(dataset, config, state=that) continues with the next batch. At a batch "
          "boundary every rank has the same state.")
      .def_property_readonly(
          "config", [](const PyLoader& self) { return to_python(self.get().config().to_json()); },
          "The full configuration in use (every field, as LoaderConfig::to_json writes it).")
      .def_property_readonly(
          "layout",
          [](const PyLoader& self) {
            py::list out;
            for (const auto& k : self.get().layout()) {
              py::dict d;
              d["key"] = k.key;
              d["dtype"] = to_numpy(k.dtype);
              d["offsets"] = k.offsets;
              d["step_shape"] = shape_tuple(k.step_shape);
              d["on_the_fly"] = k.on_the_fly;
              out.append(d);
            }
            return out;
          },
          "Each key of a batch: list of dicts with key, dtype (as delivered), offsets (steps "
          "relative to the sample's step), step_shape, on_the_fly (a point map computed from "
          "depth).")
      .def_property_readonly(
          "samples_per_epoch", [](const PyLoader& self) { return self.get().samples_per_epoch(); },
          "Samples of this rank per epoch.")
      .def_property_readonly(
          "total_samples", [](const PyLoader& self) { return self.get().total_samples(); },
          "Samples of all ranks per epoch.")
      .def_property_readonly(
          "batches_per_epoch", [](const PyLoader& self) { return self.get().batches_per_epoch(); },
          "Batches of this rank per epoch.")
      .def(
          "normalization",
          [](const PyLoader& self) { return to_python(self.get().normalization().to_json()); },
          "The normalisers applied to the batches: {key: {'mode', 'normalizer'}} (the JSON a "
          "training checkpoint stores).")
      .def(
          "unnormalize",
          [](const PyLoader& self, const std::string& key,
             py::array_t<float, py::array::c_style | py::array::forcecast> values) {
            const auto& n = self.get().normalization();
            py::array_t<float> out(
                std::vector<py::ssize_t>(values.shape(), values.shape() + values.ndim()));
            std::memcpy(out.mutable_data(), values.data(), size_t(values.size()) * sizeof(float));
            const size_t dims = n.dims(key);
            if (dims > 0 && size_t(values.size()) % dims != 0)
              raise(StatusCode::kInvalidArgument,
                    "key '" + key + "': " + std::to_string(values.size()) +
                        " values are not rows of " + std::to_string(dims));
            n.invert(key, std::span<float>(out.mutable_data(), size_t(out.size())));
            return out;
          },
          py::arg("key"), py::arg("values"),
          "Maps normalised values of `key` (e.g. predicted actions (..., A), float32) back to "
          "dataset units: the inverse of what the batches had applied. Keys without a "
          "normaliser come back unchanged.")
      .def(
          "stats",
          [](const PyLoader& self) {
            const auto s = self.get().stats();
            py::dict d;
            d["batches"] = s.batches;
            d["samples"] = s.samples;
            d["cache_hits"] = s.cache_hits;
            d["cache_misses"] = s.cache_misses;
            d["decoded_bytes"] = s.decoded_bytes;
            d["batch_bytes"] = s.batch_bytes;
            d["consumer_wait_s"] = s.consumer_wait_s;
            d["shuffle_window_chunks"] = s.shuffle_window_chunks;
            return d;
          },
          "Counters since the loader started: batches, samples, cache hits and misses, decoded "
          "bytes, batch bytes, seconds the consumer waited, chunks per shuffle window.")
      .def(
          "close",
          [](PyLoader& self) {
            std::shared_ptr<Loader> loader = std::move(self.loader);
            py::gil_scoped_release release;  // joins the worker threads (unless a next() of
            loader.reset();                  // another thread still holds it)
          },
          "Stops and joins the worker threads. Iteration ends.");
}

}  // namespace pmp::python
