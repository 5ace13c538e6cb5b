// BlockCache: decode-once LRU of decoded blocks.
#include "block_cache.hpp"

#include <algorithm>
#include <tuple>

namespace pmp::datasets::detail {

namespace {
constexpr size_t kPoolBuffers = 16;
constexpr size_t kPoolMinBytes = 64 << 10;  // smaller buffers come from malloc's free lists
}  // namespace

struct BlockCache::Pool {
  std::mutex mutex;
  std::vector<std::pair<size_t, uint8_t*>> free;  ///< (capacity, buffer)
  size_t free_bytes = 0, max_bytes = 0;
  ~Pool() {
    for (auto& [n, p] : free) delete[] p;
  }
};

BlockCache::BlockCache(size_t capacity_bytes)
    : capacity_(capacity_bytes), pool_(std::make_shared<Pool>()) {
  pool_->max_bytes = capacity_bytes / 4;
}

BlockCache::~BlockCache() = default;

BlockCache::Data BlockCache::allocate(size_t bytes) {
  uint8_t* buffer = nullptr;
  size_t capacity = bytes;
  {
    std::lock_guard lock(pool_->mutex);
    auto& free = pool_->free;
    // The smallest free buffer that fits without wasting more than half of it.
    size_t best = free.size();
    for (size_t i = 0; i < free.size(); ++i)
      if (free[i].first >= bytes && free[i].first <= 2 * bytes + 4096 &&
          (best == free.size() || free[i].first < free[best].first))
        best = i;
    if (best < free.size()) {
      std::tie(capacity, buffer) = free[best];
      free[best] = free.back();
      free.pop_back();
      pool_->free_bytes -= capacity;
    }
  }
  if (!buffer) buffer = new uint8_t[std::max<size_t>(bytes, 1)];  // uninitialised: decoded into
  std::weak_ptr<Pool> weak = pool_;
  return Data(buffer, [weak, capacity](const uint8_t* p) {
    auto* q = const_cast<uint8_t*>(p);
    auto pool = weak.lock();
    if (!pool || capacity < kPoolMinBytes || capacity > pool->max_bytes) {
      delete[] q;
      return;
    }
    std::vector<uint8_t*> drop;  // freed outside the lock
    {
      std::lock_guard lock(pool->mutex);
      auto& free = pool->free;
      // Oldest out first, so the pool follows the sizes currently decoded.
      while (!free.empty() &&
             (free.size() >= kPoolBuffers || pool->free_bytes + capacity > pool->max_bytes)) {
        pool->free_bytes -= free.front().first;
        drop.push_back(free.front().second);
        free.erase(free.begin());
      }
      free.emplace_back(capacity, q);
      pool->free_bytes += capacity;
    }
    for (uint8_t* d : drop) delete[] d;
  });
}

pmp::Result<BlockCache::Data> BlockCache::get(const formats::Dataset& dataset, int64_t episode,
                                              int stream_id, const std::string& stream,
                                              size_t block_index, const formats::BlockRef& block) {
  const Key key{episode, stream_id, block_index};
  std::promise<pmp::Result<Data>> promise;
  std::shared_future<pmp::Result<Data>> waiting;
  {
    std::lock_guard lock(mutex_);
    if (auto it = index_.find(key); it != index_.end()) {
      ++hits_;
      lru_.splice(lru_.begin(), lru_, it->second);
      waiting = it->second->value;
    } else {
      ++misses_;
      lru_.push_front({key, promise.get_future().share(), 0});
      index_[key] = lru_.begin();
    }
  }
  if (waiting.valid()) return waiting.get();  // decoded, or being decoded by another worker

  // This caller decodes. A whole-block read decodes straight into our buffer (the Dataset's
  // own block cache is bypassed), so each block is decoded once while it stays cached here.
  Data buffer = allocate(block.raw_size);
  const pmp::Status s = dataset.read(episode, stream, block.begin, block.end,
                                     const_cast<uint8_t*>(buffer.get()), block.raw_size);
  pmp::Result<Data> result = s.ok() ? pmp::Result<Data>(std::move(buffer)) : pmp::Result<Data>(s);
  promise.set_value(result);
  std::lock_guard lock(mutex_);
  if (s.ok()) decoded_bytes_ += int64_t(block.raw_size);
  auto it = index_.find(key);
  if (it == index_.end()) return result;  // evicted while decoding
  if (!s.ok()) {  // not cached: a later read retries (and fails again if the data is bad)
    lru_.erase(it->second);
    index_.erase(it);
    return result;
  }
  it->second->bytes = block.raw_size;
  used_ += block.raw_size;
  while (used_ > capacity_ && !lru_.empty()) {
    Entry& last = lru_.back();
    used_ -= last.bytes;
    index_.erase(last.key);
    lru_.pop_back();
  }
  return result;
}

int64_t BlockCache::hits() const {
  std::lock_guard lock(mutex_);
  return hits_;
}
int64_t BlockCache::misses() const {
  std::lock_guard lock(mutex_);
  return misses_;
}
int64_t BlockCache::decoded_bytes() const {
  std::lock_guard lock(mutex_);
  return decoded_bytes_;
}

}  // namespace pmp::datasets::detail
