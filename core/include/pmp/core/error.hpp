// The exception tier (train, sim, evaluate, plot, the CLI): one exception type that carries a
// StatusCode, so the CLI maps every failure to an exit code and a message in one place.
//
//   PMP_CHECK(batch > 0, "batch_size must be >= 1, got ", batch);   // kInvalidArgument
//   auto ds = pmp::value_or_throw(Dataset::open(path));              // a Status becomes an Error
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>

#include "pmp/core/status.hpp"

namespace pmp {

/// A failure of the exception tier. what() is the message a user sees; code() says what kind
/// of failure it is (kInvalidArgument for bad configuration or input shapes, kNotFound,
/// kCorrupt, kIoError, kOutOfMemory, kInternal for a broken invariant, ...).
class Error : public std::runtime_error {
 public:
  Error(StatusCode code, const std::string& message) : std::runtime_error(message), code_(code) {}
  explicit Error(const Status& status) : Error(status.code, status.message) {}
  StatusCode code() const { return code_; }
  /// The same failure as a Status, for crossing back into the data tier.
  Status status() const { return make_error(code_, what()); }

 private:
  StatusCode code_;
};

/// Throws Error(status); status must have failed.
[[noreturn]] void throw_status(const Status& status);

/// Throws Error(status) when it failed.
inline void throw_if_error(const Status& status) {
  if (!status.ok()) throw_status(status);
}

/// The value of `result`, or throws Error(result.status()).
template <class T>
T value_or_throw(Result<T> result) {
  if (!result.ok()) throw_status(result.status());
  return std::move(result).value();
}

/// The Status of the exception in flight (call only inside a catch block): an Error keeps its
/// code, std::bad_alloc becomes kOutOfMemory, std::invalid_argument kInvalidArgument,
/// std::system_error kIoError, any other std::runtime_error kFailed (the libraries report bad
/// files and runs with it) and anything else (a logic_error, a foreign exception) kInternal,
/// each with its message.
Status status_of_current_exception();

namespace detail {
template <class... Parts>
std::string concat(const Parts&... parts) {
  std::ostringstream out;
  (out << ... << parts);
  return out.str();
}
}  // namespace detail

}  // namespace pmp

/// Throws pmp::Error(kInvalidArgument, <the streamed message parts>) unless `cond` holds. For
/// checks of what a caller passed: the message is for the user and names the offending value.
#define PMP_CHECK(cond, ...)                                                                       \
  do {                                                                                             \
    if (!(cond))                                                                                   \
      throw ::pmp::Error(::pmp::StatusCode::kInvalidArgument, ::pmp::detail::concat(__VA_ARGS__)); \
  } while (0)

/// Throws pmp::Error(kInternal, "internal error at file:line: (cond) ...") unless `cond`
/// holds. For invariants pmp itself must keep; a failure is a bug to report.
#define PMP_INTERNAL_ASSERT(cond, ...)                                                        \
  do {                                                                                        \
    if (!(cond))                                                                              \
      throw ::pmp::Error(::pmp::StatusCode::kInternal,                                        \
                         ::pmp::detail::concat("internal error at ", __FILE__, ":", __LINE__, \
                                               ": (" #cond ") " __VA_OPT__(, ) __VA_ARGS__)); \
  } while (0)
