// BlockCache: decode-once LRU of decoded blocks.
#include "block_cache.hpp"

namespace pmp::datasets::detail {

formats::Result<BlockCache::Data> BlockCache::get(const formats::Dataset& dataset, int64_t episode,
                                                  int stream_id, const std::string& stream,
                                                  size_t block_index,
                                                  const formats::BlockRef& block) {
  const Key key{episode, stream_id, block_index};
  std::promise<formats::Result<Data>> promise;
  std::shared_future<formats::Result<Data>> waiting;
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
  auto buffer = std::make_shared<std::vector<uint8_t>>(block.raw_size);
  const formats::Status s =
      dataset.read(episode, stream, block.begin, block.end, buffer->data(), buffer->size());
  formats::Result<Data> result =
      s.is_ok() ? formats::Result<Data>(Data(std::move(buffer))) : formats::Result<Data>(s);
  promise.set_value(result);
  std::lock_guard lock(mutex_);
  if (s.is_ok()) decoded_bytes_ += int64_t(block.raw_size);
  auto it = index_.find(key);
  if (it == index_.end()) return result;  // evicted while decoding
  if (!s.is_ok()) {  // not cached: a later read retries (and fails again if the data is bad)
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
