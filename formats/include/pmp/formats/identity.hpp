// The identity of a dataset version: what a checkpoint records of the data it trained on, so
// that resuming, evaluation and `pmp eval --data` can tell whether a dataset is that one.
//
//   const auto id = pmp::formats::dataset_identity(*dataset);
//   if (auto why = pmp::formats::dataset_mismatch(saved, id); !why.empty()) refuse(why);
//
// Like DatasetSummary it holds standard types only; the free-form attributes are compact JSON
// text.
#pragma once

#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <string>

namespace pmp::formats {

class Dataset;

struct DatasetIdentity {
  std::string path;     ///< absolute and lexically normal; "" when unknown
  std::string uuid;     ///< attrs.uuid; "" when the dataset has none
  int64_t version = 0;  ///< the committed version read
  /// Hex FNV-1a over the stream declarations, episode keys and lengths and every block's
  /// CRC32C of that version; "" when unknown.
  std::string fingerprint;
  int64_t episodes = 0, steps = 0;
  std::string source_json;  ///< attrs.source as compact JSON text; "" when absent
  std::string ingest_json;  ///< attrs.ingest as compact JSON text; "" when absent
};

/// The identity of `dataset`'s open version (reads the manifest only).
DatasetIdentity dataset_identity(const Dataset& dataset);

/// Empty if `current` is the dataset `saved` describes (same fingerprint, and uuid where both
/// have one), else a message saying what differs.
std::string dataset_mismatch(const DatasetIdentity& saved, const DatasetIdentity& current);

/// {"path", "uuid" (or null), "version", "fingerprint", "episodes", "steps", "source",
/// "attrs_ingest"} (the free-form parts as JSON, null when absent): a checkpoint's "dataset".
nlohmann::json to_json(const DatasetIdentity& identity);
/// The inverse of to_json; absent keys stay empty (records written by hand or by tests), null
/// gives an empty identity. Throws std::invalid_argument naming the key when one has the
/// wrong type.
DatasetIdentity dataset_identity_from_json(const nlohmann::json& json);

}  // namespace pmp::formats
