// Sample index, epoch order, shards and episode selection.
#include "pmp/datasets/sampler.hpp"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <numeric>
#include <set>
#include <tuple>

#include "pmp/core/json_reader.hpp"
#include "pmp/core/random.hpp"

namespace pmp::datasets {

namespace {

using nlohmann::json;

/// A keyed permutation of [0, n): a 4-round Feistel network over the smallest even number of
/// bits covering n, iterated until the value lands inside [0, n) ("cycle walking"). Since the
/// network permutes [0, 2^bits) and 2^bits < 4n, the expected number of rounds is below 4.
class Feistel {
 public:
  Feistel(uint64_t n, uint64_t key) : n_(n) {
    int bits = 2;
    while (bits < 64 && (uint64_t(1) << bits) < n) bits += 2;
    half_ = bits / 2;
    mask_ = (uint64_t(1) << half_) - 1;
    for (int i = 0; i < 4; ++i) keys_[i] = pmp::mix(key, uint64_t(i) + 1);
  }
  uint64_t operator()(uint64_t x) const {
    if (n_ <= 1) return x;
    do x = encrypt(x);
    while (x >= n_);
    return x;
  }

 private:
  uint64_t encrypt(uint64_t x) const {
    uint64_t l = x >> half_, r = x & mask_;
    for (uint64_t k : keys_) {
      const uint64_t next = l ^ (pmp::splitmix64(r ^ k) & mask_);
      l = r;
      r = next;
    }
    return (l << half_) | r;
  }

  uint64_t n_;
  int half_ = 1;
  uint64_t mask_ = 1;
  uint64_t keys_[4] = {};
};

template <class T>
void shuffle(std::vector<T>& v, uint64_t key) {
  pmp::Rng rng(key);
  for (size_t i = v.size(); i > 1; --i) std::swap(v[i - 1], v[rng.below(i)]);
}

/// Sorted, merged [start, end) ranges of the episode's language segments, clipped to it.
std::vector<std::pair<int64_t, int64_t>> language_ranges(const formats::EpisodeInfo& e) {
  std::vector<std::pair<int64_t, int64_t>> r;
  for (const auto& s : e.language) {
    const int64_t a = std::max<int64_t>(0, s.start), b = std::min(e.num_steps, s.end);
    if (a < b) r.emplace_back(a, b);
  }
  std::sort(r.begin(), r.end());
  std::vector<std::pair<int64_t, int64_t>> merged;
  for (const auto& x : r) {
    if (!merged.empty() && x.first <= merged.back().second)
      merged.back().second = std::max(merged.back().second, x.second);
    else
      merged.push_back(x);
  }
  return merged;
}

}  // namespace

// --- Position ---------------------------------------------------------------------------------

json Position::to_json() const {
  return {{"seed", seed}, {"epoch", epoch}, {"sample_in_epoch", sample_in_epoch}};
}

pmp::Result<Position> Position::from_json(const json& j) {
  auto bad = [](const std::string& why) {
    return make_error(StatusCode::kInvalidArgument, "position: " + why);
  };
  if (!j.is_object()) return bad("expected an object {seed, epoch, sample_in_epoch}");
  Position p;
  for (const auto& [key, v] : j.items()) {
    try {
      (void)fields::get_as<uint64_t>(v, key);
    } catch (const fields::FieldError& e) {
      return bad(e.what());
    }
    if (key == "seed")
      p.seed = v.get<uint64_t>();
    else if (key == "epoch")
      p.epoch = v.get<int64_t>();
    else if (key == "sample_in_epoch")
      p.sample_in_epoch = v.get<int64_t>();
    else
      return bad("'" + key + "' is not a known field");
  }
  return p;
}

// --- SampleIndex ------------------------------------------------------------------------------

SampleIndex::SampleIndex(std::vector<SampleUnit> units) : units_(std::move(units)) {
  prefix_.assign(units_.size() + 1, 0);
  for (size_t u = 0; u < units_.size(); ++u)
    prefix_[u + 1] = prefix_[u] + (units_[u].end - units_[u].begin);
}

SampleRef SampleIndex::at(int64_t flat) const {
  const auto it = std::upper_bound(prefix_.begin(), prefix_.end(), flat);
  const auto u = static_cast<size_t>(it - prefix_.begin() - 1);
  return {units_[u].episode, units_[u].begin + (flat - prefix_[u])};
}

pmp::Result<SampleIndex> SampleIndex::build(const formats::Dataset& ds, const IndexOptions& o) {
  struct Keyed {
    std::tuple<uint32_t, uint64_t, int64_t> order;  // (file, offset, begin) of the unit's block
    SampleUnit unit;
  };
  std::vector<Keyed> keyed;
  const auto& episodes = ds.episodes();
  for (int64_t index : o.episodes) {
    if (index < 0 || index >= int64_t(episodes.size()))
      return make_error(StatusCode::kNotFound, "dataset " + ds.path().string() + ": episode " +
                                                   std::to_string(index) + " does not exist");
    // Without a language filter only the unit stream's blocks are needed: they are read from
    // the index rows, so building the index decodes no episode.
    std::vector<std::pair<int64_t, int64_t>> allowed;
    std::vector<formats::BlockRef> unit_blocks;
    if (o.language_only) {
      const formats::EpisodeInfo& e = episodes[size_t(index)];
      allowed = language_ranges(e);
      if (auto it = e.blocks.find(o.unit_stream); it != e.blocks.end()) unit_blocks = it->second;
    } else {
      allowed.emplace_back(0, episodes.num_steps(size_t(index)));
      episodes.for_each_block(size_t(index),
                              [&](std::string_view stream, const formats::BlockRef& b) {
                                if (stream == o.unit_stream) unit_blocks.push_back(b);
                              });
    }
    if (unit_blocks.empty() && episodes.num_steps(size_t(index)) > 0)
      return make_error(StatusCode::kNotFound,
                        formats::episode_context(ds.path(), index, episodes.key(size_t(index))) +
                            " has no stream '" + o.unit_stream + "'");
    const int64_t t = episodes.num_steps(size_t(index));
    int64_t lo = 0, hi = t;
    if (!o.pad_windows) {
      lo = std::max<int64_t>(0, -o.min_offset);
      hi = std::min<int64_t>(t, t - o.max_offset);
    }
    for (const auto& b : unit_blocks) {
      for (const auto& [a, z] : allowed) {
        const int64_t begin = std::max({b.begin, a, lo}), end = std::min({b.end, z, hi});
        if (begin < end) keyed.push_back({{b.file, b.offset, begin}, {index, begin, end}});
      }
    }
  }
  std::stable_sort(keyed.begin(), keyed.end(),
                   [](const Keyed& a, const Keyed& b) { return a.order < b.order; });
  std::vector<SampleUnit> units;
  units.reserve(keyed.size());
  for (const auto& k : keyed) units.push_back(k.unit);
  return SampleIndex(std::move(units));
}

// --- EpochOrder -------------------------------------------------------------------------------

EpochOrder::EpochOrder(std::shared_ptr<const SampleIndex> index, ShuffleMode mode,
                       int shuffle_chunks, uint64_t seed, int64_t epoch)
    : index_(std::move(index)),
      mode_(mode),
      shuffle_chunks_(std::max(1, shuffle_chunks)),
      key_(pmp::mix(seed, uint64_t(epoch))),
      epoch_(epoch) {
  if (mode_ != ShuffleMode::kChunkBuffer) return;
  const size_t units = index_->units().size();
  unit_order_.resize(units);
  std::iota(unit_order_.begin(), unit_order_.end(), 0u);
  shuffle(unit_order_, pmp::mix(key_, 1));
  // ceil(units / k) windows of as equal a size as they divide into (at most k units each):
  // a short last window would hand its batches fewer distinct chunks than the others.
  const auto k = size_t(shuffle_chunks_);
  const size_t windows = (units + k - 1) / k;
  int64_t position = 0;
  for (size_t w = 0; w < windows; ++w) {
    window_start_.push_back(position);
    window_unit_.push_back(w * units / windows);
    for (size_t i = w * units / windows; i < (w + 1) * units / windows; ++i) {
      const SampleUnit& u = index_->units()[unit_order_[i]];
      position += u.end - u.begin;
    }
  }
  window_start_.push_back(position);
  window_unit_.push_back(units);
}

std::vector<int64_t> EpochOrder::window(size_t w) const {
  std::vector<int64_t> flat;
  for (size_t i = window_unit_[w]; i < window_unit_[w + 1]; ++i) {
    const size_t u = unit_order_[i];
    for (int64_t f = index_->unit_start(u); f < index_->unit_start(u + 1); ++f) flat.push_back(f);
  }
  shuffle(flat, pmp::mix(key_, 2 + w));
  return flat;
}

void EpochOrder::fill(int64_t begin, std::span<int64_t> out) const {
  const auto n = static_cast<int64_t>(out.size());
  switch (mode_) {
    case ShuffleMode::kNone:
      for (int64_t i = 0; i < n; ++i) out[size_t(i)] = begin + i;
      return;
    case ShuffleMode::kFullRandom: {
      const Feistel permute(uint64_t(size()), pmp::mix(key_, 3));
      for (int64_t i = 0; i < n; ++i) out[size_t(i)] = int64_t(permute(uint64_t(begin + i)));
      return;
    }
    case ShuffleMode::kChunkBuffer: {
      int64_t i = 0;
      while (i < n) {
        const int64_t g = begin + i;
        const auto w = size_t(std::upper_bound(window_start_.begin(), window_start_.end(), g) -
                              window_start_.begin() - 1);
        const std::vector<int64_t> flat = window(w);
        for (; i < n && begin + i < window_start_[w + 1]; ++i)
          out[size_t(i)] = flat[size_t(begin + i - window_start_[w])];
      }
      return;
    }
  }
}

int64_t EpochOrder::at(int64_t position) const {
  int64_t flat = 0;
  fill(position, {&flat, 1});
  return flat;
}

// --- Shards and selection ---------------------------------------------------------------------

ShardRange shard_range(int64_t n, int world, int rank) {
  // floor(n * r / W) without overflow: r * (n / W) + floor(r * (n % W) / W).
  auto boundary = [&](int64_t r) { return r * (n / world) + (r * (n % world)) / world; };
  return {boundary(rank), boundary(rank + 1)};
}

pmp::Result<std::vector<int64_t>> select_episodes(const formats::Dataset& ds,
                                                  const LoaderConfig& c) {
  const auto& episodes = ds.episodes();
  const std::string who = "dataset " + ds.path().string() + ": ";
  std::set<int64_t> chosen;
  if (c.episode_indices.empty() && c.episode_keys.empty()) {
    for (size_t i = 0; i < episodes.size(); ++i) chosen.insert(int64_t(i));
  }
  for (int64_t i : c.episode_indices) {
    if (i < 0 || i >= int64_t(episodes.size()))
      return make_error(StatusCode::kNotFound, who + "loader config 'episodes' names episode " +
                                                   std::to_string(i) + ", but there are " +
                                                   std::to_string(episodes.size()));
    chosen.insert(i);
  }
  for (const auto& key : c.episode_keys) {
    const formats::EpisodeInfo* e = ds.manifest().find_episode(key);
    if (!e)
      return make_error(StatusCode::kNotFound, who +
                                                   "loader config 'episodes' names episode key '" +
                                                   key + "', which the dataset does not hold");
    chosen.insert(e->index);
  }
  std::vector<int64_t> out;
  for (int64_t i : chosen) {
    if (c.metadata_filter.empty()) {  // nothing to look at: the episode stays undecoded
      out.push_back(i);
      continue;
    }
    const json& meta = episodes[size_t(i)].metadata;
    bool keep = true;
    for (const auto& [field, want] : c.metadata_filter.items()) {
      if (!meta.is_object() || !meta.contains(field)) {
        keep = false;
      } else if (want.is_array()) {
        keep = keep && std::find(want.begin(), want.end(), meta[field]) != want.end();
      } else {
        keep = keep && meta[field] == want;
      }
    }
    if (keep) out.push_back(i);
  }
  if (c.val_fraction > 0 && c.split != SplitPart::kAll) {
    const auto n = int64_t(out.size());
    const int64_t val = std::max<int64_t>(1, std::llround(c.val_fraction * double(n)));
    if (val >= n)
      return make_error(StatusCode::kInvalidArgument,
                        who + "loader config 'val_fraction' " + std::to_string(c.val_fraction) +
                            " of " + std::to_string(n) +
                            " selected episodes leaves no training episode");
    std::vector<int64_t> shuffled = out;
    shuffle(shuffled, pmp::mix(c.split_seed, 0x5EED));
    const std::set<int64_t> val_set(shuffled.begin(), shuffled.begin() + val);
    std::vector<int64_t> part;
    for (int64_t i : out)
      if (val_set.count(i) == (c.split == SplitPart::kVal ? 1u : 0u)) part.push_back(i);
    out = std::move(part);
  }
  if (out.empty())
    return make_error(StatusCode::kInvalidArgument,
                      who +
                          "the loader config selects no episode (episodes, metadata_filter, "
                          "split)");
  return out;
}

const formats::LanguageSegment* covering_segment(const formats::EpisodeInfo& e, int64_t step) {
  const formats::LanguageSegment* best = nullptr;
  for (const auto& s : e.language)
    if (s.start <= step && step < s.end && (!best || s.start > best->start)) best = &s;
  return best;
}

}  // namespace pmp::datasets
