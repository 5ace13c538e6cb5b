// The `_pmp_policy` extension module: a trained policy from a checkpoint, asked with NumPy
// observations (evaluate::PolicyRunner, the code `pmp serve` and `pmp eval` run). A module of
// its own because it links LibTorch: `import pmp` stays light, and only pmp.Policy loads it.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "common.hpp"
#include "pmp/evaluate/policy_eval.hpp"

namespace py = pybind11;

namespace pmp::python {
namespace {
using evaluate::ArrayView;

/// The pmp element type of a NumPy array's dtype (formats::dtype_from_name, as the writer
/// maps them); an error naming `what` for one pmp does not read.
formats::DType dtype_of(const py::array& a, const std::string& what) {
  const std::string name = py::str(a.dtype().attr("name"));
  const auto dtype = formats::dtype_from_name(name);
  if (!dtype) throw std::invalid_argument(what + ": unsupported dtype " + name);
  return *dtype;
}

/// One act() call's inputs: the C-contiguous arrays it views, kept alive for the call.
class ObservationArrays {
 public:
  ArrayView view(py::handle value, const std::string& what) {
    py::array a = py::array::ensure(value, py::array::c_style);
    if (!a) throw std::invalid_argument(what + ": expected an array");
    ArrayView v;
    v.dtype = dtype_of(a, what);
    for (py::ssize_t i = 0; i < a.ndim(); ++i) v.shape.push_back(int64_t(a.shape(i)));
    v.data = a.data();
    kept_.push_back(std::move(a));
    return v;
  }

 private:
  std::vector<py::array> kept_;
};

/// A pmp.Intrinsics (pmp.Policy.act turns dicts of its fields into one before the call).
formats::Intrinsics intrinsics_of(py::handle value, const std::string& what) {
  try {
    return value.cast<formats::Intrinsics>();
  } catch (const py::cast_error&) {
    throw std::invalid_argument(what + ": expected a pmp.Intrinsics");
  }
}

Pose pose_of(py::handle value, const std::string& what) {
  const auto a = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(value);
  if (!a || a.ndim() != 2 || a.shape(0) != 4 || a.shape(1) != 4)
    throw std::invalid_argument(what + ": expected a (4, 4) array");
  Pose p;
  std::copy(a.data(), a.data() + 16, p.begin());
  return p;
}

/// The observation dict as a RawObservation viewing arrays held by `arrays`.
evaluate::RawObservation raw_observation(const py::dict& obs, ObservationArrays& arrays) {
  static const std::vector<std::string> known = {"cameras", "state", "instruction",
                                                 "language_embedding", "extra"};
  for (const auto& [key, _] : obs) {
    const auto k = py::str(key).cast<std::string>();
    if (std::find(known.begin(), known.end(), k) == known.end())
      throw std::invalid_argument(
          "observation: unknown key '" + k +
          "' (known: cameras, state, instruction, language_embedding, extra)");
  }
  evaluate::RawObservation raw;
  if (obs.contains("cameras")) {
    for (const auto& [name_obj, cam_obj] : obs["cameras"].cast<py::dict>()) {
      const std::string name = py::str(name_obj).cast<std::string>();
      const std::string at = "observation: camera '" + name + "'";
      const py::dict cam = cam_obj.cast<py::dict>();
      evaluate::CameraObservation c;
      if (cam.contains("rgb")) c.rgb = arrays.view(cam["rgb"], at + ": rgb");
      if (cam.contains("depth")) c.depth = arrays.view(cam["depth"], at + ": depth");
      if (cam.contains("depth_scale")) c.depth_scale = cam["depth_scale"].cast<float>();
      if (cam.contains("pointmap")) c.pointmap = arrays.view(cam["pointmap"], at + ": pointmap");
      if (cam.contains("intrinsics"))
        c.intrinsics = intrinsics_of(cam["intrinsics"], at + ": intrinsics");
      if (cam.contains("camera_to_world"))
        c.camera_to_world = pose_of(cam["camera_to_world"], at + ": camera_to_world");
      raw.cameras[name] = c;
    }
  }
  if (obs.contains("state")) raw.state = arrays.view(obs["state"], "observation: state");
  if (obs.contains("instruction")) raw.instruction = obs["instruction"].cast<std::string>();
  if (obs.contains("language_embedding"))
    raw.language_embedding =
        arrays.view(obs["language_embedding"], "observation: language_embedding");
  if (obs.contains("extra"))
    for (const auto& [key, value] : obs["extra"].cast<py::dict>()) {
      const std::string k = py::str(key).cast<std::string>();
      raw.extra[k] = arrays.view(value, "observation: extra '" + k + "'");
    }
  return raw;
}

evaluate::RunnerOptions runner_options(const py::dict& o) {
  evaluate::RunnerOptions r;
  for (const auto& [key, value] : o) {
    const std::string k = py::str(key).cast<std::string>();
    if (k == "sampling_steps")
      r.sampling_steps = value.cast<int>();
    else if (k == "samples")
      r.samples = value.cast<int>();
    else if (k == "sample_reduce") {
      const auto s = value.cast<std::string>();
      if (s != "medoid" && s != "mean")
        throw std::invalid_argument("sample_reduce: expected 'medoid' or 'mean', got '" + s + "'");
      r.sample_reduce = s == "medoid" ? evaluate::RunnerOptions::SampleReduce::kMedoid
                                      : evaluate::RunnerOptions::SampleReduce::kMean;
    } else if (k == "medoid_neighbours")
      r.medoid_neighbours = value.cast<int>();
    else if (k == "temperature")
      r.temperature = value.cast<double>();
    else if (k == "check_image_size")
      r.check_image_size = value.cast<bool>();
    else if (k == "unknown_instruction_as_none")
      r.unknown_instruction_as_none = value.cast<bool>();
    else
      throw std::invalid_argument("Policy: unknown option '" + k + "'");
  }
  if (r.samples < 1) throw std::invalid_argument("samples: expected >= 1");
  if (r.medoid_neighbours < 1) throw std::invalid_argument("medoid_neighbours: expected >= 1");
  return r;
}

/// Sets the Python error to pmp.<cls>(message) with `.code` as the package's own errors have.
void raise_pmp_error(const char* cls, const char* code, const char* message) {
  const py::object type = py::module_::import("pmp._pmp").attr(cls);
  py::object error = type(message);
  error.attr("code") = code;
  PyErr_SetObject(type.ptr(), error.ptr());
}

/// One loaded checkpoint (PolicyRunner is thread-safe: the model runs one call at a time).
struct LoadedPolicy {
  evaluate::PolicyReplicas replicas;
  evaluate::PolicyRunner& runner() { return *replicas.runners[0]; }
};

}  // namespace
}  // namespace pmp::python

using namespace pmp;
using namespace pmp::python;

PYBIND11_MODULE(_pmp_policy, m) {
  m.doc() = "pmp policies from checkpoints (LibTorch); use pmp.Policy.";
  // The package's exception classes (pmp._pmp): a bad observation or option is a
  // pmp.InvalidArgumentError (also a ValueError), a checkpoint that cannot be used a pmp.Error.
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const std::invalid_argument& e) {
      raise_pmp_error("InvalidArgumentError", "invalid argument", e.what());
    } catch (const std::runtime_error& e) {
      raise_pmp_error("Error", "failed", e.what());
    }
  });
  py::class_<LoadedPolicy, std::shared_ptr<LoadedPolicy>>(m, "Runner")
      .def(py::init([](const std::string& checkpoint, const py::dict& options) {
             const evaluate::RunnerOptions o = runner_options(options);
             py::gil_scoped_release release;
             return std::make_shared<LoadedPolicy>(
                 LoadedPolicy{evaluate::load_policy_replicas(checkpoint, 1, o)});
           }),
           py::arg("checkpoint"), py::arg("options"))
      .def_property_readonly(
          "metadata", [](LoadedPolicy& p) { return to_python(p.runner().metadata().to_json()); })
      .def_property_readonly(
          "checkpoint",
          [](LoadedPolicy& p) { return to_python(evaluate::to_json(p.replicas.checkpoint)); })
      .def(
          "act",
          [](LoadedPolicy& p, const py::dict& observation, std::optional<uint64_t> seed) {
            ObservationArrays arrays;
            const evaluate::RawObservation raw = raw_observation(observation, arrays);
            evaluate::ActionChunk chunk;
            {
              py::gil_scoped_release release;  // prepare + model; arrays stay referenced
              chunk = p.runner().act(raw, seed);
            }
            py::array_t<float> actions({py::ssize_t(chunk.horizon), py::ssize_t(chunk.action_dim)});
            std::copy(chunk.actions.begin(), chunk.actions.end(), actions.mutable_data());
            py::dict out;
            out["actions"] = actions;
            out["seed"] = chunk.seed;
            out["checkpoint_step"] = chunk.checkpoint_step;
            out["timing"] = to_python(chunk.timing.to_json());
            if (!chunk.object_state_estimate.empty()) {
              py::array_t<float> estimate(py::ssize_t(chunk.object_state_estimate.size()));
              std::copy(chunk.object_state_estimate.begin(), chunk.object_state_estimate.end(),
                        estimate.mutable_data());
              out["object_state_estimate"] = estimate;
            }
            return out;
          },
          py::arg("observation"), py::arg("seed") = py::none());
}
