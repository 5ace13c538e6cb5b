// A small RAII layer over the HDF5 C API for the HDF5 sources (robomimic/RoboCasa, ALOHA):
// open a file read-only, list group members, inspect and read datasets (whole, or a range of
// rows) with dtype and shape checks, read string, JSON and number attributes. Every error
// names the file and the object path ("demo.hdf5: /data/demo_3/actions: ...") and carries
// libhdf5's own innermost message. libhdf5 is built thread-safe here (one global lock), so
// these calls may come from any thread; reads are serialised inside libhdf5.
#pragma once

#include <hdf5.h>

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::ingest::h5 {

/// An HDF5 identifier (file, group, dataset, dataspace, datatype, attribute), closed with
/// H5Idec_ref when the object goes away. Move-only.
class Id {
 public:
  Id() = default;
  explicit Id(hid_t id) : id_(id) {}
  ~Id();
  Id(Id&& other) noexcept : id_(other.id_) { other.id_ = H5I_INVALID_HID; }
  Id& operator=(Id&& other) noexcept;
  Id(const Id&) = delete;
  Id& operator=(const Id&) = delete;
  hid_t get() const { return id_; }
  bool valid() const { return id_ >= 0; }

 private:
  hid_t id_ = H5I_INVALID_HID;
};

/// Element kind of a dataset, as far as the sources care.
enum class Kind { kUnsignedInt, kSignedInt, kFloat, kBool, kString, kOther };

/// What a dataset holds: element kind and size, and its shape (slowest axis first).
struct DatasetInfo {
  Kind kind = Kind::kOther;
  size_t element_bytes = 0;
  std::vector<int64_t> shape;

  /// NumPy-style name of the element type ("uint8", "float64", "int64", "bool", "string").
  std::string dtype_name() const;
  /// "[150,128,128,3]".
  std::string shape_text() const;
  /// Product of the shape past the first axis (elements per row); 1 for rank <= 1.
  int64_t row_elements() const;
};

class File;

/// One open dataset.
class Dataset {
 public:
  const DatasetInfo& info() const { return info_; }
  /// "file.hdf5: /data/demo_0/actions", for messages.
  const std::string& where() const { return where_; }
  int64_t rows() const { return info_.shape.empty() ? 1 : info_.shape[0]; }

  /// Fails unless the dataset is of `kind` (any of `kinds`) and its shape matches `shape`
  /// (-1 matches any extent), with a message naming the file, path and what was found.
  pmp::Status expect(std::initializer_list<Kind> kinds, const std::vector<int64_t>& shape,
                     const std::string& what) const;
  /// Reads rows [begin, end) of the first axis, converted by libhdf5 to `memory_type` (e.g.
  /// H5T_NATIVE_FLOAT), into `out`, which must hold (end - begin) * row_elements elements.
  pmp::Status read_rows(int64_t begin, int64_t end, hid_t memory_type, void* out,
                        size_t out_bytes) const;
  /// The whole dataset converted to T (uint8_t, int64_t, float, double).
  template <class T>
  pmp::Result<std::vector<T>> read_all() const;
  /// A 1-D dataset of strings (fixed or variable length, as h5py writes NumPy "S" arrays
  /// and str lists).
  pmp::Result<std::vector<std::string>> read_strings() const;

 private:
  friend class File;
  Id id_;
  DatasetInfo info_;
  std::string where_;
};

/// A file opened read-only.
class File {
 public:
  /// Opens `path` read-only. A missing, truncated or non-HDF5 file is an error naming it.
  static pmp::Result<File> open(const std::filesystem::path& path);

  /// The file name as given, for messages.
  const std::string& origin() const { return origin_; }
  /// "origin: path".
  std::string where(const std::string& path) const { return origin_ + ": " + path; }

  /// True if every component of the absolute `path` ("/data/demo_0/obs") exists.
  bool exists(const std::string& path) const;
  /// True if `path` exists and is a group.
  bool is_group(const std::string& path) const;
  /// Names of the members of a group, in libhdf5's name order.
  pmp::Result<std::vector<std::string>> members(const std::string& group) const;
  pmp::Result<Dataset> dataset(const std::string& path) const;

  /// A string attribute of an object (variable or fixed length); nullopt if absent.
  pmp::Result<std::optional<std::string>> string_attr(const std::string& object,
                                                      const std::string& name) const;
  /// A string attribute parsed as JSON; nullopt if absent.
  pmp::Result<std::optional<nlohmann::json>> json_attr(const std::string& object,
                                                       const std::string& name) const;
  /// A scalar numeric or boolean attribute (NumPy bools are HDF5 enums) as a double; nullopt
  /// if absent.
  pmp::Result<std::optional<double>> number_attr(const std::string& object,
                                                 const std::string& name) const;

 private:
  Id id_;
  std::string origin_;
};

/// Sorts names by the integer that follows `prefix` ("demo_2" before "demo_10"); names
/// without a number after the prefix come last, in text order.
void sort_numerically(std::vector<std::string>& names, const std::string& prefix);

}  // namespace pmp::ingest::h5
