// EpisodeTable: the episodes of a dataset version, read lazily from a binary checkpoint.
//
// A version of 100,000 episodes opens without decoding any of them: key and step count come
// straight from the checkpoint's fixed-size rows, and an EpisodeInfo (metadata, cameras,
// language, block index) is built the first time someone asks for it, then kept. Episodes
// committed after the checkpoint (the log's tail) are held decoded. Reads are thread-safe;
// the mutating calls (push_back, mutable_at) are for the one writer and must not run while
// other threads read the same table.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <iterator>
#include <memory>
#include <string_view>
#include <vector>

#include "pmp/formats/types.hpp"

namespace pmp::formats {

namespace detail {
class CheckpointIndex;  // formats/src/checkpoint.hpp
}

class EpisodeTable {
 public:
  EpisodeTable();
  /// The first `base->episode_count()` episodes come from a checkpoint.
  explicit EpisodeTable(std::shared_ptr<const detail::CheckpointIndex> base);
  EpisodeTable(const EpisodeTable& other);
  EpisodeTable& operator=(const EpisodeTable& other);
  EpisodeTable(EpisodeTable&& other) noexcept;
  EpisodeTable& operator=(EpisodeTable&& other) noexcept;
  ~EpisodeTable();

  size_t size() const { return base_count_ + tail_.size(); }
  bool empty() const { return size() == 0; }

  /// The episode at `index` (< size()), decoded on first use. The reference stays valid as
  /// long as the table does.
  const EpisodeInfo& operator[](size_t index) const;
  /// Same, with a range check (throws std::out_of_range).
  const EpisodeInfo& at(size_t index) const;
  const EpisodeInfo& front() const { return (*this)[0]; }
  const EpisodeInfo& back() const { return (*this)[size() - 1]; }

  /// Key and step count without decoding the episode.
  std::string_view key(size_t index) const;
  int64_t num_steps(size_t index) const;
  /// Calls f(stream, block) for every block of episode `index` (streams in name order, blocks
  /// in step order) without decoding the episode: checkpoint rows are read as they are.
  void for_each_block(
      size_t index,
      const std::function<void(std::string_view stream, const BlockRef& block)>& f) const;
  /// Episode by key (binary search in the checkpoint's key index, then the tail), or nullptr.
  const EpisodeInfo* find(std::string_view key) const;

  /// Writer side: appends an episode (its index must be size()).
  void push_back(EpisodeInfo episode);
  /// Writer side: the episode, to be changed in place (extend_episode). Marks it changed, so
  /// the next checkpoint writes it from memory instead of copying its checkpoint rows.
  EpisodeInfo& mutable_at(size_t index);

  /// The checkpoint the first episodes come from, or null.
  const std::shared_ptr<const detail::CheckpointIndex>& base() const { return base_; }
  /// Episodes read from the checkpoint: [0, base_count()).
  size_t base_count() const { return base_count_; }
  /// True if a checkpoint episode was changed through mutable_at().
  bool changed(size_t index) const { return index < changed_.size() && changed_[index]; }

  class const_iterator {
   public:
    using iterator_category = std::random_access_iterator_tag;
    using value_type = EpisodeInfo;
    using difference_type = std::ptrdiff_t;
    using pointer = const EpisodeInfo*;
    using reference = const EpisodeInfo&;

    const_iterator() = default;
    const_iterator(const EpisodeTable* table, size_t index) : table_(table), index_(index) {}
    reference operator*() const { return (*table_)[index_]; }
    pointer operator->() const { return &(*table_)[index_]; }
    reference operator[](difference_type n) const { return (*table_)[index_ + size_t(n)]; }
    const_iterator& operator++() {
      ++index_;
      return *this;
    }
    const_iterator operator++(int) {
      auto t = *this;
      ++index_;
      return t;
    }
    const_iterator& operator--() {
      --index_;
      return *this;
    }
    const_iterator operator--(int) {
      auto t = *this;
      --index_;
      return t;
    }
    const_iterator& operator+=(difference_type n) {
      index_ += size_t(n);
      return *this;
    }
    const_iterator& operator-=(difference_type n) {
      index_ -= size_t(n);
      return *this;
    }
    friend const_iterator operator+(const_iterator a, difference_type n) { return a += n; }
    friend const_iterator operator+(difference_type n, const_iterator a) { return a += n; }
    friend const_iterator operator-(const_iterator a, difference_type n) { return a -= n; }
    friend difference_type operator-(const const_iterator& a, const const_iterator& b) {
      return difference_type(a.index_) - difference_type(b.index_);
    }
    friend bool operator==(const const_iterator& a, const const_iterator& b) {
      return a.index_ == b.index_;
    }
    friend auto operator<=>(const const_iterator& a, const const_iterator& b) {
      return a.index_ <=> b.index_;
    }

   private:
    const EpisodeTable* table_ = nullptr;
    size_t index_ = 0;
  };
  const_iterator begin() const { return {this, 0}; }
  const_iterator end() const { return {this, size()}; }

 private:
  void reset_slots();
  void copy_from(const EpisodeTable& other);

  std::shared_ptr<const detail::CheckpointIndex> base_;
  size_t base_count_ = 0;
  // Decoded checkpoint episodes, one slot per base episode, filled on first access.
  mutable std::unique_ptr<std::atomic<EpisodeInfo*>[]> slots_;
  std::vector<bool> changed_;
  std::deque<EpisodeInfo> tail_;  // deque: references stay valid across push_back
};

}  // namespace pmp::formats
