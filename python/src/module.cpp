// The extension module `pmp._pmp`. The package python/pmp/ re-exports it with the pure-Python
// views; see python/README.md.
#include "common.hpp"
#include "pmp/formats/types.hpp"

PYBIND11_MODULE(_pmp, m) {
  namespace py = pybind11;
  m.doc() =
      "pmp's C++ libraries (formats, preprocess, datasets) for Python. Import `pmp`, not this "
      "module: it adds the episode and slice views and the context managers.";
  m.attr("__version__") = PMP_VERSION;  // the CMake project's version
  m.attr("FORMAT_VERSION") = pmp::formats::kFormatVersion;
  pmp::python::init_errors(m);
  pmp::python::init_types(m);
  pmp::python::init_dataset(m);
  pmp::python::init_writer(m);
  pmp::python::init_preprocess(m);
  pmp::python::init_loader(m);
}
