// Reading measured figures from JSON, where null stands for "not measured" (NaN): the one
// rule the offline-metrics and chunk-error records share. Internal to evaluate/src.
#pragma once

#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pmp/core/json_reader.hpp"

namespace pmp::evaluate {

/// `key` as an array of numbers into `out`, null elements as NaN; absent or null: unchanged.
/// fields::FieldError naming the key otherwise.
inline void read_numbers(fields::ObjectReader& r, const std::string& key,
                         std::vector<double>& out) {
  const nlohmann::json* v = r.find(key);
  if (!v) return;
  if (!v->is_array())
    throw fields::FieldError(r.key_path(key) + ": expected an array of numbers, got " +
                             fields::excerpt(*v));
  out.clear();
  for (const auto& x : *v)
    out.push_back(x.is_null() ? std::numeric_limits<double>::quiet_NaN()
                              : fields::get_as<double>(x, r.key_path(key)));
}

}  // namespace pmp::evaluate
