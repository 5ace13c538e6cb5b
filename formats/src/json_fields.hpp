// Typed access to JSON fields with messages that name the path of the offending field.
// Private to pmp_formats.
#pragma once

#include <stdexcept>
#include <string>

#include <nlohmann/json.hpp>

namespace pmp::formats::detail {

/// Thrown by the accessors below; carries "<path>: <problem>".
struct FieldError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

inline const nlohmann::json& field(const nlohmann::json& j, const char* key,
                                   const std::string& path) {
  if (!j.is_object()) throw FieldError(path + ": expected an object");
  auto it = j.find(key);
  if (it == j.end()) throw FieldError(path + "." + key + ": missing");
  return *it;
}

template <class T>
T get_as(const nlohmann::json& v, const std::string& path) {
  if constexpr (std::is_same_v<T, std::string>) {
    if (!v.is_string()) throw FieldError(path + ": expected a string");
  } else if constexpr (std::is_same_v<T, bool>) {
    if (!v.is_boolean()) throw FieldError(path + ": expected true/false");
  } else if constexpr (std::is_integral_v<T>) {
    if (!v.is_number_integer()) throw FieldError(path + ": expected an integer");
    if constexpr (std::is_unsigned_v<T>) {
      if (v.is_number_unsigned() ? false : v.get<int64_t>() < 0)
        throw FieldError(path + ": expected a non-negative integer");
    }
  } else if constexpr (std::is_floating_point_v<T>) {
    if (!v.is_number()) throw FieldError(path + ": expected a number");
  }
  return v.get<T>();
}

template <class T>
T get(const nlohmann::json& j, const char* key, const std::string& path) {
  return get_as<T>(field(j, key, path), path + "." + key);
}

inline const nlohmann::json& get_array(const nlohmann::json& j, const char* key,
                                       const std::string& path) {
  const auto& v = field(j, key, path);
  if (!v.is_array()) throw FieldError(path + "." + key + ": expected an array");
  return v;
}

inline const nlohmann::json& get_object(const nlohmann::json& j, const char* key,
                                        const std::string& path) {
  const auto& v = field(j, key, path);
  if (!v.is_object()) throw FieldError(path + "." + key + ": expected an object");
  return v;
}

}  // namespace pmp::formats::detail
