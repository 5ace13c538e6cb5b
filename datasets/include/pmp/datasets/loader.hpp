// The streaming training reader: worker threads read and decode chunks through a bounded
// cache shared by the workers, assemble samples (windows, pads, language, on-the-fly point
// maps, augmentation, normalisation) and collate them into batches, which next() returns in
// the order of the epoch whatever the number of workers.
//
//   auto loader = check(Loader::open("data/calvin", config));
//   while (auto batch = loader->next()) {           // nullopt after config.epochs epochs
//     const Tensor& rgb = batch->at("rgb/static");  // uint8 {B, 1, 200, 200, 3}
//     ...
//     save(loader->position().to_json());           // resume: Loader::open(..., position)
//   }
//
// Memory is bounded by configuration: cache_bytes of decoded chunks (plus the blocks the
// workers are copying from), prefetch_batches batch buffers in flight, and the batches the
// consumer still holds. The sample index takes one record per stored chunk.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "pmp/datasets/batch.hpp"
#include "pmp/datasets/config.hpp"
#include "pmp/datasets/normalize.hpp"
#include "pmp/datasets/sampler.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::datasets {

/// A failure while producing batches (a corrupt chunk, a vanished data file). The message
/// names the dataset, episode, stream and chunk. After it the loader has stopped; later
/// next() calls throw it again.
class LoaderError : public std::runtime_error {
 public:
  LoaderError(pmp::StatusCode code, const std::string& message)
      : std::runtime_error(message), code_(code) {}
  pmp::StatusCode code() const { return code_; }

 private:
  pmp::StatusCode code_;
};

/// The layout of one key in every batch.
struct KeyLayout {
  std::string key;
  formats::DType dtype = formats::DType::kUInt8;  ///< as delivered (see Batch)
  std::vector<int64_t> offsets;                   ///< steps relative to the sample step
  std::vector<int64_t> step_shape;                ///< per step, e.g. {H, W, 3}
  bool on_the_fly = false;                        ///< a point map (or its mask) computed from depth
};

/// Counters since the loader started (all threads together).
struct LoaderStats {
  int64_t batches = 0, samples = 0;
  int64_t cache_hits = 0, cache_misses = 0;  ///< decoded-block lookups
  int64_t decoded_bytes = 0;                 ///< raw bytes of blocks decoded
  int64_t batch_bytes = 0;                   ///< bytes of delivered tensors
  double consumer_wait_s = 0;                ///< time next() spent waiting for a batch
  int shuffle_window_chunks = 0;  ///< chunks per kChunkBuffer window (shuffle_chunks or sized)
};

class Loader {
 public:
  /// Checks the configuration against the dataset (every key readable in every selected
  /// episode, normalisers present, a rank with no sample) and starts the workers. `start`
  /// restores a position; its seed must equal config.seed. Errors name the dataset, episode
  /// and key.
  static pmp::Result<std::unique_ptr<Loader>> create(
      std::shared_ptr<const formats::Dataset> dataset, const LoaderConfig& config,
      std::optional<Position> start = std::nullopt);
  /// Opens the dataset (without its own block cache: the loader has one) and creates.
  static pmp::Result<std::unique_ptr<Loader>> open(const std::filesystem::path& dataset,
                                                   const LoaderConfig& config,
                                                   std::optional<Position> start = {});
  ~Loader();  ///< stops and joins the workers; batches already returned stay valid
  Loader(const Loader&) = delete;
  Loader& operator=(const Loader&) = delete;

  /// The next batch in order, blocking until it is ready; nullopt once config.epochs epochs
  /// are done (never when epochs is 0). Throws LoaderError if a worker failed on this batch.
  std::optional<Batch> next();
  /// The position after the last batch next() returned (or the start position).
  Position position() const;

  const LoaderConfig& config() const;
  const std::vector<KeyLayout>& layout() const;
  /// Samples of this rank per epoch, of all ranks per epoch, and this rank's batches.
  int64_t samples_per_epoch() const;
  int64_t total_samples() const;
  int64_t batches_per_epoch() const;
  const SampleIndex& index() const;
  /// The normalisers applied to the batches; its invert() maps predictions back.
  const Normalization& normalization() const;
  LoaderStats stats() const;

  struct Impl;

 private:
  explicit Loader(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace pmp::datasets
