// A safe reader for the Python pickles NumPy writes for object arrays (np.save(...,
// allow_pickle=True) of dicts, lists, tuples, strings, numbers and numpy arrays), as in
// CALVIN's lang_annotations/auto_lang_ann.npy.
//
// It is not an unpickler: it executes nothing. It understands the opcodes of protocols 2 to 5
// for plain containers and scalars, and rebuilds exactly these callables by their known
// meaning: numpy.core.multiarray._reconstruct + ndarray.__setstate__, numpy.dtype,
// numpy.core.multiarray.scalar, numpy.core.numeric._frombuffer, _codecs.encode (protocol 2
// bytes) and collections.OrderedDict (also under numpy._core for NumPy 2). Any other global is
// refused with its name. Objects live in an arena owned by the result, so self-referencing or
// deeply nested input cannot leak or overflow the stack; the object count is bounded.
#pragma once

#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::ingest::pickle {

enum class Kind {
  kNone,
  kBool,
  kInt,
  kFloat,
  kStr,    ///< UTF-8 text in `text`
  kBytes,  ///< raw bytes in `text`
  kList,
  kTuple,
  kSet,
  kDict,
  kArray,   ///< numpy array: descr, shape, fortran_order, data (numbers) or items (objects)
  kDType,   ///< numpy dtype: descr
  kGlobal,  ///< an allowed callable or class, by "module.name" in `text`
};

struct Object {
  Kind kind = Kind::kNone;
  bool boolean = false;
  int64_t integer = 0;
  double real = 0;
  std::string text;                  ///< str, bytes, global name
  std::vector<const Object*> items;  ///< list, tuple, set; object array elements
  std::vector<std::pair<const Object*, const Object*>> entries;  ///< dict, in insertion order
  // Arrays and dtypes.
  std::string descr;  ///< NumPy type string with byte order, e.g. "<f4", "|u1", "|O"
  std::vector<int64_t> shape;
  bool fortran_order = false;
  std::string data;    ///< raw element bytes of numeric arrays
  bool built = false;  ///< an array or dtype whose state was set by BUILD

  /// The value under key `key` of a dict with string keys, or nullptr.
  const Object* get(std::string_view key) const;
  /// "dict", "list", "numpy array <f4 (3, 1, 384)", ... for messages.
  std::string describe() const;
};

struct Limits {
  size_t max_objects = size_t{1} << 22;  ///< objects created, all kinds
};

/// The objects of one pickle. `root` is what STOP returned.
struct Document {
  std::vector<std::unique_ptr<Object>> arena;
  const Object* root = nullptr;
};

/// Reads a pickle. Errors start with `origin` and say the byte offset and opcode.
pmp::Result<Document> parse(std::span<const uint8_t> bytes, const std::string& origin,
                            Limits limits = {});

}  // namespace pmp::ingest::pickle
