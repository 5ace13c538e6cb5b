// The preprocessing kernels on NumPy arrays: point maps from depth (the kernel behind
// `pmp preprocess DATASET pointmaps`), farthest point sampling, k nearest neighbours, depth
// hole filling and the aligned nearest-neighbour resize. The GIL is released while they run.
#include <cmath>
#include <cstring>
#include <limits>

#include "common.hpp"
#include "pmp/preprocess/fill_depth.hpp"
#include "pmp/preprocess/pointmap.hpp"
#include "pmp/preprocess/sampling.hpp"

namespace pmp::python {

namespace {

using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;
using DoubleArray = py::array_t<double, py::array::c_style | py::array::forcecast>;

std::string shape_of(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

Pose pose_from(const DoubleArray& a, py::ssize_t index, const char* what) {
  Pose p;
  std::memcpy(p.data(), a.data() + 16 * index, sizeof(double) * 16);
  for (double x : p)
    if (!std::isfinite(x))
      raise(StatusCode::kInvalidArgument, std::string(what) + " is not finite");
  return p;
}

preprocess::Backend backend_from(const std::string& name) {
  if (name == "pmp") return preprocess::Backend::kPmp;
  if (name == "pcl") return preprocess::Backend::kPcl;
  raise(StatusCode::kInvalidArgument, "backend must be 'pmp' or 'pcl', not '" + name + "'");
}

/// Points [N,3] float32 from anything array-like.
FloatArray points_from(py::handle value, const char* what) {
  FloatArray a = FloatArray::ensure(value);
  if (!a) throw py::error_already_set();
  if (a.ndim() != 2 || a.shape(1) != 3)
    raise(StatusCode::kInvalidArgument,
          std::string(what) + " must have shape (N, 3), got " + shape_of(a));
  return a;
}

py::tuple unproject(py::array depth, py::handle K, py::object camera_to_world, float min_depth,
                    float max_depth, py::object box, py::object output_transform, float depth_scale,
                    const std::string& convention, py::handle dtype) {
  // Depth [H,W] or [T,H,W]: uint16 stays uint16 (scaled by depth_scale), floats become float32.
  const bool u16 = depth.dtype().kind() == 'u' && depth.dtype().itemsize() == 2;
  if (!u16 && depth.dtype().kind() != 'f')
    raise(StatusCode::kInvalidArgument,
          "depth must be float (metres) or uint16 (units of depth_scale metres), not " +
              std::string(py::str(depth.dtype())));
  py::array d = u16 ? py::array(py::array_t<uint16_t, py::array::c_style>::ensure(depth))
                    : py::array(FloatArray::ensure(depth));
  if (d.ndim() != 2 && d.ndim() != 3)
    raise(StatusCode::kInvalidArgument,
          "depth must have shape (H, W) or (T, H, W), got " + shape_of(depth));
  const bool batched = d.ndim() == 3;
  const py::ssize_t frames = batched ? d.shape(0) : 1;
  const int h = int(d.shape(d.ndim() - 2)), w = int(d.shape(d.ndim() - 1));

  formats::Intrinsics k;
  if (py::isinstance<formats::Intrinsics>(K)) {
    k = K.cast<formats::Intrinsics>();
    if (k.width != w || k.height != h)
      raise(StatusCode::kInvalidArgument, "intrinsics are for " + std::to_string(k.width) + "x" +
                                              std::to_string(k.height) + " pixels, depth is " +
                                              std::to_string(w) + "x" + std::to_string(h));
  } else {
    DoubleArray m = DoubleArray::ensure(K);
    if (!m || m.ndim() != 2 || m.shape(0) != 3 || m.shape(1) != 3)
      raise(StatusCode::kInvalidArgument, "K must be pmp.Intrinsics or a (3, 3) matrix");
    auto r = m.unchecked<2>();
    k.fx = r(0, 0), k.fy = r(1, 1), k.cx = r(0, 2), k.cy = r(1, 2);
    k.width = w, k.height = h, k.convention = convention;
  }
  if (k.convention != "opencv" && k.convention != "opengl")
    raise(StatusCode::kInvalidArgument,
          "convention must be 'opencv' or 'opengl', not '" + k.convention + "'");

  std::vector<Pose> poses(size_t(frames), identity_pose());
  if (!camera_to_world.is_none()) {
    DoubleArray p = DoubleArray::ensure(camera_to_world);
    const bool one = p && p.ndim() == 2 && p.shape(0) == 4 && p.shape(1) == 4;
    const bool per_frame =
        p && batched && p.ndim() == 3 && p.shape(0) == frames && p.shape(1) == 4 && p.shape(2) == 4;
    if (!one && !per_frame)
      raise(StatusCode::kInvalidArgument,
            std::string("camera_to_world must have shape (4, 4)") +
                (batched ? " or (T, 4, 4) with T = " + std::to_string(frames) : std::string()));
    for (py::ssize_t t = 0; t < frames; ++t)
      poses[size_t(t)] = pose_from(p, one ? 0 : t, "camera_to_world");
  }
  preprocess::UnprojectOptions o;
  o.min_depth = min_depth;
  o.max_depth = max_depth;
  o.depth_scale = depth_scale;
  if (!box.is_none()) {
    DoubleArray b = DoubleArray::ensure(box);
    if (!b || b.size() != 6)
      raise(StatusCode::kInvalidArgument, "box must be ((xmin, ymin, zmin), (xmax, ymax, zmax))");
    Box3 bx;
    for (int i = 0; i < 3; ++i)
      bx.min[size_t(i)] = b.data()[i], bx.max[size_t(i)] = b.data()[3 + i];
    o.box = bx;
  }
  if (!output_transform.is_none()) {
    DoubleArray t = DoubleArray::ensure(output_transform);
    if (!t || t.ndim() != 2 || t.shape(0) != 4 || t.shape(1) != 4)
      raise(StatusCode::kInvalidArgument, "output_transform must have shape (4, 4)");
    o.output_transform = pose_from(t, 0, "output_transform");
  }
  const formats::DType out_type = dtype_from_python(dtype);
  if (out_type != formats::DType::kFloat32 && out_type != formats::DType::kFloat16)
    raise(StatusCode::kInvalidArgument, "dtype must be float32 or float16");
  const auto pd = out_type == formats::DType::kFloat16 ? preprocess::PointDType::kFloat16
                                                       : preprocess::PointDType::kFloat32;

  std::vector<py::ssize_t> pshape, vshape;
  if (batched) pshape.push_back(frames), vshape.push_back(frames);
  pshape.insert(pshape.end(), {h, w, 3});
  vshape.insert(vshape.end(), {h, w});
  py::array points(to_numpy(out_type), pshape);
  py::array_t<uint8_t> valid(vshape);
  auto* pts = static_cast<uint8_t*>(points.mutable_data());
  uint8_t* val = valid.mutable_data();
  const void* src = d.data();
  {
    py::gil_scoped_release release;
    const size_t frame = size_t(h) * size_t(w);
    const size_t point_bytes = 3 * formats::dtype_size(out_type);
    for (py::ssize_t t = 0; t < frames; ++t) {
      void* p = pts + size_t(t) * frame * point_bytes;
      uint8_t* v = val + size_t(t) * frame;
      if (u16)
        preprocess::unproject_depth(static_cast<const uint16_t*>(src) + size_t(t) * frame, k,
                                    poses[size_t(t)], o, p, v, pd);
      else
        preprocess::unproject_depth(static_cast<const float*>(src) + size_t(t) * frame, k,
                                    poses[size_t(t)], o, p, v, pd);
    }
  }
  return py::make_tuple(points, valid);
}

py::array_t<float> fill(py::handle depth_in, py::object rgb_in, float min_depth, float max_depth,
                        float sigma, float min_weight, bool use_guide, const std::string& method) {
  FloatArray depth = FloatArray::ensure(depth_in);
  if (!depth || depth.ndim() != 2)
    raise(StatusCode::kInvalidArgument, "depth must be a float (H, W) array (metres)");
  const int h = int(depth.shape(0)), w = int(depth.shape(1));
  py::array_t<uint8_t, py::array::c_style> rgb;
  if (!rgb_in.is_none()) {
    py::array given = py::array::ensure(rgb_in);
    if (!given || given.dtype().kind() != 'u' || given.dtype().itemsize() != 1 ||
        given.ndim() != 3 || given.shape(0) != h || given.shape(1) != w || given.shape(2) != 3)
      raise(StatusCode::kInvalidArgument,
            "rgb must be a uint8 (H, W, 3) array of the depth's size");
    rgb = py::array_t<uint8_t, py::array::c_style>::ensure(given);
  }
  preprocess::FillDepthOptions o;
  o.min_depth = min_depth;
  o.max_depth = max_depth;
  o.sigma = sigma;
  o.min_weight = min_weight;
  o.use_guide = use_guide;
  if (method != "laplacian" && method != "nearest")
    raise(StatusCode::kInvalidArgument, "method must be 'laplacian' or 'nearest'");
  std::span<const float> d(depth.data(), size_t(depth.size()));
  std::span<const uint8_t> g;
  if (rgb) g = {rgb.data(), size_t(rgb.size())};
  Result<preprocess::FilledDepth> r = make_error(StatusCode::kInternal, "unset");
  {
    py::gil_scoped_release release;
    r = method == "nearest" ? preprocess::fill_depth_nearest(d, h, w, o)
                            : preprocess::fill_depth(d, h, w, g, o);
  }
  auto filled = check(std::move(r));
  py::array_t<float> out({h, w});
  std::memcpy(out.mutable_data(), filled.depth.data(), filled.depth.size() * sizeof(float));
  return out;
}

}  // namespace

void init_preprocess(py::module_& m) {
  m.def("unproject", &unproject, py::arg("depth"), py::arg("K"),
        py::arg("camera_to_world") = py::none(), py::kw_only(), py::arg("min_depth") = 0.0f,
        py::arg("max_depth") = std::numeric_limits<float>::infinity(), py::arg("box") = py::none(),
        py::arg("output_transform") = py::none(), py::arg("depth_scale") = 1.0f,
        py::arg("convention") = "opencv", py::arg("dtype") = "float32", R"doc(
Point maps from depth: one 3-D point per pixel, the kernel behind
`pmp preprocess DATASET pointmaps` (preprocess::unproject_depth), so the results are the same
bytes.

  depth            (H, W) or (T, H, W): float planar z in metres (not ray length), or uint16 in
                   units of depth_scale metres
  K                pmp.Intrinsics (its size must be W x H; its convention is used) or a (3, 3)
                   camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels
  camera_to_world  (4, 4) camera pose, row-major, metres, or (T, 4, 4) one per frame;
                   None: identity (points in the camera frame)
  min_depth, max_depth  metres: pixels with z outside [min_depth, max_depth] are invalid
  box              ((xmin, ymin, zmin), (xmax, ymax, zmax)) metres in the output frame: points
                   outside are invalid
  output_transform (4, 4) applied after the pose (e.g. world -> robot base)
  depth_scale      metres per unit of uint16 depth
  convention       with a matrix K: "opencv" (x right, y down, z forward) or "opengl" (x right,
                   y up, looking along -z)
  dtype            "float32" or "float16" points

Pixel (u, v) is column u, row v, its centre at the integer coordinate; with OpenCV axes
p_cam = ((u - cx) z / fx, (v - cy) z / fy, z), then p = camera_to_world @ p_cam.
Returns (points, valid): points (H, W, 3) or (T, H, W, 3) in metres, invalid pixels (0, 0, 0);
valid (H, W) or (T, H, W) uint8, 1 where the point is valid. The GIL is released.
)doc");

  m.def(
      "fps",
      [](py::handle points_in, int64_t k, int64_t start_index, const std::string& backend,
         int threads) {
        FloatArray points = points_from(points_in, "points");
        std::span<const float> p(points.data(), size_t(points.size()));
        preprocess::SamplingOptions o;
        o.threads = threads;
        const auto b = backend_from(backend);
        Result<std::vector<int64_t>> r = make_error(StatusCode::kInternal, "unset");
        {
          py::gil_scoped_release release;
          r = preprocess::farthest_point_sampling(p, k, start_index, b, o);
        }
        auto idx = check(std::move(r));
        return py::array_t<int64_t>(py::ssize_t(idx.size()), idx.data());
      },
      py::arg("points"), py::arg("k"), py::kw_only(), py::arg("start_index") = 0,
      py::arg("backend") = "pmp", py::arg("threads") = 0, R"doc(
Farthest point sampling (preprocess::farthest_point_sampling): selects start_index first, then
repeatedly the point farthest (Euclidean) from every point selected so far.

  points       (N, 3) float32 (other floats are converted), any unit
  k            points to select, 0 <= k <= N
  start_index  the first point
  backend      "pmp" (SIMD, threaded) or "pcl" (pcl::FarthestPointSampling, the reference)
  threads      pmp worker threads; 0: automatic (threads only for large N)

Returns int64 indices (k,) in selection order; deterministic, ties broken by the lowest index,
so both backends agree. ValueError for k > N, non-finite points or a bad start_index.
)doc");

  m.def(
      "knn",
      [](py::handle points_in, py::handle queries_in, int64_t k, const std::string& backend,
         int threads) {
        FloatArray points = points_from(points_in, "points");
        FloatArray queries = points_from(queries_in, "queries");
        std::span<const float> p(points.data(), size_t(points.size()));
        std::span<const float> q(queries.data(), size_t(queries.size()));
        preprocess::SamplingOptions o;
        o.threads = threads;
        const auto b = backend_from(backend);
        Result<std::vector<int64_t>> r = make_error(StatusCode::kInternal, "unset");
        {
          py::gil_scoped_release release;
          r = preprocess::knn(p, q, k, b, o);
        }
        auto idx = check(std::move(r));
        py::array_t<int64_t> out({queries.shape(0), py::ssize_t(k)});
        std::memcpy(out.mutable_data(), idx.data(), idx.size() * sizeof(int64_t));
        return out;
      },
      py::arg("points"), py::arg("queries"), py::arg("k"), py::kw_only(),
      py::arg("backend") = "pmp", py::arg("threads") = 0, R"doc(
k nearest neighbours (preprocess::knn) of each query among the points.

  points   (N, 3) float32, any unit
  queries  (Q, 3) float32, same unit
  k        neighbours per query, 1 <= k <= N
  backend  "pmp" or "pcl" (pcl::KdTreeFLANN, the reference)

Returns int64 indices into points, (Q, k), each row nearest first by squared Euclidean
distance, ties by the lowest index (both backends agree). A query equal to a point finds it
first. ValueError for k > N, k < 1 or N == 0.
)doc");

  m.def("fill_depth", &fill, py::arg("depth"), py::arg("rgb") = py::none(), py::kw_only(),
        py::arg("min_depth") = 0.0f, py::arg("max_depth") = std::numeric_limits<float>::infinity(),
        py::arg("sigma") = 10.0f, py::arg("min_weight") = 1e-3f, py::arg("use_guide") = true,
        py::arg("method") = "laplacian", R"doc(
Fills the holes of a depth image (the kernel of `pmp preprocess DATASET fill-depth`).

  depth       (H, W) float32 metres; holes are 0, NaN, inf or outside [min_depth, max_depth]
  rgb         (H, W, 3) uint8 RGB guide of the same camera, or None
  sigma       colour-weight scale in 8-bit levels: neighbours differing by about sigma get
              weight exp(-1/2)
  min_weight  floor of the weights (keeps the system well conditioned)
  use_guide   False: the unweighted Laplacian (rgb ignored)
  method      "laplacian": colour-guided harmonic fill solved with CHOLMOD
              (preprocess::fill_depth); "nearest": each hole takes its nearest valid pixel
              (preprocess::fill_depth_nearest, the baseline)

Returns the filled (H, W) float32 depth in metres; valid pixels are copied unchanged, holes
that touch no valid pixel stay 0. The GIL is released.
)doc");

  m.def(
      "resize_nearest",
      [](py::array frames, int width, int height) {
        py::array a = py::array::ensure(frames, py::array::c_style);
        if (!a || a.ndim() < 3)
          raise(StatusCode::kInvalidArgument, "frames must have shape (T, H, W, ...)");
        if (width < 1 || height < 1 || a.shape(1) < 1 || a.shape(2) < 1)
          raise(StatusCode::kInvalidArgument,
                "source and destination sizes must be >= 1 pixel, got " + shape_of(a) + " -> " +
                    std::to_string(width) + "x" + std::to_string(height));
        size_t pixel = size_t(a.itemsize());
        for (py::ssize_t i = 3; i < a.ndim(); ++i) pixel *= size_t(a.shape(i));
        std::vector<py::ssize_t> shape(a.shape(), a.shape() + a.ndim());
        shape[1] = height, shape[2] = width;
        py::array out(a.dtype(), shape);
        const void* src = a.data();
        void* dst = out.mutable_data();
        const auto t = a.shape(0);
        const int sw = int(a.shape(2)), sh = int(a.shape(1));
        {
          py::gil_scoped_release release;
          preprocess::resize_nearest(src, t, sw, sh, pixel, width, height, dst);
        }
        return out;
      },
      py::arg("frames"), py::arg("width"), py::arg("height"), R"doc(
Nearest-neighbour resize of (T, H, W, ...) frames of any dtype to (T, height, width, ...), as
`pmp preprocess pointmaps --size` resizes depth: destination pixel (u, v) takes source pixel
(floor((u + 0.5) W / width), floor((v + 0.5) H / height)), so every output value is an input
value. Pair with rescale_intrinsics().
)doc");

  m.def(
      "rescale_intrinsics",
      [](const formats::Intrinsics& k, int width, int height) {
        return preprocess::rescale_intrinsics(k, width, height);
      },
      py::arg("intrinsics"), py::arg("width"), py::arg("height"),
      "The intrinsics of the image resized to width x height pixels: fx' = fx sx, "
      "cx' = (cx + 0.5) sx - 0.5 (sx = width / old width), likewise for y.");
}

}  // namespace pmp::python
