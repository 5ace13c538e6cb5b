// Typed reads of JSON fields, with one wording for their errors: "<path>: expected an integer
// >= 1, got \"x\"". Used by every configuration and manifest reader.
//
//   pmp::fields::get<int>(j, "batch_size", "loader")          // throws FieldError on a bad field
//   pmp::fields::read(j, "batch_size", "loader", config.batch_size, /*min=*/1)  // optional field
#pragma once

#include <limits>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

namespace pmp::fields {

/// Thrown by the readers below; what() is "<path>: <problem>".
struct FieldError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// A short rendering of `v` for messages (strings quoted, long values cut).
std::string excerpt(const nlohmann::json& v);

/// The field `key` of the object `j`; FieldError if `j` is not an object or has no such key.
const nlohmann::json& field(const nlohmann::json& j, const char* key, const std::string& path);

/// `v` as T (std::string, bool, an integer or a floating-point type), with range checks: an
/// integer must fit T; `min` is the smallest value accepted.
template <class T>
T get_as(const nlohmann::json& v, const std::string& path,
         T min = std::numeric_limits<T>::lowest()) {
  auto fail = [&](const std::string& expected) {
    throw FieldError(path + ": expected " + expected + ", got " + excerpt(v));
  };
  if constexpr (std::is_same_v<T, std::string>) {
    if (!v.is_string()) fail("a string");
    return v.get<std::string>();
  } else if constexpr (std::is_same_v<T, bool>) {
    if (!v.is_boolean()) fail("true or false");
    return v.get<bool>();
  } else if constexpr (std::is_integral_v<T>) {
    const std::string bound = min > std::numeric_limits<T>::lowest()
                                  ? " >= " + std::to_string(min)
                                  : (std::is_unsigned_v<T> ? " >= 0" : "");
    if (!v.is_number_integer()) fail("an integer" + bound);
    if (v.is_number_unsigned()) {
      if (v.get<uint64_t>() > static_cast<uint64_t>(std::numeric_limits<T>::max()))
        fail("an integer" + bound + " that fits " + std::to_string(sizeof(T) * 8) + " bits");
    } else {
      const int64_t x = v.get<int64_t>();
      if (x < 0 && std::is_unsigned_v<T>) fail("an integer" + bound);
      if constexpr (std::is_signed_v<T>)
        if (x < int64_t(std::numeric_limits<T>::lowest()) ||
            x > int64_t(std::numeric_limits<T>::max()))
          fail("an integer" + bound + " that fits " + std::to_string(sizeof(T) * 8) + " bits");
    }
    const T x = v.get<T>();
    if (x < min) fail("an integer" + bound);
    return x;
  } else {
    static_assert(std::is_floating_point_v<T>, "get_as reads strings, bools and numbers");
    if (!v.is_number()) fail("a number");
    const T x = v.get<T>();
    if (x < min) fail("a number >= " + std::to_string(min));
    return x;
  }
}

/// The field `key` of `j` as T (see get_as); FieldError naming "<path>.<key>" otherwise.
template <class T>
T get(const nlohmann::json& j, const char* key, const std::string& path,
      T min = std::numeric_limits<T>::lowest()) {
  return get_as<T>(field(j, key, path), path + "." + key, min);
}

/// Reads the optional field `key` into `out` when present (keeps `out` otherwise).
template <class T>
void read(const nlohmann::json& j, const char* key, const std::string& path, T& out,
          T min = std::numeric_limits<T>::lowest()) {
  if (j.is_object() && j.contains(key)) out = get<T>(j, key, path, min);
}

/// Reads the keys of one JSON object into a configuration struct; finish() rejects the keys
/// nobody asked for, so that a typo is an error instead of a silently ignored setting.
///
///   fields::ObjectReader r(j, "loader");
///   r.read("batch_size", config.batch_size, 1);   // absent or null: keeps the default
///   r.finish();                                   // "loader.bach_size: unknown key (known: ...)"
class ObjectReader {
 public:
  /// FieldError "<path>: expected an object" unless `j` is one. `path` "" is the top level.
  ObjectReader(const nlohmann::json& j, std::string path);

  /// "<path>.<key>" (or "<key>" at the top level).
  std::string key_path(const std::string& key) const;
  /// The value of `key` (marked as known), or nullptr when absent or null.
  const nlohmann::json* find(const std::string& key);
  /// Reads `key` into `out` when present (see get_as for the checks).
  template <class T>
  void read(const std::string& key, T& out, T min = std::numeric_limits<T>::lowest()) {
    if (const nlohmann::json* v = find(key)) out = get_as<T>(*v, key_path(key), min);
  }
  /// Reads a number in [min, max] ((min, max] when `exclusive`) into `out` when present.
  void number(const std::string& key, double& out, double min, bool exclusive = false,
              double max = std::numeric_limits<double>::infinity());
  /// FieldError naming the first key that no find()/read() asked for, and the known ones.
  void finish() const;

 private:
  const nlohmann::json& j_;
  std::string path_;
  std::vector<std::string> known_;
};

/// The field `key` of `j`, which must be an array.
const nlohmann::json& get_array(const nlohmann::json& j, const char* key, const std::string& path);
/// The field `key` of `j`, which must be an object.
const nlohmann::json& get_object(const nlohmann::json& j, const char* key, const std::string& path);

}  // namespace pmp::fields
