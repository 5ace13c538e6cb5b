// A bounded LRU cache of decoded stream blocks shared by the loader's workers, private to
// pmp_datasets. A block being decoded is decoded once: other workers asking for it wait for
// the first one instead of decoding it again (they often want the same chunk at once, since
// consecutive batches come from the same shuffle window).
#pragma once

#include <cstdint>
#include <future>
#include <list>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::datasets::detail {

class BlockCache {
 public:
  /// The decoded bytes of a block; shared, so an evicted block stays valid while in use.
  using Data = std::shared_ptr<const uint8_t>;

  /// capacity_bytes: decoded bytes kept after use (blocks still in use by a caller stay alive
  /// through their shared_ptr even when evicted).
  explicit BlockCache(size_t capacity_bytes);
  ~BlockCache();
  BlockCache(const BlockCache&) = delete;
  BlockCache& operator=(const BlockCache&) = delete;

  /// Decoded steps [block.begin, block.end) of `stream` (id `stream_id`, any small integer
  /// unique per stream name) of `episode`. Errors come from Dataset::read and name the
  /// dataset, episode, stream and chunk.
  pmp::Result<Data> get(const formats::Dataset& dataset, int64_t episode, int stream_id,
                        const std::string& stream, size_t block_index,
                        const formats::BlockRef& block);

  int64_t hits() const;
  int64_t misses() const;
  int64_t decoded_bytes() const;

 private:
  struct Key {
    int64_t episode;
    int stream;
    size_t block;
    bool operator==(const Key&) const = default;
  };
  struct KeyHash {
    size_t operator()(const Key& k) const {
      return std::hash<uint64_t>()((uint64_t(k.episode) * 0x9E3779B97F4A7C15ull) ^
                                   (uint64_t(k.stream) << 48) ^ uint64_t(k.block));
    }
  };
  struct Entry {
    Key key;
    std::shared_future<pmp::Result<Data>> value;
    size_t bytes = 0;  ///< 0 while decoding
  };

  /// Recycles the buffers of evicted blocks: a fresh multi-MiB allocation is a fresh mmap,
  /// and zero-filling and faulting it in cost more than decoding into it. Holds at most 16
  /// buffers of 64 KiB or more, capacity / 4 bytes together, the most recently freed.
  struct Pool;
  Data allocate(size_t bytes);

  size_t capacity_;
  std::shared_ptr<Pool> pool_;
  mutable std::mutex mutex_;
  std::list<Entry> lru_;  ///< most recently used first
  std::unordered_map<Key, std::list<Entry>::iterator, KeyHash> index_;
  size_t used_ = 0;
  int64_t hits_ = 0, misses_ = 0, decoded_bytes_ = 0;
};

}  // namespace pmp::datasets::detail
