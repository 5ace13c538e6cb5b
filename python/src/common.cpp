// Exceptions, dtypes and JSON conversion shared by the parts of the extension module.
#include "common.hpp"

#include <array>
#include <exception>

#include "pmp/datasets/loader.hpp"

namespace pmp::python {

namespace {

// The exception types, created once in init_errors() and never released: they live as long
// as the module, which CPython never unloads.
PyObject* g_error = nullptr;
PyObject* g_format_error = nullptr;
PyObject* g_corrupt_error = nullptr;
PyObject* g_not_found_error = nullptr;
PyObject* g_dataset_not_found_error = nullptr;
PyObject* g_invalid_argument_error = nullptr;
PyObject* g_already_exists_error = nullptr;
PyObject* g_busy_error = nullptr;
PyObject* g_io_error = nullptr;

PyObject* type_for(StatusCode code) {
  switch (code) {
    case StatusCode::kCorrupt:
      return g_corrupt_error;
    case StatusCode::kUnsupported:
      return g_format_error;
    case StatusCode::kNotFound:
      return g_not_found_error;
    case StatusCode::kInvalidArgument:
      return g_invalid_argument_error;
    case StatusCode::kAlreadyExists:
      return g_already_exists_error;
    case StatusCode::kBusy:
      return g_busy_error;
    case StatusCode::kIoError:
      return g_io_error;
    default:
      return g_error;
  }
}

/// Sets the Python error for a failed status: the exception of its code, with the message as
/// its only argument and the code's name in `.code`.
void set_python_error(StatusCode code, const std::string& message, bool missing_path = false) {
  PyObject* type =
      missing_path && code == StatusCode::kNotFound ? g_dataset_not_found_error : type_for(code);
  // "replace": a message naming a path that is not UTF-8 must still become an exception.
  PyObject* text = PyUnicode_DecodeUTF8(message.data(), Py_ssize_t(message.size()), "replace");
  if (!text) return;
  PyObject* exc = PyObject_CallOneArg(type, text);
  Py_DECREF(text);
  if (!exc) return;
  PyObject* name = PyUnicode_FromString(status_code_name(code));
  if (name) {
    PyObject_SetAttrString(exc, "code", name);
    Py_DECREF(name);
  }
  PyErr_SetObject(type, exc);
  Py_DECREF(exc);
}

PyObject* new_exception(py::module_& m, const char* name, const char* doc, py::tuple bases) {
  const std::string qualified = std::string("pmp.") + name;
  PyObject* type = PyErr_NewExceptionWithDoc(qualified.c_str(), doc, bases.ptr(), /*dict=*/nullptr);
  if (!type) throw py::error_already_set();
  m.add_object(name, py::handle(type));  // add_object takes its own reference
  return type;
}

template <class J>
py::object json_to_python(const J& j) {
  using value_t = nlohmann::json::value_t;
  switch (j.type()) {
    case value_t::null:
    case value_t::discarded:
      return py::none();
    case value_t::boolean:
      return py::bool_(j.template get<bool>());
    case value_t::number_integer:
      return py::int_(j.template get<int64_t>());
    case value_t::number_unsigned:
      return py::int_(j.template get<uint64_t>());
    case value_t::number_float:
      return py::float_(j.template get<double>());
    case value_t::string: {
      const auto& s = j.template get_ref<const std::string&>();
      return py::reinterpret_steal<py::object>(
          PyUnicode_DecodeUTF8(s.data(), Py_ssize_t(s.size()), "replace"));
    }
    case value_t::array: {
      py::list list;
      for (const auto& x : j) list.append(json_to_python(x));
      return list;
    }
    case value_t::object: {
      py::dict dict;
      for (auto it = j.begin(); it != j.end(); ++it) dict[py::str(it.key())] = json_to_python(*it);
      return dict;
    }
    case value_t::binary: {
      const auto& b = j.get_binary();
      return py::bytes(reinterpret_cast<const char*>(b.data()), b.size());
    }
  }
  return py::none();
}

}  // namespace

void init_errors(py::module_& m) {
  g_error = new_exception(m, "Error",
                          "Base class of every error pmp raises. `str(e)` is the message of the "
                          "C++ library (it names the dataset, episode, stream and chunk involved); "
                          "`e.code` is the status code's name, e.g. 'corrupt'.",
                          py::make_tuple(py::handle(PyExc_Exception)));
  g_format_error = new_exception(
      m, "FormatError",
      "The dataset's bytes cannot be used as they are: written by a newer pmp or in a "
      "combination this build does not support (code 'unsupported'); base of CorruptDataError.",
      py::make_tuple(py::handle(g_error)));
  g_corrupt_error = new_exception(
      m, "CorruptDataError",
      "Stored bytes fail a checksum, are truncated or do not parse (code 'corrupt'). The "
      "message names the episode, stream, chunk steps, data file and offset.",
      py::make_tuple(py::handle(g_format_error)));
  g_not_found_error = new_exception(
      m, "NotFoundError",
      "A dataset, episode, stream or file does not exist (code 'not found'). Also a KeyError, "
      "so `except KeyError` catches a missing episode or stream.",
      py::make_tuple(py::handle(g_error), py::handle(PyExc_KeyError)));
  // KeyError's str() is the repr of its argument; a message reads better as it is.
  py::handle(g_not_found_error).attr("__str__") = py::handle(PyExc_Exception).attr("__str__");
  g_dataset_not_found_error = new_exception(
      m, "DatasetNotFoundError",
      "The dataset directory does not exist or holds no committed version. Also a "
      "FileNotFoundError.",
      py::make_tuple(py::handle(g_not_found_error), py::handle(PyExc_FileNotFoundError)));
  g_invalid_argument_error = new_exception(
      m, "InvalidArgumentError",
      "The caller passed something inconsistent: a wrong shape or dtype, a step range outside "
      "the episode, a bad option (code 'invalid argument'). Also a ValueError.",
      py::make_tuple(py::handle(g_error), py::handle(PyExc_ValueError)));
  g_already_exists_error = new_exception(m, "AlreadyExistsError",
                                         "An episode key or stream that must be new already exists "
                                         "(code 'already exists').",
                                         py::make_tuple(py::handle(g_error)));
  g_busy_error =
      new_exception(m, "BusyError", "Another writer holds the dataset's LOCK (code 'busy').",
                    py::make_tuple(py::handle(g_error)));
  g_io_error = new_exception(
      m, "IoError",
      "The operating system refused a read, write, fsync or rename (code 'i/o error'). Also "
      "an OSError.",
      py::make_tuple(py::handle(g_error), py::handle(PyExc_OSError)));

  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const StatusError& e) {
      set_python_error(e.status.code, e.status.message, e.missing_path);
    } catch (const datasets::LoaderError& e) {
      set_python_error(e.code(), e.what());
    }
  });
}

py::dtype to_numpy(formats::DType dtype) {
  // numpy.dtype objects for each DType, made once (leaked like the exception types).
  static std::array<PyObject*, 8> cache{};
  const auto i = static_cast<size_t>(dtype);
  if (i >= cache.size()) raise(StatusCode::kInternal, "dtype outside the enum");
  if (!cache[i]) {
    py::object d =
        py::module_::import("numpy").attr("dtype")(std::string(formats::dtype_name(dtype)));
    cache[i] = d.release().ptr();
  }
  return py::reinterpret_borrow<py::dtype>(cache[i]);
}

formats::DType dtype_from_python(py::handle dtype) {
  py::object d;
  try {
    d = py::module_::import("numpy").attr("dtype")(dtype);
  } catch (py::error_already_set& e) {
    raise(StatusCode::kInvalidArgument,
          "not a NumPy dtype: " + std::string(py::repr(dtype)) + " (" + e.what() + ")");
  }
  const std::string name = py::str(d.attr("name"));
  const std::string order = py::str(d.attr("byteorder"));
  const auto t = formats::dtype_from_name(name);
  // '=' native and '|' not applicable are little-endian here (pmp builds for little-endian
  // hosts); '>' would be stored with the wrong byte order.
  if (!t || order == ">")
    raise(StatusCode::kInvalidArgument,
          "dtype " + std::string(py::str(d)) +
              " is not one pmp stores (uint8 uint16 int16 int32 int64 float16 float32 float64, "
              "native byte order)");
  return *t;
}

py::object to_python(const nlohmann::json& json) { return json_to_python(json); }
py::object to_python(const nlohmann::ordered_json& json) { return json_to_python(json); }

nlohmann::json from_python(py::handle value, const std::string& what) {
  // Nesting this deep is a container holding itself (or not JSON anyone writes): refuse it
  // instead of recursing until the stack overflows.
  static thread_local int depth = 0;
  struct Nesting {
    Nesting() { ++depth; }
    ~Nesting() { --depth; }
  } nesting;
  if (depth > 256)
    raise(StatusCode::kInvalidArgument, what + ": nested more than 256 levels (a cycle?)");
  if (value.is_none()) return nullptr;
  PyObject* o = value.ptr();
  if (PyBool_Check(o)) return o == Py_True;
  if (PyLong_Check(o)) {
    int overflow = 0;
    const long long v = PyLong_AsLongLongAndOverflow(o, &overflow);
    if (overflow == 0) return static_cast<int64_t>(v);
    if (overflow > 0) {
      const unsigned long long u = PyLong_AsUnsignedLongLong(o);
      if (!PyErr_Occurred()) return static_cast<uint64_t>(u);
      PyErr_Clear();
    }
    raise(StatusCode::kInvalidArgument,
          what + ": integer " + std::string(py::str(value)) + " does not fit 64 bits");
  }
  if (PyFloat_Check(o)) return PyFloat_AsDouble(o);
  if (PyUnicode_Check(o)) return value.cast<std::string>();
  if (PyDict_Check(o)) {
    nlohmann::json j = nlohmann::json::object();
    for (auto [k, v] : py::reinterpret_borrow<py::dict>(value)) {
      if (!PyUnicode_Check(k.ptr()))
        raise(StatusCode::kInvalidArgument,
              what + ": keys must be str, got " + std::string(py::repr(k)));
      const auto key = k.cast<std::string>();
      j[key] = from_python(v, what + "[" + key + "]");
    }
    return j;
  }
  if (PyList_Check(o) || PyTuple_Check(o)) {
    nlohmann::json j = nlohmann::json::array();
    size_t i = 0;
    for (auto v : value) j.push_back(from_python(v, what + "[" + std::to_string(i++) + "]"));
    return j;
  }
  static PyObject* np_generic =
      py::object(py::module_::import("numpy").attr("generic")).release().ptr();  // leaked
  if (PyObject_IsInstance(o, np_generic) == 1) return from_python(value.attr("item")(), what);
  if (py::isinstance<py::array>(value)) return from_python(value.attr("tolist")(), what);
  raise(StatusCode::kInvalidArgument,
        what + ": " + std::string(py::str(py::type::of(value).attr("__name__"))) +
            " is not JSON (use dict, list, str, int, float, bool, None or NumPy values)");
}

py::tuple shape_tuple(const std::vector<int64_t>& shape) {
  py::tuple t(shape.size());
  for (size_t i = 0; i < shape.size(); ++i) t[i] = py::int_(shape[i]);
  return t;
}

}  // namespace pmp::python
