#include "pmp/core/json_reader.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

namespace pmp::fields {

std::string excerpt(const nlohmann::json& v) {
  std::string s = v.dump();
  if (s.size() > 40) s = s.substr(0, 37) + "...";
  return s;
}

const nlohmann::json& field(const nlohmann::json& j, const char* key, const std::string& path) {
  if (!j.is_object()) throw FieldError(path + ": expected an object, got " + excerpt(j));
  auto it = j.find(key);
  if (it == j.end()) throw FieldError(path + "." + key + ": missing");
  return *it;
}

const nlohmann::json& get_array(const nlohmann::json& j, const char* key, const std::string& path) {
  const auto& v = field(j, key, path);
  if (!v.is_array()) throw FieldError(path + "." + key + ": expected an array, got " + excerpt(v));
  return v;
}

const nlohmann::json& get_object(const nlohmann::json& j, const char* key,
                                 const std::string& path) {
  const auto& v = field(j, key, path);
  if (!v.is_object())
    throw FieldError(path + "." + key + ": expected an object, got " + excerpt(v));
  return v;
}

ObjectReader::ObjectReader(const nlohmann::json& j, std::string path)
    : j_(j), path_(std::move(path)) {
  if (!j_.is_object())
    throw FieldError((path_.empty() ? std::string("(top level)") : path_) +
                     ": expected an object, got " + excerpt(j_));
}

std::string ObjectReader::key_path(const std::string& key) const {
  return path_.empty() ? key : path_ + "." + key;
}

const nlohmann::json* ObjectReader::find(const std::string& key) {
  known_.push_back(key);
  const auto it = j_.find(key);
  return it == j_.end() || it->is_null() ? nullptr : &*it;
}

void ObjectReader::number(const std::string& key, double& out, double min, bool exclusive,
                          double max) {
  const nlohmann::json* v = find(key);
  if (!v) return;
  const bool ok = v->is_number() &&
                  (exclusive ? v->get<double>() > min : v->get<double>() >= min) &&
                  v->get<double>() <= max;
  if (!ok) {
    std::ostringstream s;
    s << key_path(key) << ": expected a number " << (exclusive ? "> " : ">= ") << min;
    if (std::isfinite(max)) s << " and <= " << max;
    throw FieldError(s.str() + ", got " + excerpt(*v));
  }
  out = v->get<double>();
}

void ObjectReader::finish() const {
  for (const auto& [k, v] : j_.items()) {
    if (std::find(known_.begin(), known_.end(), k) != known_.end()) continue;
    std::string names;
    for (const auto& n : known_) names += (names.empty() ? "" : ", ") + n;
    throw FieldError(key_path(k) + ": unknown key (known here: " + names + ")");
  }
}

}  // namespace pmp::fields
