// Shared pieces of the `_pmp` extension module: Status -> Python exception, pmp dtypes <->
// NumPy dtypes, JSON <-> Python objects. Internal to python/src (not a public header).
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
// Every source of the module includes the STL casters, so that each type converts the same way
// in all of them (pybind11 requires it).
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "pmp/core/status.hpp"
#include "pmp/formats/types.hpp"

namespace pmp::python {

namespace py = pybind11;

/// Thrown by check(); the translator registered in init_errors() raises the pmp exception of
/// the status code (pmp.CorruptDataError for kCorrupt, ...) with the status message.
struct StatusError {
  Status status;
  /// For a kNotFound status: the missing thing is a path (raises pmp.DatasetNotFoundError,
  /// also a FileNotFoundError).
  bool missing_path = false;
};

/// Throws StatusError for a failed status.
inline void check(const Status& status) {
  if (!status.ok()) throw StatusError{status};
}
/// The value, or throws StatusError.
template <class T>
T check(Result<T> result) {
  if (!result.ok()) throw StatusError{result.status()};
  return std::move(result).value();
}
/// Throws the pmp exception of `code` with `message`.
[[noreturn]] inline void raise(StatusCode code, std::string message) {
  throw StatusError{make_error(code, std::move(message))};
}

/// Creates pmp.Error and its subclasses in `m` and registers the translator.
void init_errors(py::module_& m);

/// numpy.dtype of a pmp element type.
py::dtype to_numpy(formats::DType dtype);
/// The pmp element type of anything numpy.dtype() accepts (np.float32, "uint8", a dtype);
/// kInvalidArgument (ValueError) for one pmp does not store.
formats::DType dtype_from_python(py::handle dtype);

/// JSON -> Python objects (dict, list, str, int, float, bool, None).
py::object to_python(const nlohmann::json& json);
py::object to_python(const nlohmann::ordered_json& json);
/// Python objects -> JSON: dict (str keys), list, tuple, str, int, float, bool, None, NumPy
/// scalars and arrays (as nested lists). `what` names the value in the ValueError otherwise.
nlohmann::json from_python(py::handle value, const std::string& what);

/// The per-step shape as a tuple.
py::tuple shape_tuple(const std::vector<int64_t>& shape);

// Parts of the module, one per source file.
void init_types(py::module_& m);
void init_dataset(py::module_& m);
void init_writer(py::module_& m);
void init_preprocess(py::module_& m);
void init_loader(py::module_& m);

}  // namespace pmp::python
