// What a request handler of the viewer returns, and the query parsing they share.
#pragma once

#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace pmp::view {

/// An HTTP response before it is written.
struct Reply {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;  ///< extra headers (X-Pmp-...)
  /// The same request always gets the same bytes (a dataset version is immutable): the server
  /// may keep it in its cache.
  bool cacheable = false;
};

/// A request the viewer refuses: 4xx with this message (JSON {"error": message}).
struct HttpError : std::runtime_error {
  int status;
  HttpError(int status_code, const std::string& message)
      : std::runtime_error(message), status(status_code) {}
};

inline Reply json_reply(const nlohmann::json& json, bool cacheable = false) {
  Reply r;
  r.body = json.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  r.cacheable = cacheable;
  return r;
}

/// The query parameters of a request, read with range checks that name the parameter.
class Query {
 public:
  Query() = default;
  explicit Query(std::map<std::string, std::string> params) : params_(std::move(params)) {}

  bool has(const std::string& name) const { return params_.count(name) > 0; }
  std::string text(const std::string& name, const std::string& fallback = "") const {
    auto it = params_.find(name);
    return it == params_.end() ? fallback : it->second;
  }
  /// An integer in [lo, hi]; `fallback` when absent. 400 when malformed or out of range.
  int64_t integer(const std::string& name, int64_t lo, int64_t hi, int64_t fallback) const;
  /// Same, but the parameter must be given.
  int64_t required_integer(const std::string& name, int64_t lo, int64_t hi) const;

 private:
  std::map<std::string, std::string> params_;
};

/// `text` parsed as a whole decimal integer, or 400 naming `what`.
int64_t parse_integer(const std::string& text, const std::string& what);

}  // namespace pmp::view
