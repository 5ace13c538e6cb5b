// Loader: key plans, sample assembly and collation, and the worker pool that produces
// batches in order.
#include "pmp/datasets/loader.hpp"

#include <sys/mman.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <map>
#include <mutex>
#include <new>
#include <thread>

#include "block_cache.hpp"
#include "pmp/core/error.hpp"
#include "pmp/core/random.hpp"
#include "pmp/core/text.hpp"
#include "pmp/datasets/augment.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/preprocess/pointmap.hpp"

namespace pmp::datasets {

namespace {

using formats::BlockRef;
using formats::DType;
using formats::EpisodeInfo;
using formats::StreamSpec;

constexpr size_t kAlign = 64;  // bytes; every tensor starts on a cache line (and AVX-512 load)

size_t align_up(size_t n) { return (n + kAlign - 1) / kAlign * kAlign; }

/// How stored step bytes become delivered step bytes.
enum class Convert { kCopy, kHalfToFloat, kDoubleToFloat, kDepthToMetres };

/// What a key reads.
enum class Source {
  kStored,         ///< the stream itself
  kPointmap,       ///< pointmap/<cam> from depth/<cam>, extrinsics/<cam>, intrinsics
  kPointmapValid,  ///< pointmap_valid/<cam> from the same
};

/// Everything fixed about one key, resolved against the dataset once.
struct Plan {
  KeyLayout layout;
  Source source = Source::kStored;
  std::string stream;  ///< stored stream read (the depth stream for on-the-fly point maps)
  int stream_id = 0;
  const StreamSpec* spec = nullptr;
  std::string extrinsics;  ///< on-the-fly only
  int extrinsics_id = 0;
  const StreamSpec* extrinsics_spec = nullptr;
  Convert convert = Convert::kCopy;
  float depth_scale = 1;  ///< metres per unit of uint16 depth
  size_t out_step_bytes = 0;
  // Image keys ("<kind>/<cam>" with per-step shape [H, W] or [H, W, C]) take the camera's shift.
  bool image = false, rgb = false, points = false;
  std::string camera;
  int height = 0, width = 0;
  size_t pixel_bytes = 0;
  bool normalized = false;
  bool blank = false;                 ///< LoaderConfig::blank: delivered as zeros
  size_t offset = 0, pad_offset = 0;  ///< of its tensor and its pad mask in a batch's storage
};

/// Batch buffers of at least this size are 2 MiB aligned and asked to use transparent huge
/// pages: a 90 MB batch then faults in with ~45 faults instead of ~22000 (measured: the
/// first batches of a run spent a quarter of their time in page faults).
constexpr size_t kHugePage = size_t{2} << 20;

void* allocate_arena(size_t bytes) {
  if (bytes < 2 * kHugePage) return ::operator new(bytes, std::align_val_t(kAlign));
  const size_t rounded = (bytes + kHugePage - 1) / kHugePage * kHugePage;
  void* p = ::operator new(rounded, std::align_val_t(kHugePage));
  (void)::madvise(p, rounded, MADV_HUGEPAGE);  // advisory: fine if THP is off
  return p;
}

void free_arena(void* p, size_t bytes) {
  if (bytes < 2 * kHugePage)
    ::operator delete(p, std::align_val_t(kAlign));
  else
    ::operator delete(p, std::align_val_t(kHugePage));
}

/// Recycles batch buffers: a fresh multi-MiB allocation per batch would page-fault its way
/// in on every batch, a recycled one is already mapped.
class ArenaPool : public std::enable_shared_from_this<ArenaPool> {
 public:
  ArenaPool(size_t bytes, size_t keep) : bytes_(std::max<size_t>(bytes, kAlign)), keep_(keep) {}
  ~ArenaPool() {
    for (void* p : free_) free_arena(p, bytes_);
  }
  std::shared_ptr<void> acquire() {
    void* p = nullptr;
    {
      std::lock_guard lock(mutex_);
      if (!free_.empty()) {
        p = free_.back();
        free_.pop_back();
      }
    }
    if (!p) p = allocate_arena(bytes_);
    std::weak_ptr<ArenaPool> weak = weak_from_this();
    return std::shared_ptr<void>(p, [weak, bytes = bytes_](void* q) {
      if (auto pool = weak.lock()) {
        std::lock_guard lock(pool->mutex_);
        if (pool->free_.size() < pool->keep_) {
          pool->free_.push_back(q);
          return;
        }
      }
      free_arena(q, bytes);
    });
  }

 private:
  size_t bytes_, keep_;
  std::mutex mutex_;
  std::vector<void*> free_;
};

/// One batch to assemble: positions [first, first + count) of the rank's slice of `order`.
struct Job {
  int64_t ticket = 0;
  std::shared_ptr<const EpochOrder> order;
  int64_t epoch = 0, index = 0, first = 0, count = 0;
  bool last = false;
};

/// Per-worker buffers, reused across batches.
struct Scratch {
  std::vector<int64_t> flat;
  std::vector<uint8_t> image;
  std::vector<float> points;
  std::vector<uint8_t> valid;
  std::vector<float> state;  ///< the raw state row relative actions are taken against
};

bool is_image_kind(const std::string& kind) { return kind != "extrinsics" && !kind.empty(); }

}  // namespace

int64_t Tensor::elements() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

const Tensor& Batch::at(std::string_view key) const {
  auto it = tensors.find(key);
  if (it == tensors.end()) {
    std::string present;
    for (const auto& [k, _] : tensors) present += (present.empty() ? "" : ", ") + k;
    throw std::out_of_range("batch has no key '" + std::string(key) + "' (keys: " + present + ")");
  }
  return it->second;
}

struct Loader::Impl {
  std::shared_ptr<const formats::Dataset> ds;
  LoaderConfig cfg;
  std::vector<Plan> plans;
  std::vector<KeyLayout> layout;
  std::vector<std::string> stream_names;  ///< by stream id
  std::shared_ptr<const SampleIndex> index;
  int window_chunks = 1;  ///< kChunkBuffer window, chunks (cfg.shuffle_chunks or sized)
  ShardRange shard;
  int64_t total = 0;
  Normalization norm;
  /// relative_actions: the plans of the action and of the state key (indices into plans).
  size_t action_plan = 0, state_plan = 0;
  int64_t embedding_dims = 0;
  size_t embedding_offset = 0, language_pad_offset = 0, arena_bytes = 0;
  std::unique_ptr<detail::BlockCache> cache;
  std::shared_ptr<ArenaPool> pool;

  // Scheduling, under `mutex`. Tickets number batches in delivery order.
  mutable std::mutex mutex;
  std::condition_variable work_cv, result_cv;
  int64_t issued = 0, consumed = 0;
  int64_t issue_epoch = 0, issue_sample = 0, issue_index = 0;
  std::shared_ptr<const EpochOrder> issue_order;
  bool issuing_done = false, stop = false;
  std::map<int64_t, Result<Batch>> results;
  std::optional<LoaderError> error;
  Position position;
  std::vector<std::thread> threads;

  std::atomic<int64_t> batches{0}, samples{0}, batch_bytes{0};
  double wait_s = 0;  // under mutex

  int stream_id(const std::string& name) {
    for (size_t i = 0; i < stream_names.size(); ++i)
      if (stream_names[i] == name) return int(i);
    stream_names.push_back(name);
    return int(stream_names.size() - 1);
  }

  /// shuffle_chunks 0: 2 x batch_size units, as far as half the cache holds them decoded
  /// (the other half serves the window before, while prefetched batches straddle both), and
  /// at least 4. A unit's decoded size is the mean over the selected episodes of every
  /// read stream's bytes.
  int sized_window(const std::vector<int64_t>& episodes) const {
    double bytes = 0;
    for (int64_t e : episodes)
      for (const Plan& p : plans)
        bytes += double(ds->episodes().num_steps(size_t(e))) * double(p.spec->step_bytes());
    const double per_unit = bytes / double(std::max<size_t>(1, index->units().size()));
    const double fits = per_unit > 0 ? 0.5 * double(cfg.cache_bytes) / per_unit : 1e9;
    const double want = 2.0 * cfg.batch_size;
    return int(std::max(4.0, std::min(want, std::floor(fits))));
  }

  std::string who() const { return "dataset " + ds->path().string(); }
  std::string who(const EpisodeInfo& e) const { return formats::episode_context(*ds, e); }

  Status build_plans(const std::vector<int64_t>& episodes);
  Status build_normalization();
  Status build_relative_actions();
  /// actions: `steps` rows of the action key (raw units); subtracts the state at `step`.
  Status make_actions_relative(const EpisodeInfo& e, int64_t step, uint8_t* actions, size_t steps,
                               Scratch& scratch);
  void build_layout();
  Status check_position(const Position& p);

  // --- Scheduling ---
  bool next_job(Job& job);
  void worker();
  Result<Batch> assemble(const Job& job, Scratch& scratch);
  Status assemble_sample(Batch& b, size_t i, Scratch& scratch);
  Status produce(const Plan& p, const EpisodeInfo& e, int64_t step, uint8_t* dst, Scratch& scratch);
  Result<const uint8_t*> step_data(const EpisodeInfo& e, const std::string& stream, int id,
                                   int64_t step, size_t step_bytes, detail::BlockCache::Data& hold);
  void augment(const Plan& p, uint8_t* base, size_t steps, uint64_t seed, Scratch& scratch) const;
};

// --- Plans ------------------------------------------------------------------------------------

Status Loader::Impl::build_plans(const std::vector<int64_t>& episodes) {
  const auto& all = ds->episodes();
  for (const KeyConfig& k : cfg.keys()) {
    Plan p;
    p.layout.key = k.stream;
    p.layout.offsets = k.offsets;
    const auto slash = k.stream.find('/');
    const std::string kind = slash == std::string::npos ? "" : k.stream.substr(0, slash);
    p.camera = slash == std::string::npos ? "" : k.stream.substr(slash + 1);
    const StreamSpec* spec = ds->stream(k.stream);
    const bool pointmap_key = kind == "pointmap" || kind == "pointmap_valid";
    const bool on_the_fly =
        pointmap_key && (cfg.pointmaps == PointmapSource::kOnTheFly ||
                         (cfg.pointmaps == PointmapSource::kAuto && spec == nullptr));
    if (!on_the_fly && !spec)
      return make_error(StatusCode::kNotFound,
                        who() + ": loader key '" + k.stream + "': no such stream" +
                            (pointmap_key ? " (pointmaps is \"stored\"; \"auto\" computes it "
                                            "from depth)"
                                          : ""));
    if (on_the_fly) {
      p.source = kind == "pointmap" ? Source::kPointmap : Source::kPointmapValid;
      p.layout.on_the_fly = true;
      p.stream = "depth/" + p.camera;
      p.extrinsics = "extrinsics/" + p.camera;
      p.spec = ds->stream(p.stream);
      p.extrinsics_spec = ds->stream(p.extrinsics);
      auto missing = [&](const std::string& what) {
        return make_error(StatusCode::kNotFound, who() + ": loader key '" + k.stream +
                                                     "' is computed on the fly and needs " + what);
      };
      if (!p.spec || p.spec->shape.size() != 2 ||
          (p.spec->dtype != DType::kFloat32 && p.spec->dtype != DType::kUInt16))
        return missing("a float32 or uint16 [H,W] stream '" + p.stream + "'");
      if (p.spec->dtype == DType::kUInt16 && !p.spec->attrs.contains("depth_scale"))
        return missing("attrs.depth_scale on uint16 stream '" + p.stream + "'");
      if (!p.extrinsics_spec || p.extrinsics_spec->shape != std::vector<int64_t>{4, 4} ||
          (p.extrinsics_spec->dtype != DType::kFloat64 &&
           p.extrinsics_spec->dtype != DType::kFloat32))
        return missing("a float32 or float64 [4,4] stream '" + p.extrinsics + "'");
      const int64_t h = p.spec->shape[0], w = p.spec->shape[1];
      for (int64_t i : episodes) {
        const EpisodeInfo& e = all[size_t(i)];
        for (const auto& s : {p.stream, p.extrinsics})
          if (!e.has_stream(s))
            return make_error(StatusCode::kNotFound, who(e) + " has no stream '" + s +
                                                         "' (for loader key '" + k.stream + "')");
        auto cam = e.cameras.find(p.camera);
        if (cam == e.cameras.end())
          return make_error(StatusCode::kNotFound, who(e) + " has no intrinsics of camera '" +
                                                       p.camera + "' (for loader key '" + k.stream +
                                                       "')");
        if (cam->second.width != w || cam->second.height != h || !(cam->second.fx > 0) ||
            !(cam->second.fy > 0) ||
            (cam->second.convention != "opencv" && cam->second.convention != "opengl"))
          return make_error(StatusCode::kInvalidArgument,
                            who(e) + ": intrinsics of camera '" + p.camera + "' (" +
                                std::to_string(cam->second.width) + "x" +
                                std::to_string(cam->second.height) + ", convention '" +
                                cam->second.convention + "') do not fit stream '" + p.stream +
                                "' " + shape_text(p.spec->shape));
      }
      p.layout.dtype = p.source == Source::kPointmap ? DType::kFloat32 : DType::kUInt8;
      p.layout.step_shape = p.source == Source::kPointmap ? std::vector<int64_t>{h, w, 3}
                                                          : std::vector<int64_t>{h, w};
      if (p.spec->dtype == DType::kUInt16) p.depth_scale = p.spec->attrs.value("depth_scale", 1.0f);
      p.extrinsics_id = stream_id(p.extrinsics);
    } else {
      p.stream = k.stream;
      p.spec = spec;
      for (int64_t i : episodes)
        if (!all[size_t(i)].has_stream(p.stream))
          return make_error(StatusCode::kNotFound, who(all[size_t(i)]) + " has no stream '" +
                                                       p.stream + "' (loader key '" + k.stream +
                                                       "')");
      p.layout.step_shape = spec->shape;
      p.layout.dtype = spec->dtype;
      if (spec->dtype == DType::kFloat16) p.convert = Convert::kHalfToFloat;
      if (spec->dtype == DType::kFloat64) p.convert = Convert::kDoubleToFloat;
      if (kind.rfind("depth", 0) == 0 && spec->dtype == DType::kUInt16 &&
          spec->attrs.contains("depth_scale")) {
        p.convert = Convert::kDepthToMetres;
        p.depth_scale = spec->attrs.value("depth_scale", 1.0f);
      }
      if (p.convert != Convert::kCopy) p.layout.dtype = DType::kFloat32;
    }
    p.stream_id = stream_id(p.stream);
    int64_t elements = 1;
    for (int64_t d : p.layout.step_shape) elements *= d;
    p.out_step_bytes = size_t(elements) * formats::dtype_size(p.layout.dtype);
    const auto& shape = p.layout.step_shape;
    if (!p.camera.empty() && is_image_kind(kind) && (shape.size() == 2 || shape.size() == 3)) {
      p.image = true;
      p.height = int(shape[0]);
      p.width = int(shape[1]);
      p.pixel_bytes = p.out_step_bytes / size_t(shape[0] * shape[1]);
      p.rgb =
          kind == "rgb" && p.layout.dtype == DType::kUInt8 && shape.size() == 3 && shape[2] == 3;
      p.points = kind == "pointmap" && p.layout.dtype == DType::kFloat32 && shape.size() == 3 &&
                 shape[2] == 3;
    }
    plans.push_back(std::move(p));
  }
  return OkStatus();
}

Status Loader::Impl::build_normalization() {
  // Only float32 keys can be normalised: those `normalize` names and, under `workspace`, the
  // point maps (a float16 one, say). Checked before the statistics are read, so that the error
  // names the setting.
  for (const Plan& p : plans) {
    const std::string& key = p.layout.key;
    const auto it = cfg.normalize.find(key);
    const bool by_stats = it != cfg.normalize.end() && it->second != NormMode::kNone;
    const bool by_box = cfg.workspace && is_pointmap_key(key);
    if ((by_stats || by_box) && p.layout.dtype != DType::kFloat32)
      return make_error(StatusCode::kInvalidArgument,
                        who() + ": loader config '" +
                            (by_box ? "workspace' for '" + key : "normalize." + key) +
                            "': key is " + std::string(formats::dtype_name(p.layout.dtype)) +
                            "; only float keys are normalised");
  }
  auto loaded = Normalization::for_reader(*ds, cfg);
  if (!loaded.ok()) return loaded.status();
  norm = std::move(loaded).value();
  for (Plan& p : plans) {
    if (!norm.has(p.layout.key)) continue;
    const size_t d = norm.dims(p.layout.key);
    const auto& shape = p.layout.step_shape;
    const int64_t last = shape.empty() ? 1 : shape.back();
    if (int64_t(d) != last)
      return make_error(StatusCode::kInvalidArgument,
                        who() + ": loader key '" + p.layout.key + "': stored normalizer has " +
                            std::to_string(d) + " dimensions, the stream's rows have " +
                            std::to_string(last));
    p.normalized = true;
  }
  return OkStatus();
}

Status Loader::Impl::build_relative_actions() {
  const auto n = int64_t(cfg.relative_actions);
  if (n == 0) return OkStatus();
  auto bad = [&](const std::string& why) {
    return make_error(
        StatusCode::kInvalidArgument,
        who() + ": loader config 'relative_actions' = " + std::to_string(n) + ": " + why);
  };
  bool found_action = false, found_state = false;
  for (size_t i = 0; i < plans.size(); ++i) {
    const KeyLayout& l = plans[i].layout;
    const bool vector = l.dtype == DType::kFloat32 && l.step_shape.size() == 1;
    if (l.key == cfg.action && !found_action) {
      if (!vector || l.step_shape[0] < n)
        return bad("action '" + cfg.action + "' must be a float vector of at least " +
                   std::to_string(n) + " values, is " + shape_text(l.step_shape));
      action_plan = i;
      found_action = true;
    } else if (l.key == "state" && !found_state) {
      if (!vector || l.step_shape[0] < n)
        return bad("'state' must be a float vector of at least " + std::to_string(n) +
                   " values, is " + shape_text(l.step_shape));
      if (std::find(l.offsets.begin(), l.offsets.end(), 0) == l.offsets.end())
        return bad("'state' is not read at the sample's step (offset 0)");
      state_plan = i;
      found_state = true;
    }
  }
  if (!found_action || !found_state) return bad("needs both the action and 'state' keys");
  return OkStatus();
}

Status Loader::Impl::make_actions_relative(const EpisodeInfo& e, int64_t step, uint8_t* actions,
                                           size_t steps, Scratch& scratch) {
  const Plan& s = plans[state_plan];
  scratch.state.resize(s.out_step_bytes / sizeof(float));
  // Read again rather than taken from the state key: that one is normalised by now.
  PMP_RETURN_IF_ERROR(
      produce(s, e, step, reinterpret_cast<uint8_t*>(scratch.state.data()), scratch));
  const auto a_dims = size_t(plans[action_plan].layout.step_shape[0]);
  auto* a = reinterpret_cast<float*>(actions);
  for (size_t j = 0; j < steps; ++j)
    for (size_t d = 0; d < size_t(cfg.relative_actions); ++d) a[j * a_dims + d] -= scratch.state[d];
  return OkStatus();
}

void Loader::Impl::build_layout() {
  const auto b = size_t(cfg.batch_size);
  size_t at = 0;
  for (Plan& p : plans) {
    layout.push_back(p.layout);
    const size_t steps = p.layout.offsets.size();
    p.offset = at;
    at += align_up(b * steps * p.out_step_bytes);
    p.pad_offset = at;
    at += align_up(b * steps);
  }
  if (cfg.language) {
    embedding_offset = at;
    at += align_up(b * size_t(embedding_dims) * sizeof(float));
    language_pad_offset = at;
    at += align_up(b);
  }
  arena_bytes = at;
}

Status Loader::Impl::check_position(const Position& p) {
  if (p.seed != cfg.seed)
    return make_error(StatusCode::kInvalidArgument,
                      "loader: position seed " + std::to_string(p.seed) +
                          " differs from the config seed " + std::to_string(cfg.seed));
  if (p.sample_in_epoch > shard.size())
    return make_error(StatusCode::kInvalidArgument,
                      "loader: position sample_in_epoch " + std::to_string(p.sample_in_epoch) +
                          " is past this rank's " + std::to_string(shard.size()) +
                          " samples per epoch");
  return OkStatus();
}

// --- Scheduling -------------------------------------------------------------------------------

bool Loader::Impl::next_job(Job& job) {
  const auto b = int64_t(cfg.batch_size);
  const int64_t n = shard.size();
  while (!issuing_done) {
    if (cfg.epochs > 0 && issue_epoch >= cfg.epochs) {
      issuing_done = true;
      break;
    }
    const int64_t count = std::min(b, n - issue_sample);
    if (count <= 0 || (cfg.drop_last && count < b)) {
      ++issue_epoch;
      issue_sample = issue_index = 0;
      issue_order.reset();
      continue;
    }
    if (!issue_order)
      issue_order =
          std::make_shared<EpochOrder>(index, cfg.shuffle, window_chunks, cfg.seed, issue_epoch);
    job.ticket = issued++;
    job.order = issue_order;
    job.epoch = issue_epoch;
    job.index = issue_index++;
    job.first = issue_sample;
    job.count = count;
    issue_sample += count;
    const int64_t left = n - issue_sample;
    job.last = left == 0 || (cfg.drop_last && left < b);
    return true;
  }
  return false;
}

void Loader::Impl::worker() {
  Scratch scratch;
  for (;;) {
    Job job;
    {
      std::unique_lock lock(mutex);
      work_cv.wait(
          lock, [&] { return stop || issuing_done || issued < consumed + cfg.prefetch_batches; });
      if (stop) return;
      if (!next_job(job)) {
        lock.unlock();
        result_cv.notify_all();  // the consumer may be waiting to learn that nothing follows
        return;
      }
    }
    Result<Batch> r = [&]() -> Result<Batch> {
      try {
        return assemble(job, scratch);
      } catch (...) {  // bad_alloc becomes kOutOfMemory, not an I/O error
        const Status s = status_of_current_exception();
        return make_error(s.code, "loader worker: " + s.message);
      }
    }();
    {
      std::lock_guard lock(mutex);
      if (!r.ok()) issuing_done = true;  // stop after the failed batch; earlier ones finish
      results.emplace(job.ticket, std::move(r));
    }
    result_cv.notify_all();
    work_cv.notify_all();
  }
}

// --- Assembly ---------------------------------------------------------------------------------

Result<const uint8_t*> Loader::Impl::step_data(const EpisodeInfo& e, const std::string& stream,
                                               int id, int64_t step, size_t step_bytes,
                                               detail::BlockCache::Data& hold) {
  const auto& blocks = e.blocks.find(stream)->second;  // presence checked by build_plans
  auto it = std::upper_bound(blocks.begin(), blocks.end(), step,
                             [](int64_t s, const BlockRef& b) { return s < b.end; });
  if (it == blocks.end() || it->begin > step)
    return make_error(StatusCode::kCorrupt, who(e) + ", stream '" + stream +
                                                "': no block holds step " + std::to_string(step));
  auto data = cache->get(*ds, e.index, id, stream, size_t(it - blocks.begin()), *it);
  if (!data.ok()) return data.status();
  hold = std::move(data).value();
  return hold.get() + size_t(step - it->begin) * step_bytes;
}

Status Loader::Impl::produce(const Plan& p, const EpisodeInfo& e, int64_t step, uint8_t* dst,
                             Scratch& s) {
  detail::BlockCache::Data hold, hold_pose;
  const auto in_bytes = size_t(p.spec->step_bytes());
  auto data = step_data(e, p.stream, p.stream_id, step, in_bytes, hold);
  if (!data.ok()) return data.status();
  const uint8_t* in = *data;
  if (p.source == Source::kStored) {
    const size_t n = in_bytes / formats::dtype_size(p.spec->dtype);
    auto* out = reinterpret_cast<float*>(dst);
    switch (p.convert) {
      case Convert::kCopy:
        std::memcpy(dst, in, in_bytes);
        break;
      case Convert::kHalfToFloat:
        for (size_t i = 0; i < n; ++i) {
          uint16_t h;
          std::memcpy(&h, in + 2 * i, 2);
          out[i] = formats::half_to_float(h);
        }
        break;
      case Convert::kDoubleToFloat:
        for (size_t i = 0; i < n; ++i) {
          double d;
          std::memcpy(&d, in + 8 * i, 8);
          out[i] = float(d);
        }
        break;
      case Convert::kDepthToMetres:
        for (size_t i = 0; i < n; ++i) {
          uint16_t d;
          std::memcpy(&d, in + 2 * i, 2);
          out[i] = float(d) * p.depth_scale;
        }
        break;
    }
    return OkStatus();
  }

  // On the fly: unproject this step's depth with its pose, as `pmp preprocess pointmaps` does.
  const auto pose_bytes = size_t(p.extrinsics_spec->step_bytes());
  auto pose_data = step_data(e, p.extrinsics, p.extrinsics_id, step, pose_bytes, hold_pose);
  if (!pose_data.ok()) return pose_data.status();
  Pose pose;
  for (size_t i = 0; i < 16; ++i) {
    if (p.extrinsics_spec->dtype == DType::kFloat64) {
      std::memcpy(&pose[i], *pose_data + 8 * i, 8);
    } else {
      float f;
      std::memcpy(&f, *pose_data + 4 * i, 4);
      pose[i] = f;
    }
    if (!std::isfinite(pose[i]))
      return make_error(StatusCode::kCorrupt, who(e) + ", stream '" + p.extrinsics + "' step " +
                                                  std::to_string(step) + " is not finite");
  }
  const formats::Intrinsics& k = e.cameras.at(p.camera);
  preprocess::UnprojectOptions o;
  o.min_depth = cfg.min_depth;
  o.max_depth = cfg.max_depth;
  o.depth_scale = p.depth_scale;
  const size_t pixels = size_t(p.height) * size_t(p.width);
  void* points = dst;
  uint8_t* valid = dst;
  if (p.source == Source::kPointmap) {
    s.valid.resize(pixels);
    valid = s.valid.data();
  } else {
    s.points.resize(3 * pixels);
    points = s.points.data();
  }
  if (p.spec->dtype == DType::kFloat32)
    preprocess::unproject_depth(reinterpret_cast<const float*>(in), k, pose, o, points, valid);
  else
    preprocess::unproject_depth(reinterpret_cast<const uint16_t*>(in), k, pose, o, points, valid);
  return OkStatus();
}

void Loader::Impl::augment(const Plan& p, uint8_t* base, size_t steps, uint64_t seed,
                           Scratch& s) const {
  const AugmentConfig& a = cfg.augment;
  const auto pixels = int64_t(p.height) * p.width;
  const int pad = a.pad_for(p.camera);
  if (pad > 0) {
    const ShiftOffset offset = draw_shift(seed, p.camera, pad);
    s.image.resize(p.out_step_bytes);
    for (size_t j = 0; j < steps; ++j) {
      uint8_t* frame = base + j * p.out_step_bytes;
      std::memcpy(s.image.data(), frame, p.out_step_bytes);
      shift_image(s.image.data(), frame, p.height, p.width, p.pixel_bytes, pad, offset);
    }
  }
  if (p.rgb && (a.brightness > 0 || a.contrast > 0 || a.saturation > 0)) {
    const ColorJitter jitter = draw_jitter(seed, p.camera, a);
    for (size_t j = 0; j < steps; ++j) jitter_rgb(base + j * p.out_step_bytes, pixels, jitter);
  }
  if (p.points && a.point_noise_std > 0) {
    for (size_t j = 0; j < steps; ++j)
      add_point_noise(reinterpret_cast<float*>(base + j * p.out_step_bytes), pixels,
                      a.point_noise_std,
                      pmp::mix(seed, (uint64_t(p.stream_id) << 32) + uint64_t(j)));
  }
}

Status Loader::Impl::assemble_sample(Batch& b, size_t i, Scratch& scratch) {
  const SampleRef ref = b.samples[i];
  const EpisodeInfo& e = ds->episodes()[size_t(ref.episode)];
  const uint64_t seed = sample_seed(cfg.seed, b.epoch, b.flat_samples[i]);
  auto* storage = static_cast<uint8_t*>(b.storage.get());
  for (const Plan& p : plans) {
    const size_t steps = p.layout.offsets.size();
    uint8_t* base = storage + p.offset + i * steps * p.out_step_bytes;
    uint8_t* pads = storage + p.pad_offset + i * steps;
    for (size_t j = 0; j < steps; ++j) {
      const int64_t want = ref.step + p.layout.offsets[j];
      const int64_t step = std::clamp<int64_t>(want, 0, e.num_steps - 1);
      pads[j] = want != step ? 1 : 0;
      PMP_RETURN_IF_ERROR(produce(p, e, step, base + j * p.out_step_bytes, scratch));
    }
    if (p.image) augment(p, base, steps, seed, scratch);
    if (cfg.relative_actions > 0 && &p == &plans[action_plan])
      PMP_RETURN_IF_ERROR(make_actions_relative(e, ref.step, base, steps, scratch));
    if (p.normalized)
      norm.apply(p.layout.key, {reinterpret_cast<float*>(base), steps * p.out_step_bytes / 4});
    if (p.blank) std::memset(base, 0, steps * p.out_step_bytes);
  }
  if (cfg.language) {
    const formats::LanguageSegment* seg = covering_segment(e, ref.step);
    b.text[i] = seg ? seg->text : std::string();
    b.task[i] = seg ? seg->task : std::string();
    storage[language_pad_offset + i] = seg ? 0 : 1;
    if (embedding_dims > 0) {
      auto* emb = reinterpret_cast<float*>(storage + embedding_offset) + i * size_t(embedding_dims);
      if (seg && int64_t(seg->embedding.size()) == embedding_dims)
        std::memcpy(emb, seg->embedding.data(), size_t(embedding_dims) * sizeof(float));
      else
        std::fill(emb, emb + embedding_dims, 0.0f);
    }
  }
  return OkStatus();
}

Result<Batch> Loader::Impl::assemble(const Job& job, Scratch& scratch) {
  Batch b;
  b.epoch = job.epoch;
  b.index = job.index;
  b.first_sample = job.first;
  b.size = job.count;
  b.last_in_epoch = job.last;
  const auto n = size_t(job.count);
  b.flat_samples.resize(n);
  job.order->fill(shard.begin + job.first, b.flat_samples);
  b.samples.resize(n);
  for (size_t i = 0; i < n; ++i) b.samples[i] = index->at(b.flat_samples[i]);
  b.storage = pool->acquire();
  auto* storage = static_cast<uint8_t*>(b.storage.get());
  int64_t bytes = 0;
  auto add = [&](const std::string& key, DType dtype, std::vector<int64_t> shape, size_t offset) {
    Tensor t;
    t.dtype = dtype;
    t.shape = std::move(shape);
    t.data = storage + offset;
    t.bytes = size_t(t.elements()) * formats::dtype_size(dtype);
    bytes += int64_t(t.bytes);
    b.tensors.emplace(key, std::move(t));
  };
  for (const Plan& p : plans) {
    const auto steps = int64_t(p.layout.offsets.size());
    std::vector<int64_t> shape = {job.count, steps};
    shape.insert(shape.end(), p.layout.step_shape.begin(), p.layout.step_shape.end());
    add(p.layout.key, p.layout.dtype, std::move(shape), p.offset);
    add(p.layout.key + "_is_pad", DType::kUInt8, {job.count, steps}, p.pad_offset);
  }
  if (cfg.language) {
    b.text.resize(n);
    b.task.resize(n);
    if (embedding_dims > 0)
      add("language_embedding", DType::kFloat32, {job.count, embedding_dims}, embedding_offset);
    add("language_is_pad", DType::kUInt8, {job.count}, language_pad_offset);
  }
  for (size_t i = 0; i < n; ++i) {
    Status s = assemble_sample(b, i, scratch);
    if (!s.ok())
      return make_error(s.code, "loader: epoch " + std::to_string(job.epoch) + ", batch " +
                                    std::to_string(job.index) + ": " + s.message);
  }
  batches.fetch_add(1, std::memory_order_relaxed);
  samples.fetch_add(job.count, std::memory_order_relaxed);
  batch_bytes.fetch_add(bytes, std::memory_order_relaxed);
  return b;
}

// --- Loader -----------------------------------------------------------------------------------

Loader::Loader(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

Loader::~Loader() {
  {
    std::lock_guard lock(impl_->mutex);
    impl_->stop = true;
  }
  impl_->work_cv.notify_all();
  for (auto& t : impl_->threads) t.join();
}

Result<std::unique_ptr<Loader>> Loader::open(const std::filesystem::path& path,
                                             const LoaderConfig& config,
                                             std::optional<Position> start) {
  formats::OpenOptions o;
  o.cache_bytes = 0;  // the loader's decode-once cache replaces the Dataset's
  auto ds = formats::Dataset::open(path, o);
  if (!ds.ok()) return ds.status();
  return create(std::move(ds).value(), config, start);
}

Result<std::unique_ptr<Loader>> Loader::create(std::shared_ptr<const formats::Dataset> dataset,
                                               const LoaderConfig& config,
                                               std::optional<Position> start) {
  PMP_RETURN_IF_ERROR(config.validate());
  auto impl = std::make_unique<Impl>();
  Impl& m = *impl;
  m.ds = std::move(dataset);
  m.cfg = config;
  auto episodes = select_episodes(*m.ds, m.cfg);
  if (!episodes.ok()) return episodes.status();
  PMP_RETURN_IF_ERROR(m.build_plans(*episodes));
  for (const std::string& entry : m.cfg.blank) {
    bool matched = false;
    for (Plan& p : m.plans) {
      const std::string& k = p.layout.key;
      if (k == entry || (entry.ends_with('/') && k.starts_with(entry))) p.blank = matched = true;
    }
    if (!matched)
      return make_error(StatusCode::kInvalidArgument, m.who() + ": loader.blank: '" + entry +
                                                          "' matches no key the loader reads");
  }
  PMP_RETURN_IF_ERROR(m.build_normalization());
  PMP_RETURN_IF_ERROR(m.build_relative_actions());

  // Units follow the chunks of the largest stream read: its decoding dominates.
  IndexOptions io;
  io.episodes = *episodes;
  io.language_only = m.cfg.language_only;
  io.pad_windows = m.cfg.pad_windows;
  int64_t largest = -1;
  io.min_offset = io.max_offset = m.plans.front().layout.offsets.front();
  for (const Plan& p : m.plans) {
    if (p.spec->step_bytes() > largest) {
      largest = p.spec->step_bytes();
      io.unit_stream = p.stream;
    }
    io.min_offset = std::min(io.min_offset, p.layout.offsets.front());
    io.max_offset = std::max(io.max_offset, p.layout.offsets.back());
  }
  auto index = SampleIndex::build(*m.ds, io);
  if (!index.ok()) return index.status();
  m.index = std::make_shared<const SampleIndex>(std::move(index).value());
  m.total = m.index->size();
  m.window_chunks = m.cfg.shuffle_chunks > 0 ? m.cfg.shuffle_chunks : m.sized_window(*episodes);
  m.shard = shard_range(m.total, m.cfg.world_size, m.cfg.rank);
  const std::string rank =
      "rank " + std::to_string(m.cfg.rank) + " of " + std::to_string(m.cfg.world_size);
  if (m.shard.size() == 0)
    return make_error(StatusCode::kInvalidArgument, m.who() + ": the loader config selects " +
                                                        std::to_string(m.total) +
                                                        " samples, none for " + rank);
  if (m.cfg.drop_last && m.shard.size() < m.cfg.batch_size)
    return make_error(StatusCode::kInvalidArgument,
                      m.who() + ": " + rank + " gets " + std::to_string(m.shard.size()) +
                          " samples, fewer than batch_size " + std::to_string(m.cfg.batch_size) +
                          " with drop_last");

  if (m.cfg.language) {
    for (int64_t i : *episodes) {
      const EpisodeInfo& e = m.ds->episodes()[size_t(i)];
      for (const auto& seg : e.language) {
        const auto d = int64_t(seg.embedding.size());
        if (d == 0) continue;
        if (m.embedding_dims != 0 && d != m.embedding_dims)
          return make_error(StatusCode::kInvalidArgument,
                            m.who(e) + ": language embedding of " + std::to_string(d) +
                                " values, others have " + std::to_string(m.embedding_dims));
        m.embedding_dims = d;
      }
    }
  }
  m.build_layout();

  Position p = start.value_or(Position{m.cfg.seed, 0, 0});
  PMP_RETURN_IF_ERROR(m.check_position(p));
  if (p.sample_in_epoch == m.shard.size()) p = {p.seed, p.epoch + 1, 0};
  m.position = p;
  m.issue_epoch = p.epoch;
  m.issue_sample = p.sample_in_epoch;
  m.issue_index = (p.sample_in_epoch + m.cfg.batch_size - 1) / m.cfg.batch_size;

  m.cache = std::make_unique<detail::BlockCache>(size_t(m.cfg.cache_bytes));
  m.pool = std::make_shared<ArenaPool>(m.arena_bytes,
                                       size_t(m.cfg.prefetch_batches + m.cfg.workers + 2));
  std::unique_ptr<Loader> loader(new Loader(std::move(impl)));
  for (int w = 0; w < m.cfg.workers; ++w) m.threads.emplace_back([&m] { m.worker(); });
  return loader;
}

std::optional<Batch> Loader::next() {
  Impl& m = *impl_;
  std::unique_lock lock(m.mutex);
  if (m.error) throw *m.error;
  const auto t0 = std::chrono::steady_clock::now();
  m.result_cv.wait(lock, [&] {
    return m.results.count(m.consumed) > 0 || (m.issuing_done && m.issued == m.consumed);
  });
  m.wait_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  auto it = m.results.find(m.consumed);
  if (it == m.results.end()) return std::nullopt;
  Result<Batch> r = std::move(it->second);
  m.results.erase(it);
  ++m.consumed;
  if (!r.ok()) {
    m.error.emplace(r.status().code, r.status().message);
    m.stop = true;
    lock.unlock();
    m.work_cv.notify_all();
    throw LoaderError(r.status().code, r.status().message);
  }
  Batch b = std::move(r).value();
  const int64_t after = b.first_sample + b.size;
  m.position =
      b.last_in_epoch ? Position{m.cfg.seed, b.epoch + 1, 0} : Position{m.cfg.seed, b.epoch, after};
  lock.unlock();
  m.work_cv.notify_all();
  return b;
}

Position Loader::position() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->position;
}
const LoaderConfig& Loader::config() const { return impl_->cfg; }
const std::vector<KeyLayout>& Loader::layout() const { return impl_->layout; }
int64_t Loader::samples_per_epoch() const { return impl_->shard.size(); }
int64_t Loader::total_samples() const { return impl_->total; }
int64_t Loader::batches_per_epoch() const {
  const int64_t n = impl_->shard.size(), b = impl_->cfg.batch_size;
  return impl_->cfg.drop_last ? n / b : (n + b - 1) / b;
}
const SampleIndex& Loader::index() const { return *impl_->index; }
const Normalization& Loader::normalization() const { return impl_->norm; }

LoaderStats Loader::stats() const {
  LoaderStats s;
  s.batches = impl_->batches.load();
  s.samples = impl_->samples.load();
  s.batch_bytes = impl_->batch_bytes.load();
  s.cache_hits = impl_->cache->hits();
  s.cache_misses = impl_->cache->misses();
  s.decoded_bytes = impl_->cache->decoded_bytes();
  std::lock_guard lock(impl_->mutex);
  s.consumer_wait_s = impl_->wait_s;
  s.shuffle_window_chunks = impl_->window_chunks;
  return s;
}

}  // namespace pmp::datasets
