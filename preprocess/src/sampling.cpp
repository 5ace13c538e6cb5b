// pmp's own farthest point sampling and k nearest neighbours (preprocess/sampling.hpp).
//
// FPS keeps each point's distance to the selected set in a float array next to SoA
// coordinates, and runs one fused pass per selected point: update the distances and find the
// argmax, 8 lanes at a time (AVX2 where the CPU has it, else SSE2 or scalar), chunks of large
// clouds on worker threads. It compares squared distances; PCL compares their float square
// roots, which can tie where squares differ, so each pass also tracks the runner-up value and
// redoes PCL's tie rule in the rare case the runner-up is within sqrt rounding of the best.
//
// KNN buckets the points into a uniform grid (counting sort) and searches rings of cells
// around each query until the k-th best distance is provably below anything unvisited.
#include "pmp/preprocess/sampling.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <thread>

#include "pmp/formats/codec.hpp"
#include "pmp/preprocess/pipeline.hpp"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define PMP_SAMPLING_X86 1
#endif

namespace pmp::preprocess {

namespace {

constexpr size_t kLanes = 8;  // padding unit of the SoA arrays

/// Workers for `work_items`: as asked, or one per hardware thread once each gets at least
/// `min_per_thread` items (below that, the per-pass hand-off costs more than it saves,
/// especially on a loaded machine).
int thread_count(const SamplingOptions& options, size_t work_items, size_t min_per_thread) {
  const auto at_most = static_cast<int>(std::clamp<size_t>(work_items / 64, 1, 256));
  if (options.threads > 0) return std::min(options.threads, at_most);
  const auto hw = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  const auto by_size = static_cast<int>(std::clamp<size_t>(work_items / min_per_thread, 1, 256));
  return std::min(hw, by_size);
}

pmp::Status check_points(std::span<const float> points, const char* what) {
  if (points.size() % 3 != 0)
    return make_error(StatusCode::kInvalidArgument,
                      std::string(what) + ": " + std::to_string(points.size()) +
                          " floats is not a whole number of xyz points");
  if (points.size() / 3 > static_cast<size_t>(std::numeric_limits<int32_t>::max() - 64))
    return make_error(StatusCode::kInvalidArgument, std::string(what) + ": too many points");
  for (size_t i = 0; i < points.size(); ++i)
    if (!std::isfinite(points[i]))
      return make_error(
          StatusCode::kInvalidArgument,
          std::string(what) + ": point " + std::to_string(i / 3) + " has a non-finite coordinate");
  return pmp::OkStatus();
}

// ---------------------------------------------------------------------------------------------
// FPS

/// One chunk's result of a fused pass: the largest distance, its lowest index, and the
/// largest other value seen (a lane's best below `best`, or a value a lane's best replaced).
struct PassResult {
  float best = -2;
  int64_t index = 0;
  float second = -2;
};

PassResult reduce_lanes(const float* best, const int32_t* index, const float* prev, size_t n) {
  PassResult r;
  for (size_t l = 0; l < n; ++l)
    if (best[l] > r.best || (best[l] == r.best && index[l] < r.index)) {
      r.best = best[l];
      r.index = index[l];
    }
  for (size_t l = 0; l < n; ++l) {
    r.second = std::max(r.second, prev[l]);
    if (best[l] < r.best) r.second = std::max(r.second, best[l]);
  }
  return r;
}

/// Squared distance in the order PCL (Eigen) and FLANN sum it, so the floats are identical.
inline float sq_dist(float dx, float dy, float dz) { return (dx * dx + dy * dy) + dz * dz; }

#ifndef PMP_SAMPLING_X86
PassResult pass_scalar(const float* x, const float* y, const float* z, float* d, size_t b, size_t e,
                       float px, float py, float pz) {
  PassResult r;
  for (size_t i = b; i < e; ++i) {
    const float nd = std::min(d[i], sq_dist(x[i] - px, y[i] - py, z[i] - pz));
    d[i] = nd;
    if (nd > r.best) {
      r.second = r.best;
      r.best = nd;
      r.index = static_cast<int64_t>(i);
    } else {
      r.second = std::max(r.second, nd);
    }
  }
  return r;
}
#endif

#ifdef PMP_SAMPLING_X86
// No "fma" in the target: a fused multiply-add would round differently from PCL.
__attribute__((target("avx2"))) PassResult pass_avx2(const float* x, const float* y, const float* z,
                                                     float* d, size_t b, size_t e, float px,
                                                     float py, float pz) {
  const __m256 vx = _mm256_set1_ps(px), vy = _mm256_set1_ps(py), vz = _mm256_set1_ps(pz);
  __m256 best = _mm256_set1_ps(-2), prev = best;
  __m256i best_idx = _mm256_setzero_si256();
  __m256i idx = _mm256_add_epi32(_mm256_set1_epi32(static_cast<int32_t>(b)),
                                 _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
  const __m256i step = _mm256_set1_epi32(8);
  for (size_t i = b; i < e; i += 8) {
    const __m256 dx = _mm256_sub_ps(_mm256_loadu_ps(x + i), vx);
    const __m256 dy = _mm256_sub_ps(_mm256_loadu_ps(y + i), vy);
    const __m256 dz = _mm256_sub_ps(_mm256_loadu_ps(z + i), vz);
    const __m256 d2 = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
                                    _mm256_mul_ps(dz, dz));
    const __m256 nd = _mm256_min_ps(_mm256_loadu_ps(d + i), d2);
    _mm256_storeu_ps(d + i, nd);
    const __m256 gt = _mm256_cmp_ps(nd, best, _CMP_GT_OQ);
    prev = _mm256_blendv_ps(prev, best, gt);
    best = _mm256_blendv_ps(best, nd, gt);
    best_idx = _mm256_blendv_epi8(best_idx, idx, _mm256_castps_si256(gt));
    idx = _mm256_add_epi32(idx, step);
  }
  alignas(32) float bv[8], pv[8];
  alignas(32) int32_t iv[8];
  _mm256_store_ps(bv, best);
  _mm256_store_ps(pv, prev);
  _mm256_store_si256(reinterpret_cast<__m256i*>(iv), best_idx);
  return reduce_lanes(bv, iv, pv, 8);
}

PassResult pass_sse2(const float* x, const float* y, const float* z, float* d, size_t b, size_t e,
                     float px, float py, float pz) {
  const __m128 vx = _mm_set1_ps(px), vy = _mm_set1_ps(py), vz = _mm_set1_ps(pz);
  __m128 best = _mm_set1_ps(-2), prev = best;
  __m128i best_idx = _mm_setzero_si128();
  __m128i idx = _mm_add_epi32(_mm_set1_epi32(static_cast<int32_t>(b)), _mm_setr_epi32(0, 1, 2, 3));
  const __m128i step = _mm_set1_epi32(4);
  for (size_t i = b; i < e; i += 4) {
    const __m128 dx = _mm_sub_ps(_mm_loadu_ps(x + i), vx);
    const __m128 dy = _mm_sub_ps(_mm_loadu_ps(y + i), vy);
    const __m128 dz = _mm_sub_ps(_mm_loadu_ps(z + i), vz);
    const __m128 d2 =
        _mm_add_ps(_mm_add_ps(_mm_mul_ps(dx, dx), _mm_mul_ps(dy, dy)), _mm_mul_ps(dz, dz));
    const __m128 nd = _mm_min_ps(_mm_loadu_ps(d + i), d2);
    _mm_storeu_ps(d + i, nd);
    const __m128 gt = _mm_cmpgt_ps(nd, best);
    prev = _mm_or_ps(_mm_and_ps(gt, best), _mm_andnot_ps(gt, prev));
    best = _mm_or_ps(_mm_and_ps(gt, nd), _mm_andnot_ps(gt, best));
    const __m128i gi = _mm_castps_si128(gt);
    best_idx = _mm_or_si128(_mm_and_si128(gi, idx), _mm_andnot_si128(gi, best_idx));
    idx = _mm_add_epi32(idx, step);
  }
  alignas(16) float bv[4], pv[4];
  alignas(16) int32_t iv[4];
  _mm_store_ps(bv, best);
  _mm_store_ps(pv, prev);
  _mm_store_si128(reinterpret_cast<__m128i*>(iv), best_idx);
  return reduce_lanes(bv, iv, pv, 4);
}
#endif

using PassFn = PassResult (*)(const float*, const float*, const float*, float*, size_t, size_t,
                              float, float, float);

PassFn pick_pass() {
#ifdef PMP_SAMPLING_X86
  if (__builtin_cpu_supports("avx2")) return pass_avx2;
  return pass_sse2;
#else
  return pass_scalar;
#endif
}

/// Merges chunk results in chunk order (chunks hold ascending index ranges).
PassResult merge(const PassResult& a, const PassResult& b) {
  PassResult r = a;
  if (b.best > a.best || (b.best == a.best && b.index < a.index)) {
    r.best = b.best;
    r.index = b.index;
  }
  r.second = std::max(a.second, b.second);
  const float loser = (r.index == a.index && r.best == a.best) ? b.best : a.best;
  if (loser < r.best) r.second = std::max(r.second, loser);
  return r;
}

/// Smallest float whose square root rounds to the same float as sqrt(v)'s: every squared
/// distance in [lower, v] ties with v in PCL's comparison.
float sqrt_tie_floor(float v) {
  const float s = std::sqrt(v);
  float lo = v;
  for (;;) {
    const float below = std::nextafter(lo, 0.0f);
    if (below == lo || std::sqrt(below) != s) return lo;
    lo = below;
  }
}

/// Spins briefly, then yields: the workers wait microseconds per pass, but on a loaded
/// machine a pure spin would burn the core the awaited thread needs.
template <class Pred>
void wait_until(Pred pred) {
  for (int spins = 0; !pred(); ++spins) {
    if (spins < 2000) {
#ifdef PMP_SAMPLING_X86
      _mm_pause();
#endif
    } else {
      std::this_thread::yield();
    }
  }
}

std::vector<int64_t> fps_pmp(std::span<const float> points, int64_t n_samples, int64_t start_index,
                             const SamplingOptions& options) {
  const size_t n = points.size() / 3;
  const size_t padded = (n + kLanes - 1) / kLanes * kLanes;
  // Padding has distance -1, as selected points do, so it is never picked.
  std::vector<float> x(padded, 0), y(padded, 0), z(padded, 0);
  std::vector<float> d(padded, std::numeric_limits<float>::max());
  for (size_t i = 0; i < n; ++i) {
    x[i] = points[3 * i];
    y[i] = points[3 * i + 1];
    z[i] = points[3 * i + 2];
  }
  std::fill(d.begin() + static_cast<ptrdiff_t>(n), d.end(), -1.0f);

  const int threads = thread_count(options, n, 131072);
  std::vector<size_t> bounds(static_cast<size_t>(threads) + 1);
  for (int t = 0; t <= threads; ++t)
    bounds[static_cast<size_t>(t)] =
        padded / kLanes * static_cast<size_t>(t) / static_cast<size_t>(threads) * kLanes;
  const PassFn pass = pick_pass();

  std::vector<int64_t> out;
  out.reserve(static_cast<size_t>(n_samples));
  int64_t sel = start_index;
  std::vector<PassResult> results(static_cast<size_t>(threads));
  std::atomic<int64_t> go{-1};   // the pass workers may start
  std::atomic<int64_t> done{0};  // passes finished by workers, cumulative
  std::atomic<float> sx{0}, sy{0}, sz{0};
  std::vector<std::thread> workers;
  for (int t = 1; t < threads; ++t)
    workers.emplace_back([&, t] {
      const auto ti = static_cast<size_t>(t);
      for (int64_t j = 1; j < n_samples; ++j) {
        wait_until([&] { return go.load(std::memory_order_acquire) >= j; });
        results[ti] = pass(x.data(), y.data(), z.data(), d.data(), bounds[ti], bounds[ti + 1],
                           sx.load(std::memory_order_relaxed), sy.load(std::memory_order_relaxed),
                           sz.load(std::memory_order_relaxed));
        done.fetch_add(1, std::memory_order_acq_rel);
      }
    });

  for (int64_t j = 0;; ++j) {
    const auto s = static_cast<size_t>(sel);
    out.push_back(sel);
    d[s] = -1.0f;
    if (j + 1 >= n_samples) break;
    sx.store(x[s], std::memory_order_relaxed);
    sy.store(y[s], std::memory_order_relaxed);
    sz.store(z[s], std::memory_order_relaxed);
    go.store(j + 1, std::memory_order_release);
    results[0] =
        pass(x.data(), y.data(), z.data(), d.data(), bounds[0], bounds[1], x[s], y[s], z[s]);
    const int64_t want = (j + 1) * (threads - 1);
    wait_until([&] { return done.load(std::memory_order_acquire) >= want; });
    PassResult r = results[0];
    for (size_t t = 1; t < results.size(); ++t) r = merge(r, results[t]);
    if (r.best > 0) {
      const float floor = sqrt_tie_floor(r.best);
      if (r.second >= floor) {
        // Another candidate ties with the best in PCL's sqrt comparison: the lowest index
        // among them wins.
        for (size_t i = 0; i < n; ++i)
          if (d[i] >= floor) {
            r.index = static_cast<int64_t>(i);
            break;
          }
      }
    }
    sel = r.index;
  }
  for (auto& w : workers) w.join();
  return out;
}

// ---------------------------------------------------------------------------------------------
// KNN

/// The points bucketed by cell of a uniform grid: cell c holds sorted[start[c]..start[c+1]).
struct Grid {
  float lo[3] = {0, 0, 0};
  float cell = 1;
  int64_t dims[3] = {1, 1, 1};
  std::vector<uint32_t> start;
  std::vector<float> x, y, z;  // in cell order
  std::vector<int32_t> id;     // original index

  int64_t coord(float v, int axis) const {
    const auto c = static_cast<int64_t>(std::floor((v - lo[axis]) / cell));
    return std::clamp<int64_t>(c, 0, dims[axis] - 1);
  }
  size_t cell_index(int64_t cx, int64_t cy, int64_t cz) const {
    return static_cast<size_t>((cz * dims[1] + cy) * dims[0] + cx);
  }
};

Grid build_grid(std::span<const float> points, int64_t k) {
  Grid g;
  const size_t n = points.size() / 3;
  float hi[3];
  for (int a = 0; a < 3; ++a) g.lo[a] = hi[a] = points[static_cast<size_t>(a)];
  for (size_t i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) {
      g.lo[a] = std::min(g.lo[a], points[3 * i + static_cast<size_t>(a)]);
      hi[a] = std::max(hi[a], points[3 * i + static_cast<size_t>(a)]);
    }
  // About max(k, 8) / 2 points per cell if the cloud filled its box; clouds from depth lie on
  // surfaces, so occupied cells hold more and a ring or two of cells covers k neighbours.
  const double target_cells = std::max(1.0, double(n) / (0.5 * double(std::max<int64_t>(k, 8))));
  double ext[3], max_ext = 0;
  for (int a = 0; a < 3; ++a) max_ext = std::max(max_ext, ext[a] = double(hi[a]) - g.lo[a]);
  if (max_ext <= 0) max_ext = 1;
  double h = max_ext / std::cbrt(target_cells);
  auto cells_for = [&](double hh) {
    double c = 1;
    for (double e : ext) c *= std::max(1.0, std::ceil(e / hh));
    return c;
  };
  // Flat boxes (a table top) get too few cells from the cube root; thin ones too many.
  for (int i = 0; i < 64 && cells_for(h) < 0.5 * target_cells; ++i) h /= 1.25;
  while (cells_for(h) > 2 * target_cells) h *= 1.25;
  g.cell = static_cast<float>(h);
  for (int a = 0; a < 3; ++a)
    g.dims[a] = std::max<int64_t>(1, static_cast<int64_t>(std::ceil(ext[a] / h)));
  const size_t cells = static_cast<size_t>(g.dims[0] * g.dims[1] * g.dims[2]);

  std::vector<uint32_t> cell_of(n);
  g.start.assign(cells + 1, 0);
  for (size_t i = 0; i < n; ++i) {
    const size_t c = g.cell_index(g.coord(points[3 * i], 0), g.coord(points[3 * i + 1], 1),
                                  g.coord(points[3 * i + 2], 2));
    cell_of[i] = static_cast<uint32_t>(c);
    ++g.start[c + 1];
  }
  for (size_t c = 0; c < cells; ++c) g.start[c + 1] += g.start[c];
  std::vector<uint32_t> fill(g.start.begin(), g.start.end() - 1);
  g.x.resize(n);
  g.y.resize(n);
  g.z.resize(n);
  g.id.resize(n);
  for (size_t i = 0; i < n; ++i) {  // ascending i, so each cell lists indices in order
    const uint32_t slot = fill[cell_of[i]]++;
    g.x[slot] = points[3 * i];
    g.y[slot] = points[3 * i + 1];
    g.z[slot] = points[3 * i + 2];
    g.id[slot] = static_cast<int32_t>(i);
  }
  return g;
}

/// The k best (squared distance, index) pairs seen so far, ascending.
class KBest {
 public:
  explicit KBest(size_t k) : k_(k) { items_.reserve(k + 1); }
  bool full() const { return items_.size() == k_; }
  float worst() const { return items_.back().first; }
  void offer(float d2, int32_t id) {
    if (full() && !(std::make_pair(d2, id) < items_.back())) return;
    auto it = std::upper_bound(items_.begin(), items_.end(), std::make_pair(d2, id));
    items_.insert(it, {d2, id});
    if (items_.size() > k_) items_.pop_back();
  }
  const std::vector<std::pair<float, int32_t>>& items() const { return items_; }
  void clear() { items_.clear(); }

 private:
  size_t k_;
  std::vector<std::pair<float, int32_t>> items_;
};

void query_grid(const Grid& g, const float* q, KBest& best) {
  best.clear();
  int64_t c[3];
  for (int a = 0; a < 3; ++a) c[a] = g.coord(q[a], a);
  auto visit = [&](int64_t ix, int64_t iy, int64_t iz) {
    const size_t cell = g.cell_index(ix, iy, iz);
    for (uint32_t s = g.start[cell]; s < g.start[cell + 1]; ++s) {
      const float d2 = sq_dist(g.x[s] - q[0], g.y[s] - q[1], g.z[s] - q[2]);
      if (!best.full() || d2 <= best.worst()) best.offer(d2, g.id[s]);
    }
  };
  for (int64_t r = 0;; ++r) {
    const int64_t x0 = std::max<int64_t>(0, c[0] - r), x1 = std::min(g.dims[0] - 1, c[0] + r);
    const int64_t y0 = std::max<int64_t>(0, c[1] - r), y1 = std::min(g.dims[1] - 1, c[1] + r);
    const int64_t z0 = c[2] - r, z1 = c[2] + r;
    for (int64_t iy = y0; iy <= y1; ++iy)
      for (int64_t ix = x0; ix <= x1; ++ix) {
        const bool side = std::abs(ix - c[0]) == r || std::abs(iy - c[1]) == r;
        if (side) {
          for (int64_t iz = std::max<int64_t>(0, z0); iz <= std::min(g.dims[2] - 1, z1); ++iz)
            visit(ix, iy, iz);
        } else {
          if (z0 >= 0) visit(ix, iy, z0);
          if (z1 < g.dims[2] && z1 != z0) visit(ix, iy, z1);
        }
      }
    // Anything unvisited lies outside the cube of cells c-r..c+r: at least `bound` away.
    bool covers_all = true;
    double bound = std::numeric_limits<double>::infinity();
    for (int a = 0; a < 3; ++a) {
      if (c[a] - r > 0) {
        covers_all = false;
        bound = std::min(bound, double(q[a]) - (double(g.lo[a]) + double(c[a] - r) * g.cell));
      }
      if (c[a] + r < g.dims[a] - 1) {
        covers_all = false;
        bound = std::min(bound, double(g.lo[a]) + double(c[a] + r + 1) * g.cell - double(q[a]));
      }
    }
    if (covers_all) return;
    // The margin absorbs float rounding of d2, so a point just outside is never skipped.
    if (best.full() && bound > 0 && double(best.worst()) * (1 + 1e-5) + 1e-30 < bound * bound)
      return;
  }
}

std::vector<int64_t> knn_pmp(std::span<const float> points, std::span<const float> queries,
                             int64_t k, const SamplingOptions& options) {
  const Grid grid = build_grid(points, k);
  const size_t nq = queries.size() / 3;
  const auto kk = static_cast<size_t>(k);
  std::vector<int64_t> out(nq * kk);
  auto run = [&](size_t b, size_t e) {
    KBest best(kk);
    for (size_t i = b; i < e; ++i) {
      query_grid(grid, queries.data() + 3 * i, best);
      for (size_t j = 0; j < kk; ++j) out[i * kk + j] = best.items()[j].second;
    }
  };
  const int threads = thread_count(options, nq * kk, 65536);
  std::vector<std::thread> workers;
  for (int t = 1; t < threads; ++t)
    workers.emplace_back(run, nq * static_cast<size_t>(t) / static_cast<size_t>(threads),
                         nq * static_cast<size_t>(t + 1) / static_cast<size_t>(threads));
  run(0, nq / static_cast<size_t>(threads));
  for (auto& w : workers) w.join();
  return out;
}

}  // namespace

Result<std::vector<int64_t>> farthest_point_sampling(std::span<const float> points,
                                                     int64_t n_samples, int64_t start_index,
                                                     Backend backend,
                                                     const SamplingOptions& options) {
  PMP_RETURN_IF_ERROR(check_points(points, "farthest point sampling"));
  const auto n = static_cast<int64_t>(points.size() / 3);
  if (n_samples < 0 || n_samples > n)
    return make_error(StatusCode::kInvalidArgument, "farthest point sampling: cannot select " +
                                                        std::to_string(n_samples) + " of " +
                                                        std::to_string(n) + " points");
  if (n_samples == 0) return std::vector<int64_t>{};
  if (start_index < 0 || start_index >= n)
    return make_error(StatusCode::kInvalidArgument,
                      "farthest point sampling: start index " + std::to_string(start_index) +
                          " is not in [0, " + std::to_string(n) + ")");
  if (backend == Backend::kPcl) return detail::fps_pcl(points, n_samples, start_index);
  return fps_pmp(points, n_samples, start_index, options);
}

Result<std::vector<int64_t>> knn(std::span<const float> points, std::span<const float> queries,
                                 int64_t k, Backend backend, const SamplingOptions& options) {
  PMP_RETURN_IF_ERROR(check_points(points, "knn points"));
  PMP_RETURN_IF_ERROR(check_points(queries, "knn queries"));
  const auto n = static_cast<int64_t>(points.size() / 3);
  if (k < 1 || k > n)
    return make_error(StatusCode::kInvalidArgument,
                      "knn: k = " + std::to_string(k) + " neighbours asked of " +
                          std::to_string(n) + " points (need 1 <= k <= N)");
  if (queries.empty()) return std::vector<int64_t>{};
  if (backend == Backend::kPcl) return detail::knn_pcl(points, queries, k);
  return knn_pmp(points, queries, k, options);
}

// ---------------------------------------------------------------------------------------------
// Fused clouds

namespace {

std::string where(const formats::Dataset& ds, const formats::EpisodeInfo& e) {
  return formats::episode_context(ds, e);
}

std::vector<std::string> cloud_cameras(const formats::Dataset& ds, const CloudSource& source) {
  if (!source.cameras.empty()) return source.cameras;
  std::vector<std::string> cams;
  for (const auto& [name, spec] : ds.manifest().streams)
    if (name.rfind("pointmap/", 0) == 0) cams.push_back(name.substr(9));
  return cams;  // std::map order: sorted
}

/// One camera's streams of an episode, steps [begin, end), decoded to float xyz.
struct CameraMaps {
  int64_t h = 0, w = 0;
  std::vector<float> xyz;     // [T,H,W,3]
  formats::Array valid, rgb;  // uint8 [T,H,W], [T,H,W,3]; empty if not used
};

Result<CameraMaps> read_camera(const formats::Dataset& ds, const formats::EpisodeInfo& e,
                               const std::string& cam, const CloudSource& source, int64_t begin,
                               int64_t end) {
  const std::string pm = "pointmap/" + cam;
  const formats::StreamSpec* spec = ds.stream(pm);
  if (spec == nullptr || !e.has_stream(pm))
    return make_error(StatusCode::kNotFound,
                      where(ds, e) + ": camera '" + cam + "' has no stream '" + pm +
                          "'; run `pmp preprocess " + ds.path().string() + " pointmaps` first");
  if (spec->shape.size() != 3 || spec->shape[2] != 3 ||
      (spec->dtype != formats::DType::kFloat32 && spec->dtype != formats::DType::kFloat16))
    return make_error(StatusCode::kInvalidArgument, where(ds, e) + ": camera '" + cam +
                                                        "': stream '" + pm +
                                                        "' must be float32 or float16 [H,W,3]");
  CameraMaps m;
  m.h = spec->shape[0];
  m.w = spec->shape[1];
  auto a = ds.read_array(e.index, pm, begin, end);
  if (!a.ok()) return a.status();
  if (spec->dtype == formats::DType::kFloat32) {
    const auto v = a->as<float>();
    m.xyz.assign(v.begin(), v.end());
  } else {
    const auto v = a->as<uint16_t>();
    m.xyz.resize(v.size());
    for (size_t i = 0; i < v.size(); ++i) m.xyz[i] = formats::half_to_float(v[i]);
  }
  const std::string vs = "pointmap_valid/" + cam;
  if (e.has_stream(vs)) {
    const formats::StreamSpec* vspec = ds.stream(vs);
    if (vspec->dtype != formats::DType::kUInt8 || vspec->shape != std::vector<int64_t>{m.h, m.w})
      return make_error(StatusCode::kInvalidArgument,
                        where(ds, e) + ": camera '" + cam + "': stream '" + vs +
                            "' must be uint8 [H,W] matching '" + pm + "'");
    auto v = ds.read_array(e.index, vs, begin, end);
    if (!v.ok()) return v.status();
    m.valid = std::move(v).value();
  }
  if (source.color) {
    const std::string rs = "rgb/" + cam;
    const formats::StreamSpec* rspec = ds.stream(rs);
    if (rspec == nullptr || !e.has_stream(rs))
      return make_error(StatusCode::kNotFound, where(ds, e) + ": camera '" + cam +
                                                   "' has no stream '" + rs + "' for --color");
    if (rspec->dtype != formats::DType::kUInt8 || rspec->shape != std::vector<int64_t>{m.h, m.w, 3})
      return make_error(StatusCode::kInvalidArgument,
                        where(ds, e) + ": camera '" + cam + "': stream '" + rs +
                            "' must be uint8 [H,W,3] matching '" + pm + "'");
    auto r = ds.read_array(e.index, rs, begin, end);
    if (!r.ok()) return r.status();
    m.rgb = std::move(r).value();
  }
  return m;
}

Result<std::vector<FusedCloud>> fuse_range(const formats::Dataset& ds,
                                           const formats::EpisodeInfo& e, const CloudSource& source,
                                           int64_t begin, int64_t end) {
  const auto cams = cloud_cameras(ds, source);
  if (cams.empty())
    return make_error(StatusCode::kNotFound, where(ds, e) + ": no pointmap/<camera> streams; " +
                                                 "run `pmp preprocess " + ds.path().string() +
                                                 " pointmaps` first");
  std::vector<FusedCloud> clouds(static_cast<size_t>(end - begin));
  for (const auto& cam : cams) {
    auto maps = read_camera(ds, e, cam, source, begin, end);
    if (!maps.ok()) return maps.status();
    const size_t pixels = static_cast<size_t>(maps->h * maps->w);
    const uint8_t* valid = maps->valid.bytes.empty() ? nullptr : maps->valid.bytes.data();
    const uint8_t* rgb = maps->rgb.bytes.empty() ? nullptr : maps->rgb.bytes.data();
    for (size_t t = 0; t < clouds.size(); ++t) {
      FusedCloud& c = clouds[t];
      for (size_t p = 0; p < pixels; ++p) {
        const size_t i = t * pixels + p;
        if (valid != nullptr && valid[i] == 0) continue;
        const float* q = maps->xyz.data() + 3 * i;
        if (!std::isfinite(q[0]) || !std::isfinite(q[1]) || !std::isfinite(q[2])) continue;
        if (source.box) {
          const auto& b = *source.box;
          bool inside = true;
          for (int a = 0; a < 3; ++a)
            inside = inside && q[a] >= float(b.min[size_t(a)]) && q[a] <= float(b.max[size_t(a)]);
          if (!inside) continue;
        }
        c.xyz.insert(c.xyz.end(), q, q + 3);
        if (rgb != nullptr) c.rgb.insert(c.rgb.end(), rgb + 3 * i, rgb + 3 * i + 3);
      }
    }
  }
  return clouds;
}

pmp::Status empty_cloud_error(const formats::Dataset& ds, const formats::EpisodeInfo& e,
                              int64_t step, const CloudSource& source) {
  return make_error(StatusCode::kInvalidArgument, where(ds, e) + ": step " + std::to_string(step) +
                                                      " has no valid points" +
                                                      (source.box ? " inside the box" : ""));
}

formats::StreamSpec cloud_spec(std::string name, std::vector<int64_t> shape,
                               const CloudSource& source, const std::vector<std::string>& cams) {
  formats::StreamSpec s;
  s.name = std::move(name);
  s.dtype = formats::DType::kFloat32;
  s.shape = std::move(shape);
  s.codec = formats::Codec::kZstd;
  s.filter = formats::Filter::kShuffle;
  s.attrs = {{"unit", "m"}, {"frame", "world"}, {"cameras", cams}};
  if (source.box)
    s.attrs["box"] = {source.box->min[0], source.box->min[1], source.box->min[2],
                      source.box->max[0], source.box->max[1], source.box->max[2]};
  return s;
}

pmp::Status check_source(const formats::Dataset& ds, const CloudSource& source) {
  if (source.box) {
    const auto& b = *source.box;
    if (!(b.min[0] <= b.max[0] && b.min[1] <= b.max[1] && b.min[2] <= b.max[2]))
      return make_error(StatusCode::kInvalidArgument,
                        "box must be xmin,ymin,zmin,xmax,ymax,zmax with min <= max");
  }
  const auto cams = cloud_cameras(ds, source);
  if (cams.empty())
    return make_error(StatusCode::kNotFound,
                      "dataset " + ds.path().string() +
                          ": no pointmap/<camera> streams; run `pmp preprocess " +
                          ds.path().string() + " pointmaps` first");
  for (const auto& cam : cams)
    if (ds.stream("pointmap/" + cam) == nullptr)
      return make_error(StatusCode::kNotFound, "dataset " + ds.path().string() + ": camera '" +
                                                   cam + "' has no stream 'pointmap/" + cam +
                                                   "'; run `pmp preprocess " + ds.path().string() +
                                                   " pointmaps` first");
  return pmp::OkStatus();
}

}  // namespace

Result<std::vector<FusedCloud>> fuse_episode_clouds(const formats::Dataset& dataset,
                                                    const formats::EpisodeInfo& episode,
                                                    const CloudSource& source) {
  return fuse_range(dataset, episode, source, 0, episode.num_steps);
}

Result<FusedCloud> fuse_step_cloud(const formats::Dataset& dataset,
                                   const formats::EpisodeInfo& episode, int64_t step,
                                   const CloudSource& source) {
  if (step < 0 || step >= episode.num_steps)
    return make_error(StatusCode::kInvalidArgument, where(dataset, episode) + ": no step " +
                                                        std::to_string(step) + " (it has " +
                                                        std::to_string(episode.num_steps) + ")");
  auto c = fuse_range(dataset, episode, source, step, step + 1);
  if (!c.ok()) return c.status();
  return std::move(c->front());
}

Result<std::vector<int64_t>> fps_padded(std::span<const float> xyz, int64_t n) {
  const auto m = static_cast<int64_t>(xyz.size() / 3);
  if (m == 0) return make_error(StatusCode::kInvalidArgument, "the cloud has no points");
  auto sel = farthest_point_sampling(xyz, std::min(n, m), 0);
  if (!sel.ok()) return sel.status();
  for (int64_t i = m; i < n; ++i) sel->push_back((*sel)[static_cast<size_t>(i % m)]);
  return sel;
}

Result<int64_t> add_pointcloud_stream(const std::filesystem::path& dataset,
                                      const PointCloudOptions& options) {
  if (options.points < 1)
    return make_error(StatusCode::kInvalidArgument, "--points must be at least 1");
  auto ds = formats::Dataset::open(dataset);
  if (!ds.ok()) return ds.status();
  PMP_RETURN_IF_ERROR(check_source(**ds, options.source));
  const int64_t n = options.points;
  const int64_t cols = options.source.color ? 6 : 3;
  const auto spec =
      cloud_spec("pointcloud", {n, cols}, options.source, cloud_cameras(**ds, options.source));
  auto compute = [&](const formats::Dataset& d,
                     const formats::EpisodeInfo& e) -> Result<EpisodeOutputs> {
    auto clouds = fuse_episode_clouds(d, e, options.source);
    if (!clouds.ok()) return clouds.status();
    formats::Array out;
    out.dtype = formats::DType::kFloat32;
    out.shape = {e.num_steps, n, cols};
    out.bytes.resize(static_cast<size_t>(e.num_steps * n * cols) * sizeof(float));
    auto o = out.as_mutable<float>();
    for (int64_t t = 0; t < e.num_steps; ++t) {
      const FusedCloud& c = (*clouds)[static_cast<size_t>(t)];
      if (c.size() == 0) return empty_cloud_error(d, e, t, options.source);
      auto sel = fps_padded(c.xyz, n);
      if (!sel.ok())
        return make_error(sel.status().code, where(d, e) + ": step " + std::to_string(t) + ": " +
                                                 sel.status().message);
      for (int64_t i = 0; i < n; ++i) {
        const auto s = static_cast<size_t>((*sel)[static_cast<size_t>(i)]);
        float* row = o.data() + static_cast<size_t>((t * n + i) * cols);
        for (int a = 0; a < 3; ++a) row[a] = c.xyz[3 * s + static_cast<size_t>(a)];
        if (cols == 6)
          for (int a = 0; a < 3; ++a)
            row[3 + a] = float(c.rgb[3 * s + static_cast<size_t>(a)]) / 255.0f;
      }
    }
    EpisodeOutputs eo;
    eo.streams.emplace("pointcloud", std::move(out));
    return eo;
  };
  PipelineOptions po;
  po.writer = "pmp preprocess pointcloud";
  po.progress = options.progress;
  return add_streams(dataset, {spec}, compute, po);
}

Result<int64_t> add_patch_streams(const std::filesystem::path& dataset,
                                  const PatchOptions& options) {
  if (options.centers < 1 || options.k < 1)
    return make_error(StatusCode::kInvalidArgument, "--centers and --k must be at least 1");
  auto ds = formats::Dataset::open(dataset);
  if (!ds.ok()) return ds.status();
  CloudSource source = options.source;
  source.color = false;
  PMP_RETURN_IF_ERROR(check_source(**ds, source));
  const int64_t nc = options.centers, k = options.k;
  const auto cams = cloud_cameras(**ds, source);
  const std::vector<formats::StreamSpec> specs = {
      cloud_spec("patch_centers", {nc, 3}, source, cams),
      cloud_spec("patches", {nc, k, 3}, source, cams)};
  auto compute = [&](const formats::Dataset& d,
                     const formats::EpisodeInfo& e) -> Result<EpisodeOutputs> {
    auto clouds = fuse_episode_clouds(d, e, source);
    if (!clouds.ok()) return clouds.status();
    formats::Array centers, patches;
    centers.dtype = patches.dtype = formats::DType::kFloat32;
    centers.shape = {e.num_steps, nc, 3};
    patches.shape = {e.num_steps, nc, k, 3};
    centers.bytes.resize(static_cast<size_t>(e.num_steps * nc * 3) * sizeof(float));
    patches.bytes.resize(static_cast<size_t>(e.num_steps * nc * k * 3) * sizeof(float));
    auto co = centers.as_mutable<float>();
    auto po = patches.as_mutable<float>();
    for (int64_t t = 0; t < e.num_steps; ++t) {
      const FusedCloud& c = (*clouds)[static_cast<size_t>(t)];
      if (c.size() == 0) return empty_cloud_error(d, e, t, source);
      auto sel = fps_padded(c.xyz, nc);
      if (!sel.ok()) return sel.status();
      std::vector<float> q(static_cast<size_t>(nc * 3));
      for (size_t i = 0; i < static_cast<size_t>(nc); ++i)
        for (size_t a = 0; a < 3; ++a) q[3 * i + a] = c.xyz[3 * static_cast<size_t>((*sel)[i]) + a];
      const int64_t kk = std::min(k, c.size());
      auto nn = knn(c.xyz, q, kk);
      if (!nn.ok()) return nn.status();
      std::copy(q.begin(), q.end(), co.begin() + t * nc * 3);
      for (int64_t i = 0; i < nc; ++i)
        for (int64_t j = 0; j < k; ++j) {
          const auto s = static_cast<size_t>((*nn)[static_cast<size_t>(i * kk + j % kk)]);
          float* row = po.data() + static_cast<size_t>(((t * nc + i) * k + j) * 3);
          for (size_t a = 0; a < 3; ++a)
            row[a] = c.xyz[3 * s + a] - q[3 * static_cast<size_t>(i) + a];
        }
    }
    EpisodeOutputs eo;
    eo.streams.emplace("patch_centers", std::move(centers));
    eo.streams.emplace("patches", std::move(patches));
    return eo;
  };
  PipelineOptions po;
  po.writer = "pmp preprocess patches";
  po.progress = options.progress;
  return add_streams(dataset, specs, compute, po);
}

}  // namespace pmp::preprocess
