#include "pmp/preprocess/fill_depth.hpp"

#include <cholmod.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <opencv2/imgproc.hpp>
#include <random>
#include <utility>

#include "pmp/core/text.hpp"

namespace pmp::preprocess {

using formats::Array;
using formats::DType;
using formats::StreamSpec;

namespace {

// ---------------------------------------------------------------------------------------------
// CHOLMOD ownership: one cholmod_common per fill, every object freed through it.

class CholmodCommon {
 public:
  CholmodCommon() {
    cholmod_start(&common_);
    common_.print = 0;  // failures are reported through Status, not printed by CHOLMOD
    // AMD alone: holes are scattered small blobs, for which trying METIS as well (the
    // default) costs more time than the fill-in it saves.
    common_.nmethods = 1;
    common_.method[0].ordering = CHOLMOD_AMD;
  }
  ~CholmodCommon() { cholmod_finish(&common_); }
  CholmodCommon(const CholmodCommon&) = delete;
  CholmodCommon& operator=(const CholmodCommon&) = delete;
  cholmod_common* get() { return &common_; }

 private:
  cholmod_common common_;
};

template <class T, int (*Free)(T**, cholmod_common*)>
class CholmodPtr {
 public:
  CholmodPtr(T* p, cholmod_common* c) : p_(p), c_(c) {}
  ~CholmodPtr() {
    if (p_ != nullptr) Free(&p_, c_);
  }
  CholmodPtr(const CholmodPtr&) = delete;
  CholmodPtr& operator=(const CholmodPtr&) = delete;
  T* get() const { return p_; }
  T* operator->() const { return p_; }
  explicit operator bool() const { return p_ != nullptr; }

 private:
  T* p_;
  cholmod_common* c_;
};

using Triplet = CholmodPtr<cholmod_triplet, cholmod_free_triplet>;
using Sparse = CholmodPtr<cholmod_sparse, cholmod_free_sparse>;
using Factor = CholmodPtr<cholmod_factor, cholmod_free_factor>;
using Dense = CholmodPtr<cholmod_dense, cholmod_free_dense>;

Status cholmod_error(const char* step, const cholmod_common& c) {
  return pmp::make_error(StatusCode::kInvalidArgument, std::string("fill_depth: CHOLMOD ") + step +
                                                           " failed (status " +
                                                           std::to_string(c.status) + ")");
}

Status check_sizes(size_t depth_size, int height, int width, size_t rgb_size) {
  if (height <= 0 || width <= 0)
    return pmp::make_error(StatusCode::kInvalidArgument,
                           "fill_depth: image size must be positive, got " +
                               std::to_string(height) + "x" + std::to_string(width));
  const size_t n = static_cast<size_t>(height) * static_cast<size_t>(width);
  if (depth_size != n)
    return pmp::make_error(StatusCode::kInvalidArgument,
                           "fill_depth: depth holds " + std::to_string(depth_size) +
                               " values, expected " + std::to_string(height) + "x" +
                               std::to_string(width));
  if (rgb_size != 0 && rgb_size != 3 * n)
    return pmp::make_error(StatusCode::kInvalidArgument,
                           "fill_depth: rgb guide holds " + std::to_string(rgb_size) +
                               " bytes, expected " + std::to_string(height) + "x" +
                               std::to_string(width) + "x3");
  return OkStatus();
}

Status check_options(const FillDepthOptions& o) {
  if (!(o.min_depth >= 0.0f) || !(o.max_depth > o.min_depth))
    return pmp::make_error(StatusCode::kInvalidArgument,
                           "fill_depth: need 0 <= min_depth < max_depth, got " +
                               std::to_string(o.min_depth) + " and " + std::to_string(o.max_depth));
  if (!(o.sigma > 0.0f) || !std::isfinite(o.sigma) || !(o.min_weight > 0.0f) ||
      !(o.min_weight <= 1.0f))
    return pmp::make_error(StatusCode::kInvalidArgument,
                           "fill_depth: need sigma > 0 and 0 < min_weight <= 1");
  return OkStatus();
}

}  // namespace

Result<FilledDepth> fill_depth(std::span<const float> depth, int height, int width,
                               std::span<const uint8_t> rgb, const FillDepthOptions& options) {
  PMP_RETURN_IF_ERROR(check_sizes(depth.size(), height, width, rgb.size()));
  PMP_RETURN_IF_ERROR(check_options(options));
  const size_t h = static_cast<size_t>(height), w = static_cast<size_t>(width), n = h * w;
  FilledDepth out;
  out.depth.assign(depth.begin(), depth.end());
  std::vector<uint8_t> valid(n);
  for (size_t p = 0; p < n; ++p) {
    valid[p] = is_valid_depth(depth[p], options) ? 1 : 0;
    if (!valid[p]) {
      out.depth[p] = 0.0f;
      ++out.holes;
    }
  }
  if (out.holes == 0) return out;

  const bool guided = options.use_guide && !rgb.empty();
  const double inv_two_sigma2 = 1.0 / (2.0 * double(options.sigma) * double(options.sigma));
  auto weight = [&](size_t p, size_t q) {
    if (!guided) return 1.0;
    double d2 = 0;
    for (size_t c = 0; c < 3; ++c) {
      const double d = double(rgb[3 * p + c]) - double(rgb[3 * q + c]);
      d2 += d * d;
    }
    return std::max(double(options.min_weight), std::exp(-d2 * inv_two_sigma2));
  };

  // Connected components of holes (flood fill, 4-neighbourhood); only those touching a valid pixel
  // become unknowns, so that L_UU is positive definite without any regularisation.
  constexpr int32_t kNone = -1;
  std::vector<int32_t> unknown(n, kNone);  // pixel -> unknown index
  std::vector<size_t> stack, component;
  std::vector<uint8_t> seen(n, 0);
  int32_t num_unknowns = 0;
  auto for_neighbours = [&](size_t p, auto&& f) {
    const size_t y = p / w, x = p % w;
    if (x > 0) f(p - 1);
    if (x + 1 < w) f(p + 1);
    if (y > 0) f(p - w);
    if (y + 1 < h) f(p + w);
  };
  for (size_t start = 0; start < n; ++start) {
    if (valid[start] || seen[start]) continue;
    bool touches_valid = false;
    component.clear();
    stack.assign(1, start);
    seen[start] = 1;
    while (!stack.empty()) {
      const size_t p = stack.back();
      stack.pop_back();
      component.push_back(p);
      for_neighbours(p, [&](size_t q) {
        if (valid[q]) {
          touches_valid = true;
        } else if (!seen[q]) {
          seen[q] = 1;
          stack.push_back(q);
        }
      });
    }
    if (!touches_valid) continue;
    for (size_t p : component) unknown[p] = num_unknowns++;
  }
  if (num_unknowns == 0) return out;

  // L_UU (upper triangle, stype = 1) and b = -L_UK d_K = sum over valid neighbours w d_q.
  CholmodCommon common;
  cholmod_common* c = common.get();
  const size_t nu = static_cast<size_t>(num_unknowns);
  Triplet triplet(cholmod_allocate_triplet(nu, nu, 3 * nu, 1, CHOLMOD_REAL, c), c);
  Dense b(cholmod_zeros(nu, 1, CHOLMOD_REAL, c), c);
  if (!triplet || !b) return cholmod_error("allocate", *c);
  auto* ti = static_cast<int*>(triplet->i);
  auto* tj = static_cast<int*>(triplet->j);
  auto* tx = static_cast<double*>(triplet->x);
  auto* bx = static_cast<double*>(b->x);
  size_t nnz = 0;
  for (size_t p = 0; p < n; ++p) {
    const int32_t u = unknown[p];
    if (u == kNone) continue;
    double diagonal = 0;
    for_neighbours(p, [&](size_t q) {
      const double wpq = weight(p, q);
      diagonal += wpq;
      if (valid[q]) {
        bx[u] += wpq * double(depth[q]);
      } else if (unknown[q] > u) {  // each unknown pair once, in the upper triangle
        ti[nnz] = u;
        tj[nnz] = unknown[q];
        tx[nnz] = -wpq;
        ++nnz;
      }
    });
    ti[nnz] = u;
    tj[nnz] = u;
    tx[nnz] = diagonal;
    ++nnz;
  }
  triplet->nnz = nnz;

  Sparse a(cholmod_triplet_to_sparse(triplet.get(), nnz, c), c);
  if (!a) return cholmod_error("triplet_to_sparse", *c);
  Factor factor(cholmod_analyze(a.get(), c), c);
  if (!factor) return cholmod_error("analyze", *c);
  if (!cholmod_factorize(a.get(), factor.get(), c) || c->status != CHOLMOD_OK)
    return cholmod_error("factorize", *c);
  Dense x(cholmod_solve(CHOLMOD_A, factor.get(), b.get(), c), c);
  if (!x) return cholmod_error("solve", *c);

  const auto* xx = static_cast<const double*>(x->x);
  for (size_t p = 0; p < n; ++p)
    if (unknown[p] != kNone) out.depth[p] = static_cast<float>(xx[unknown[p]]);
  out.filled = num_unknowns;
  return out;
}

Result<FilledDepth> fill_depth_nearest(std::span<const float> depth, int height, int width,
                                       const FillDepthOptions& options) {
  PMP_RETURN_IF_ERROR(check_sizes(depth.size(), height, width, 0));
  PMP_RETURN_IF_ERROR(check_options(options));
  const size_t n = static_cast<size_t>(height) * static_cast<size_t>(width);
  FilledDepth out;
  out.depth.assign(depth.begin(), depth.end());
  cv::Mat holes(height, width, CV_8U);
  for (size_t p = 0; p < n; ++p) {
    const bool ok = is_valid_depth(depth[p], options);
    holes.data[p] = ok ? 0 : 1;
    if (!ok) {
      out.depth[p] = 0.0f;
      ++out.holes;
    }
  }
  if (out.holes == 0 || out.holes == int64_t(n)) return out;
  // Every valid pixel (a zero of `holes`) gets its own label; a hole gets its nearest one's.
  cv::Mat distance, labels;
  cv::distanceTransform(holes, distance, labels, cv::DIST_L2, cv::DIST_MASK_5,
                        cv::DIST_LABEL_PIXEL);
  const auto* label = labels.ptr<int32_t>();
  std::vector<float> value_of_label(n + 1, 0.0f);
  for (size_t p = 0; p < n; ++p)
    if (!holes.data[p]) value_of_label[static_cast<size_t>(label[p])] = depth[p];
  for (size_t p = 0; p < n; ++p)
    if (holes.data[p]) out.depth[p] = value_of_label[static_cast<size_t>(label[p])];
  out.filled = out.holes;
  return out;
}

std::vector<uint8_t> punch_depth_holes(std::span<float> depth, int height, int width,
                                       double fraction, uint64_t seed) {
  const size_t h = static_cast<size_t>(std::max(height, 0));
  const size_t w = static_cast<size_t>(std::max(width, 0));
  const size_t n = h * w;
  std::vector<uint8_t> mask(n, 0);
  if (depth.size() != n || n == 0) return mask;
  auto ok = [&](size_t p) { return depth[p] > 0.0f && std::isfinite(depth[p]); };
  // Edge dropout: the farther pixel of a pair whose depths differ by more than 5 %.
  for (size_t y = 0; y < h; ++y)
    for (size_t x = 0; x < w; ++x) {
      const size_t p = y * w + x;
      if (!ok(p)) continue;
      const size_t qs[2] = {x + 1 < w ? p + 1 : p, y + 1 < h ? p + w : p};
      for (size_t q : qs) {
        if (q == p || !ok(q)) continue;
        const float a = depth[p], b = depth[q];
        if (std::abs(a - b) > 0.05f * std::min(a, b)) mask[a > b ? p : q] = 1;
      }
    }
  size_t punched = static_cast<size_t>(std::count(mask.begin(), mask.end(), 1));
  // Blobs: ellipses of radius 1-4 % of the image's smaller side, anywhere.
  std::mt19937_64 rng(seed);
  auto uniform = [&](double lo, double hi) {
    return lo + (hi - lo) * double(rng() >> 11) * 0x1.0p-53;
  };
  const double side = double(std::min(h, w));
  const size_t target = static_cast<size_t>(fraction * double(n));
  for (int attempt = 0; punched < target && attempt < 100000; ++attempt) {
    const double cx = uniform(0, double(w)), cy = uniform(0, double(h));
    const double rx = std::max(1.0, uniform(0.01, 0.04) * side);
    const double ry = std::max(1.0, uniform(0.01, 0.04) * side);
    const size_t y0 = size_t(std::max(0.0, cy - ry)), y1 = size_t(std::min(double(h), cy + ry + 1));
    const size_t x0 = size_t(std::max(0.0, cx - rx)), x1 = size_t(std::min(double(w), cx + rx + 1));
    for (size_t y = y0; y < y1; ++y)
      for (size_t x = x0; x < x1; ++x) {
        const double dx = (double(x) - cx) / rx, dy = (double(y) - cy) / ry;
        const size_t p = y * w + x;
        if (dx * dx + dy * dy <= 1.0 && ok(p) && !mask[p]) {
          mask[p] = 1;
          ++punched;
        }
      }
  }
  for (size_t p = 0; p < n; ++p)
    if (mask[p]) depth[p] = 0.0f;
  return mask;
}

double masked_rmse(std::span<const float> a, std::span<const float> b,
                   std::span<const uint8_t> mask) {
  const size_t n = std::min({a.size(), b.size(), mask.size()});
  double sum = 0;
  size_t count = 0;
  for (size_t p = 0; p < n; ++p)
    if (mask[p]) {
      const double d = double(a[p]) - double(b[p]);
      sum += d * d;
      ++count;
    }
  return count == 0 ? std::nan("") : std::sqrt(sum / double(count));
}

// ---------------------------------------------------------------------------------------------
// Dataset operation

namespace {

std::string where(const formats::Dataset& ds, const formats::EpisodeInfo& e,
                  const std::string& camera, const std::string& stream) {
  return formats::episode_context(ds, e) + ", camera '" + camera + "', stream '" + stream + "'";
}

Status bad_input(std::string message) {
  return pmp::make_error(StatusCode::kInvalidArgument, std::move(message));
}

/// Metres per unit of a depth declaration: 1 for float32, attrs.depth_scale for uint16, or
/// the reason it is unusable.
Result<double> depth_scale(const StreamSpec& spec) {
  if (spec.shape.size() != 2 || spec.shape[0] <= 0 || spec.shape[1] <= 0)
    return bad_input("depth must be [H,W], declared " + shape_text(spec.shape));
  if (spec.dtype == DType::kFloat32) return 1.0;
  if (spec.dtype != DType::kUInt16)
    return bad_input("depth must be float32 (metres) or uint16 with attrs.depth_scale, declared " +
                     std::string(formats::dtype_name(spec.dtype)));
  const auto it = spec.attrs.find("depth_scale");
  if (it == spec.attrs.end() || !it->is_number() || !(it->get<double>() > 0) ||
      !std::isfinite(it->get<double>()))
    return bad_input(
        "uint16 depth needs a positive numeric attrs.depth_scale (metres per unit)" +
        std::string(it == spec.attrs.end() ? ", it has none" : ", it has " + it->dump()));
  return it->get<double>();
}

bool has_guide(const formats::Dataset& ds, const formats::EpisodeInfo& e, const std::string& camera,
               const FillDepthOptions& fill) {
  return fill.use_guide && ds.stream("rgb/" + camera) != nullptr && e.has_stream("rgb/" + camera);
}

}  // namespace

std::string filled_depth_stream(const std::string& camera) { return "depth_filled/" + camera; }

Result<std::vector<StreamSpec>> plan_fill_depth(const formats::Dataset& ds,
                                                FillDepthStreamOptions& options) {
  const std::string name = "dataset " + ds.path().string();
  if (Status st = check_options(options.fill); !st.ok()) return bad_input(name + ": " + st.message);
  if (options.cameras.empty()) {
    for (const auto& [stream, spec] : ds.manifest().streams)
      if (stream.rfind("depth/", 0) == 0) options.cameras.push_back(stream.substr(6));
    if (options.cameras.empty())
      return pmp::make_error(StatusCode::kNotFound, name + ": no depth/<camera> stream to fill");
  }
  std::vector<StreamSpec> outputs;
  for (const auto& camera : options.cameras) {
    const std::string depth_name = "depth/" + camera, rgb_name = "rgb/" + camera;
    const StreamSpec* depth = ds.stream(depth_name);
    if (depth == nullptr) {
      std::string known;
      for (const auto& [stream, spec] : ds.manifest().streams)
        if (stream.rfind("depth/", 0) == 0) known += (known.empty() ? "" : ", ") + stream.substr(6);
      return pmp::make_error(StatusCode::kNotFound,
                             name + ": camera '" + camera + "' has no stream '" + depth_name +
                                 "' (cameras with depth: " + (known.empty() ? "none" : known) +
                                 ")");
    }
    // Declarations are shared by all episodes; name the first one that holds the stream.
    const formats::EpisodeInfo* holder = nullptr;
    for (const auto& e : ds.episodes()) {
      if (e.has_stream(filled_depth_stream(camera))) continue;  // done by an earlier run
      if (!e.has_stream(depth_name))
        return bad_input(where(ds, e, camera, depth_name) + ": the episode has no such stream");
      if (holder == nullptr) holder = &e;
    }
    if (holder == nullptr) continue;  // every episode is done: nothing to do for this camera
    const auto scale = depth_scale(*depth);
    if (!scale.ok())
      return bad_input(where(ds, *holder, camera, depth_name) + ": " + scale.status().message);
    const StreamSpec* rgb = ds.stream(rgb_name);
    if (options.fill.use_guide && rgb != nullptr) {
      const std::vector<int64_t> expected{depth->shape[0], depth->shape[1], 3};
      if (rgb->dtype != DType::kUInt8 || rgb->shape != expected) {
        const formats::EpisodeInfo* e = holder;
        for (const auto& ep : ds.episodes())
          if (ep.has_stream(rgb_name) && ep.has_stream(depth_name)) {
            e = &ep;
            break;
          }
        return bad_input(where(ds, *e, camera, rgb_name) + ": the guide is " +
                         std::string(formats::dtype_name(rgb->dtype)) + " " +
                         shape_text(rgb->shape) + " but depth '" + depth_name + "' is " +
                         shape_text(depth->shape) + ", so it must be uint8 " +
                         shape_text(expected) + " (or pass --no-guide)");
      }
    }
    StreamSpec out;
    out.name = filled_depth_stream(camera);
    out.dtype = DType::kFloat32;
    out.shape = depth->shape;
    out.codec = formats::Codec::kZstd;
    out.level = 3;
    out.filter = formats::Filter::kShuffle;  // float depth compresses far better shuffled
    out.attrs = {{"source", depth_name}, {"method", "colour-guided laplacian"}, {"unit", "m"}};
    outputs.push_back(std::move(out));
  }
  return outputs;  // empty when every episode holds depth_filled/<camera> already
}

EpisodeFunction make_fill_depth_function(const FillDepthStreamOptions& options,
                                         std::shared_ptr<FillDepthTally> tally) {
  return [options, tally](const formats::Dataset& ds,
                          const formats::EpisodeInfo& e) -> Result<EpisodeOutputs> {
    EpisodeOutputs outputs;
    for (const auto& camera : options.cameras) {
      const std::string depth_name = "depth/" + camera, rgb_name = "rgb/" + camera;
      const StreamSpec* spec = ds.stream(depth_name);
      if (spec == nullptr || !e.has_stream(depth_name))
        return bad_input(where(ds, e, camera, depth_name) + ": the episode has no such stream");
      const auto scale = depth_scale(*spec);
      if (!scale.ok())
        return bad_input(where(ds, e, camera, depth_name) + ": " + scale.status().message);
      auto raw = ds.read_array(e.index, depth_name);
      if (!raw.ok()) return raw.status();
      const int height = static_cast<int>(spec->shape[0]), width = static_cast<int>(spec->shape[1]);
      const size_t frame = static_cast<size_t>(height) * static_cast<size_t>(width);
      const size_t steps = static_cast<size_t>(e.num_steps);
      std::vector<float> metres(frame * steps);
      if (raw->dtype == DType::kUInt16) {
        const auto units = raw->as<uint16_t>();
        for (size_t i = 0; i < metres.size(); ++i)
          metres[i] = static_cast<float>(double(units[i]) * *scale);
      } else {
        std::memcpy(metres.data(), raw->bytes.data(), metres.size() * sizeof(float));
      }
      raw = Array{};  // free the source before reading the guide

      Array guide;
      if (has_guide(ds, e, camera, options.fill)) {
        auto rgb = ds.read_array(e.index, rgb_name);
        if (!rgb.ok()) return rgb.status();
        if (rgb->bytes.size() != 3 * metres.size())
          return bad_input(where(ds, e, camera, rgb_name) + ": the guide is " +
                           shape_text(rgb->shape) + ", not the depth's size");
        guide = std::move(rgb).value();
      }

      Array filled{DType::kFloat32, {e.num_steps, height, width}, {}};
      filled.bytes.resize(metres.size() * sizeof(float));
      auto dst = filled.as_mutable<float>();
      for (size_t t = 0; t < steps; ++t) {
        const std::span<const float> src(metres.data() + t * frame, frame);
        std::span<const uint8_t> rgb;
        if (!guide.bytes.empty()) rgb = {guide.bytes.data() + t * frame * 3, frame * 3};
        auto result = fill_depth(src, height, width, rgb, options.fill);
        if (!result.ok())
          return bad_input(where(ds, e, camera, depth_name) + ", step " + std::to_string(t) + ": " +
                           result.status().message);
        std::copy(result->depth.begin(), result->depth.end(), dst.begin() + long(t * frame));
        if (tally) {
          ++tally->frames;
          tally->pixels += int64_t(frame);
          tally->holes += result->holes;
          tally->filled += result->filled;
        }
      }
      outputs.streams[filled_depth_stream(camera)] = std::move(filled);
    }
    if (tally) ++tally->episodes;
    return outputs;
  };
}

Result<FillDepthTally> fill_depth_dataset(const std::filesystem::path& dataset_path,
                                          FillDepthStreamOptions options,
                                          const std::function<void(size_t, size_t)>& progress) {
  std::vector<StreamSpec> outputs;
  {
    auto ds = formats::Dataset::open(dataset_path);
    if (!ds.ok()) return ds.status();
    auto planned = plan_fill_depth(**ds, options);
    if (!planned.ok()) return planned.status();
    outputs = std::move(planned).value();
  }
  auto tally = std::make_shared<FillDepthTally>();
  if (outputs.empty()) return *tally;
  // Cameras no episode needs (all done, or no depth anywhere) were left out of the plan.
  options.cameras.clear();
  for (const auto& s : outputs) options.cameras.push_back(s.name.substr(s.name.find('/') + 1));
  tally->cameras = options.cameras;
  PipelineOptions pipeline;
  pipeline.writer = "pmp preprocess fill-depth";
  pipeline.progress = progress;
  auto written =
      add_streams(dataset_path, outputs, make_fill_depth_function(options, tally), pipeline);
  if (!written.ok()) return written.status();
  return *tally;
}

}  // namespace pmp::preprocess
