// Plain records of the format as Python classes: StreamInfo (a stream's declaration),
// Intrinsics (pinhole camera) and LanguageSegment.
#include <pybind11/operators.h>

#include <sstream>

#include "common.hpp"

namespace pmp::python {

namespace {

std::string shape_text(const std::vector<int64_t>& shape) {
  std::string s = "(";
  for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  return s + (shape.size() == 1 ? ",)" : ")");
}

py::dict intrinsics_dict(const formats::Intrinsics& k) {
  py::dict d;
  d["fx"] = k.fx;
  d["fy"] = k.fy;
  d["cx"] = k.cx;
  d["cy"] = k.cy;
  d["width"] = k.width;
  d["height"] = k.height;
  d["distortion_model"] = k.distortion_model;
  d["distortion"] = k.distortion;
  d["convention"] = k.convention;
  return d;
}

}  // namespace

void init_types(py::module_& m) {
  py::class_<formats::StreamSpec>(m, "StreamInfo", R"doc(
The declaration of a stream: a typed array per step, shared by every episode holding it.

Attributes (read-only):
  name     e.g. "rgb/static", "depth/static", "actions"
  dtype    numpy.dtype of the elements (uint8 uint16 int16 int32 int64 float16 float32 float64)
  shape    per-step shape as a tuple, e.g. (96, 96, 3); () for a scalar per step. A read of T
           steps returns an array of shape (T, *shape).
  codec    "none", "zstd", "lz4", "png" or "jpeg" (lossy)
  level    zstd level or JPEG quality
  filter   "none", "shuffle", "delta" or "delta+shuffle"
  attrs    dict, e.g. {"depth_scale": 0.001} (metres per unit of uint16 depth)
  step_bytes     bytes of one step, uncompressed
  step_elements  elements of one step (the product of shape)
)doc")
      .def_readonly("name", &formats::StreamSpec::name, "Stream name, e.g. 'rgb/static'.")
      .def_property_readonly(
          "dtype", [](const formats::StreamSpec& s) { return to_numpy(s.dtype); },
          "numpy.dtype of the elements.")
      .def_property_readonly(
          "shape", [](const formats::StreamSpec& s) { return shape_tuple(s.shape); },
          "Per-step shape (tuple of int); () for a scalar per step.")
      .def_property_readonly(
          "codec", [](const formats::StreamSpec& s) { return formats::codec_name(s.codec); },
          "Codec: 'none', 'zstd', 'lz4', 'png' or 'jpeg'.")
      .def_readonly("level", &formats::StreamSpec::level,
                    "zstd level or JPEG quality (meaningless for other codecs).")
      .def_property_readonly(
          "filter", [](const formats::StreamSpec& s) { return formats::filter_name(s.filter); },
          "Filter: 'none', 'shuffle', 'delta' or 'delta+shuffle'.")
      .def_property_readonly(
          "attrs", [](const formats::StreamSpec& s) { return to_python(s.attrs); },
          "The declaration's attrs (dict), e.g. {'depth_scale': 0.001} (metres per unit).")
      .def_property_readonly("step_bytes", &formats::StreamSpec::step_bytes,
                             "Bytes of one step, uncompressed.")
      .def_property_readonly("step_elements", &formats::StreamSpec::step_elements,
                             "Elements of one step (the product of shape).")
      .def("__repr__", [](const formats::StreamSpec& s) {
        return "StreamInfo('" + s.name + "', " + std::string(formats::dtype_name(s.dtype)) + ", " +
               shape_text(s.shape) + ", codec='" + std::string(formats::codec_name(s.codec)) +
               "', filter='" + std::string(formats::filter_name(s.filter)) + "')";
      });

  py::class_<formats::Intrinsics>(m, "Intrinsics", R"doc(
Pinhole camera intrinsics of one camera in one episode (pixels).

Intrinsics(fx, fy, cx, cy, width, height, distortion_model="none", distortion=[],
           convention="opencv")

  fx, fy    focal lengths, pixels
  cx, cy    principal point, pixels (pixel centres at integer coordinates)
  width, height   image size, pixels
  distortion_model  "none" or "plumb_bob" (OpenCV k1 k2 p1 p2 k3 ...)
  distortion  coefficients in OpenCV order (list of float)
  convention  camera axes: "opencv" (x right, y down, z forward; what pmp stores after
              ingest) or "opengl" (x right, y up, looking along -z)
  K         the 3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (float64, read-only)
)doc")
      .def(py::init([](double fx, double fy, double cx, double cy, int width, int height,
                       std::string distortion_model, std::vector<double> distortion,
                       std::string convention) {
             formats::Intrinsics k;
             k.fx = fx, k.fy = fy, k.cx = cx, k.cy = cy, k.width = width, k.height = height;
             k.distortion_model = std::move(distortion_model);
             k.distortion = std::move(distortion);
             k.convention = std::move(convention);
             return k;
           }),
           py::arg("fx"), py::arg("fy"), py::arg("cx"), py::arg("cy"), py::arg("width"),
           py::arg("height"), py::arg("distortion_model") = "none",
           py::arg("distortion") = std::vector<double>{}, py::arg("convention") = "opencv")
      .def_static(
          "from_matrix",
          [](py::array_t<double, py::array::c_style | py::array::forcecast> K, int width,
             int height, std::string convention) {
            if (K.ndim() != 2 || K.shape(0) != 3 || K.shape(1) != 3)
              raise(StatusCode::kInvalidArgument, "K must have shape (3, 3)");
            auto r = K.unchecked<2>();
            formats::Intrinsics k;
            k.fx = r(0, 0), k.fy = r(1, 1), k.cx = r(0, 2), k.cy = r(1, 2);
            k.width = width, k.height = height, k.convention = std::move(convention);
            return k;
          },
          py::arg("K"), py::arg("width"), py::arg("height"), py::arg("convention") = "opencv",
          "Intrinsics from a 3x3 camera matrix K (pixels; skew ignored) and the image size in "
          "pixels.")
      .def_readwrite("fx", &formats::Intrinsics::fx, "Focal length along x, pixels.")
      .def_readwrite("fy", &formats::Intrinsics::fy, "Focal length along y, pixels.")
      .def_readwrite("cx", &formats::Intrinsics::cx,
                     "Principal point x, pixels (pixel centres at integer coordinates).")
      .def_readwrite("cy", &formats::Intrinsics::cy, "Principal point y, pixels.")
      .def_readwrite("width", &formats::Intrinsics::width, "Image width, pixels.")
      .def_readwrite("height", &formats::Intrinsics::height, "Image height, pixels.")
      .def_readwrite("distortion_model", &formats::Intrinsics::distortion_model,
                     "'none' or 'plumb_bob' (OpenCV k1 k2 p1 p2 k3 ...).")
      .def_readwrite("distortion", &formats::Intrinsics::distortion,
                     "Distortion coefficients in OpenCV order (list of float).")
      .def_readwrite("convention", &formats::Intrinsics::convention,
                     "Camera axes: 'opencv' (x right, y down, z forward) or 'opengl' (x right, "
                     "y up, looking along -z).")
      .def_property_readonly(
          "K",
          [](const formats::Intrinsics& k) {
            py::array_t<double> K({3, 3});
            auto w = K.mutable_unchecked<2>();
            const double v[9] = {k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1};
            for (int i = 0; i < 9; ++i) w(i / 3, i % 3) = v[i];
            return K;
          },
          "The 3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] "
          "(float64, pixels; a new array).")
      .def("to_dict", &intrinsics_dict, "The fields as a dict (the JSON the format stores).")
      .def(py::self == py::self)
      .def("__repr__", [](const formats::Intrinsics& k) {
        std::ostringstream s;
        s << "Intrinsics(fx=" << k.fx << ", fy=" << k.fy << ", cx=" << k.cx << ", cy=" << k.cy
          << ", width=" << k.width << ", height=" << k.height << ", convention='" << k.convention
          << "')";
        return s.str();
      });

  py::class_<formats::LanguageSegment>(m, "LanguageSegment", R"doc(
A language annotation over the steps [start, end) of an episode.

LanguageSegment(start, end, text, task="", embedding=None)

  start, end  steps, end exclusive
  text        the instruction, e.g. "open the drawer"
  task        task name, e.g. "open_drawer" ("" if none)
  embedding   float32 array [E] of a sentence embedding (empty if none)
)doc")
      .def(py::init([](int64_t start, int64_t end, std::string text, std::string task,
                       std::optional<std::vector<float>> embedding) {
             formats::LanguageSegment s;
             s.start = start, s.end = end, s.text = std::move(text), s.task = std::move(task);
             if (embedding) s.embedding = std::move(*embedding);
             return s;
           }),
           py::arg("start"), py::arg("end"), py::arg("text"), py::arg("task") = "",
           py::arg("embedding") = py::none())
      .def_readwrite("start", &formats::LanguageSegment::start, "First step, inclusive.")
      .def_readwrite("end", &formats::LanguageSegment::end, "Last step, exclusive.")
      .def_readwrite("text", &formats::LanguageSegment::text,
                     "The instruction, e.g. 'open the drawer'.")
      .def_readwrite("task", &formats::LanguageSegment::task,
                     "Task name, e.g. 'open_drawer' ('' if none).")
      .def_property(
          "embedding",
          [](const formats::LanguageSegment& s) {
            return py::array_t<float>(py::ssize_t(s.embedding.size()), s.embedding.data());
          },
          [](formats::LanguageSegment& s, std::vector<float> e) { s.embedding = std::move(e); },
          "Sentence embedding, float32 (E,) (empty if none); assign any float sequence.")
      .def(py::self == py::self)
      .def("__repr__", [](const formats::LanguageSegment& s) {
        return "LanguageSegment(" + std::to_string(s.start) + ", " + std::to_string(s.end) + ", '" +
               s.text + "', task='" + s.task + "')";
      });
}

}  // namespace pmp::python
