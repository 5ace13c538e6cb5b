// A collated batch: one contiguous, typed buffer per key, plus per-sample language and
// provenance. No LibTorch here: the trainer wraps each Tensor with torch::from_blob.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/datasets/sampler.hpp"
#include "pmp/formats/types.hpp"

namespace pmp::datasets {

/// A dense row-major array inside a Batch's storage. `data` is 64-byte aligned and valid as
/// long as the Batch, or any copy of Batch::storage, is alive.
struct Tensor {
  formats::DType dtype = formats::DType::kUInt8;
  std::vector<int64_t> shape;  ///< e.g. {B, steps, H, W, 3}
  void* data = nullptr;
  size_t bytes = 0;

  int64_t elements() const;
  template <class T>
  std::span<T> as() const {
    return {static_cast<T*>(data), bytes / sizeof(T)};
  }
};

/// One batch of B samples. Keys and their shapes (steps = the key's number of offsets):
///   "<key>"            the stream at the key's offsets, {B, steps, per-step shape...}.
///                      uint8 and other integer streams keep their dtype (images stay uint8);
///                      float16/float64 streams and uint16 depth (with attrs.depth_scale)
///                      become float32 (metres for depth and point maps).
///   "<key>_is_pad"     uint8 {B, steps}: 1 where the step fell outside the episode and the
///                      edge step was repeated.
///   "language_embedding" float32 {B, E}, when the dataset stores embeddings (zeros where no
///                      segment covers the step).
///   "language_is_pad"  uint8 {B}: 1 where no language segment covers the sample's step.
/// Ownership: every Tensor points into `storage`, one allocation per batch that the loader
/// recycles once the last copy of `storage` is released. To wrap without copying, capture
/// `storage` in the from_blob deleter.
struct Batch {
  int64_t epoch = 0;
  int64_t index = 0;         ///< batch index within the epoch (for this rank)
  int64_t first_sample = 0;  ///< sample_in_epoch of the first sample
  int64_t size = 0;          ///< B, samples in this batch
  bool last_in_epoch = false;

  std::vector<SampleRef> samples;     ///< [B] episode and anchor step
  std::vector<int64_t> flat_samples;  ///< [B] index into the SampleIndex (storage order)
  std::vector<std::string> text;      ///< [B] instruction text ("" without a segment)
  std::vector<std::string> task;      ///< [B] task name ("" without a segment)

  std::map<std::string, Tensor, std::less<>> tensors;
  std::shared_ptr<void> storage;

  bool has(std::string_view key) const { return tensors.find(key) != tensors.end(); }
  /// The tensor of `key`; throws std::out_of_range naming the key and the keys present.
  const Tensor& at(std::string_view key) const;
};

}  // namespace pmp::datasets
