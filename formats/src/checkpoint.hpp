// Binary checkpoints (format 2): the whole state of one version as fixed-size rows, memory-
// mapped and read lazily (formats/SPEC.md, "Checkpoints"). Private to pmp_formats.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "pmp/formats/dataset.hpp"

namespace pmp::formats::detail {

inline constexpr char kCheckpointMagic[8] = {'P', 'M', 'P', 'C', 'K', 'P', 'T', '\0'};
inline constexpr int kCheckpointSections = 5;  // meta, episodes, blocks, key index, heap

struct CheckpointSection {
  uint64_t offset = 0, size = 0;  ///< bytes from the start of the file
  uint32_t crc32c = 0, reserved = 0;
};

/// The first bytes of a checkpoint file (little-endian, 168 bytes).
struct CheckpointHeader {
  char magic[8];
  uint32_t format_version;
  uint32_t section_count;
  int64_t version;
  uint64_t episode_count;
  uint64_t block_count;
  CheckpointSection sections[kCheckpointSections];
  uint32_t header_crc32c;  ///< over every byte above
  uint32_t reserved;
};
static_assert(sizeof(CheckpointHeader) == 168);

/// One episode (48 bytes). Key and aux JSON live in the heap; blocks are rows
/// [first_block, first_block + block_count) of the block table, grouped by stream.
struct EpisodeRow {
  uint64_t key_offset;
  uint32_t key_size;
  uint32_t aux_size;
  uint64_t aux_offset;
  int64_t num_steps;
  uint64_t first_block;
  uint64_t block_count;
};
static_assert(sizeof(EpisodeRow) == 48);

/// One block (48 bytes); `stream` indexes the meta's "stream_order".
struct BlockRow {
  uint32_t stream;
  uint32_t file;
  uint64_t offset;
  uint64_t size;
  int64_t begin;
  int64_t end;
  uint32_t crc32c;
  uint32_t reserved;
};
static_assert(sizeof(BlockRow) == 48);

/// A mapped, checked checkpoint file. Immutable and thread-safe.
class CheckpointIndex {
 public:
  /// Maps `file` and checks magic, format version, every section's CRC32C, and every row
  /// (heap ranges, stream and file indices, block coverage, key order). Errors start with
  /// `where`.
  static Result<std::shared_ptr<const CheckpointIndex>> open(const std::filesystem::path& file,
                                                             const std::string& where);
  ~CheckpointIndex();
  CheckpointIndex(const CheckpointIndex&) = delete;
  CheckpointIndex& operator=(const CheckpointIndex&) = delete;

  /// Version, time, writer, attrs, files, streams and stats (episodes empty).
  const Manifest& header() const { return header_; }
  size_t episode_count() const { return episodes_.size(); }
  const std::vector<std::string>& stream_order() const { return stream_order_; }

  std::string_view key(size_t i) const;
  int64_t num_steps(size_t i) const { return episodes_[i].num_steps; }
  std::optional<size_t> find(std::string_view key) const;
  std::string_view aux(size_t i) const;
  std::span<const BlockRow> blocks(size_t i) const;
  /// A row as a BlockRef (its decoded size from the stream's declaration).
  BlockRef block_ref(const BlockRow& row) const;
  /// Builds the EpisodeInfo of episode i. Throws std::runtime_error if its aux JSON does not
  /// parse (impossible for a file that passed open()'s checksums, short of a pmp bug).
  EpisodeInfo decode(size_t i) const;

 private:
  CheckpointIndex() = default;
  std::string where_;
  const uint8_t* data_ = nullptr;
  uint64_t size_ = 0;
  Manifest header_;
  std::vector<std::string> stream_order_;
  std::vector<const StreamSpec*> stream_specs_;
  std::span<const EpisodeRow> episodes_;
  std::span<const BlockRow> block_rows_;
  std::span<const uint64_t> key_index_;  // episode indices in key order
  std::string_view heap_;
};

/// Collects the rows of a checkpoint. Episodes are added in dataset order.
class CheckpointBuilder {
 public:
  /// `header`: version, time, writer, attrs, files, streams and stats of the checkpoint.
  explicit CheckpointBuilder(const Manifest& header);
  /// Adds an episode; its blocks' file indices are shifted by `file_offset` (merge).
  void add(const EpisodeInfo& e, uint32_t file_offset = 0);
  /// Copies episode i of another checkpoint without decoding it.
  void add_from(const CheckpointIndex& base, size_t i, uint32_t file_offset = 0);
  /// Every episode of a table: rows copied where unchanged, else built from memory.
  void add_table(const EpisodeTable& table, uint32_t file_offset = 0);
  /// The checkpoint file's bytes.
  std::string finish();

 private:
  uint64_t add_heap(std::string_view bytes);
  Manifest header_;
  std::vector<std::string> stream_order_;
  std::map<std::string, uint32_t, std::less<>> stream_index_;
  std::vector<EpisodeRow> episodes_;
  std::vector<BlockRow> blocks_;
  std::string heap_;
  std::vector<std::pair<uint64_t, uint32_t>> key_spans_;  // (heap offset, size) per episode
};

/// Writes `manifest` (its version) as checkpoints/v<N>.pmpc of `dataset`, atomically.
Status write_checkpoint(const std::filesystem::path& dataset, const Manifest& manifest);

}  // namespace pmp::formats::detail
