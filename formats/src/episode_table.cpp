// EpisodeTable: checkpoint rows decoded on first use, plus the episodes committed after it.
#include "pmp/formats/episode_table.hpp"

#include <stdexcept>

#include "checkpoint.hpp"

namespace pmp::formats {

EpisodeTable::EpisodeTable() = default;

EpisodeTable::EpisodeTable(std::shared_ptr<const detail::CheckpointIndex> base)
    : base_(std::move(base)), base_count_(base_ ? base_->episode_count() : 0) {
  reset_slots();
}

void EpisodeTable::reset_slots() {
  slots_.reset(base_count_ ? new std::atomic<EpisodeInfo*>[base_count_] : nullptr);
  for (size_t i = 0; i < base_count_; ++i) slots_[i].store(nullptr, std::memory_order_relaxed);
  changed_.assign(base_count_, false);
}

void EpisodeTable::copy_from(const EpisodeTable& other) {
  base_ = other.base_;
  base_count_ = other.base_count_;
  reset_slots();
  // Changed episodes exist only in memory, so they are copied; unchanged ones re-decode.
  for (size_t i = 0; i < base_count_; ++i) {
    if (!other.changed_[i]) continue;
    slots_[i].store(new EpisodeInfo(*other.slots_[i].load()), std::memory_order_relaxed);
    changed_[i] = true;
  }
  tail_ = other.tail_;
}

EpisodeTable::EpisodeTable(const EpisodeTable& other) { copy_from(other); }

EpisodeTable& EpisodeTable::operator=(const EpisodeTable& other) {
  if (this != &other) {
    EpisodeTable copy(other);
    *this = std::move(copy);
  }
  return *this;
}

EpisodeTable::EpisodeTable(EpisodeTable&& other) noexcept
    : base_(std::move(other.base_)),
      base_count_(other.base_count_),
      slots_(std::move(other.slots_)),
      changed_(std::move(other.changed_)),
      tail_(std::move(other.tail_)) {
  other.base_count_ = 0;
}

EpisodeTable& EpisodeTable::operator=(EpisodeTable&& other) noexcept {
  if (this == &other) return *this;
  for (size_t i = 0; i < base_count_; ++i) delete slots_[i].load();
  base_ = std::move(other.base_);
  base_count_ = other.base_count_;
  slots_ = std::move(other.slots_);
  changed_ = std::move(other.changed_);
  tail_ = std::move(other.tail_);
  other.base_count_ = 0;
  return *this;
}

EpisodeTable::~EpisodeTable() {
  for (size_t i = 0; i < base_count_; ++i) delete slots_[i].load();
}

const EpisodeInfo& EpisodeTable::operator[](size_t index) const {
  if (index >= base_count_) return tail_[index - base_count_];
  EpisodeInfo* e = slots_[index].load(std::memory_order_acquire);
  if (e) return *e;
  auto* decoded = new EpisodeInfo(base_->decode(index));
  // Two threads may decode the same episode at once; the first to publish wins.
  if (slots_[index].compare_exchange_strong(e, decoded, std::memory_order_acq_rel)) return *decoded;
  delete decoded;
  return *e;
}

const EpisodeInfo& EpisodeTable::at(size_t index) const {
  if (index >= size())
    throw std::out_of_range("episode " + std::to_string(index) + " of " + std::to_string(size()));
  return (*this)[index];
}

std::string_view EpisodeTable::key(size_t index) const {
  if (index >= base_count_) return tail_[index - base_count_].key;
  return base_->key(index);
}

int64_t EpisodeTable::num_steps(size_t index) const {
  if (index >= base_count_) return tail_[index - base_count_].num_steps;
  return base_->num_steps(index);
}

void EpisodeTable::for_each_block(
    size_t index, const std::function<void(std::string_view, const BlockRef&)>& f) const {
  const EpisodeInfo* decoded = index >= base_count_ ? &tail_[index - base_count_]
                                                    : slots_[index].load(std::memory_order_acquire);
  if (decoded) {
    for (const auto& [stream, blocks] : decoded->blocks)
      for (const auto& b : blocks) f(stream, b);
    return;
  }
  for (const detail::BlockRow& row : base_->blocks(index))
    f(base_->stream_order()[row.stream], base_->block_ref(row));
}

const EpisodeInfo* EpisodeTable::find(std::string_view key) const {
  if (base_) {
    if (auto i = base_->find(key)) return &(*this)[*i];
  }
  for (const auto& e : tail_)
    if (e.key == key) return &e;
  return nullptr;
}

void EpisodeTable::push_back(EpisodeInfo episode) { tail_.push_back(std::move(episode)); }

EpisodeInfo& EpisodeTable::mutable_at(size_t index) {
  if (index >= base_count_) return tail_.at(index - base_count_);
  (void)(*this)[index];  // decode
  changed_[index] = true;
  return *slots_[index].load();
}

}  // namespace pmp::formats
