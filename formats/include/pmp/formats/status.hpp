// Errors as values for the formats library: Status and Result<T>.
#pragma once

#include <optional>
#include <string>
#include <utility>
#include <variant>

namespace pmp::formats {

/// What kind of failure a Status reports; the CLI maps kInvalidInput/kCorrupt/kUnsupported to
/// exit code 1.
enum class StatusCode : int {
  kOk = 0,
  kInvalidArgument,  ///< the caller passed something inconsistent (wrong shape, unknown stream)
  kNotFound,         ///< a dataset, episode, stream or file does not exist
  kCorrupt,          ///< stored bytes fail a checksum, are truncated or do not parse
  kUnsupported,      ///< written by a newer pmp, or a codec/dtype combination not supported
  kIoError,          ///< the operating system refused a read, write, fsync or rename
  kAlreadyExists,    ///< an episode key or stream that must be new already exists
  kBusy,             ///< another writer holds the dataset lock
};

/// Human-readable name of a status code, e.g. "corrupt".
const char* status_code_name(StatusCode code);

/// The result of an operation that returns nothing. The message names the dataset, episode,
/// stream and chunk involved, so it can be shown to a user as it is.
struct [[nodiscard]] Status {
  StatusCode code = StatusCode::kOk;
  std::string message;

  static Status ok() { return {}; }
  bool is_ok() const { return code == StatusCode::kOk; }
  explicit operator bool() const { return is_ok(); }
};

/// Builds a failed Status.
inline Status make_error(StatusCode code, std::string message) {
  return Status{code, std::move(message)};
}

/// A value or the Status that explains why there is none.
template <class T>
class [[nodiscard]] Result {
 public:
  Result(T value) : value_(std::move(value)) {}  // NOLINT: implicit by design
  Result(Status status) : status_(std::move(status)) {}  // NOLINT: implicit by design

  bool is_ok() const { return value_.has_value(); }
  explicit operator bool() const { return is_ok(); }
  const Status& status() const { return status_; }

  T& value() & { return *value_; }
  const T& value() const& { return *value_; }
  T&& value() && { return std::move(*value_); }
  T* operator->() { return &*value_; }
  const T* operator->() const { return &*value_; }
  T& operator*() & { return *value_; }
  const T& operator*() const& { return *value_; }

 private:
  std::optional<T> value_;
  Status status_;
};

}  // namespace pmp::formats

/// Returns early from the enclosing function if `expr` (a Status) failed.
#define PMP_RETURN_IF_ERROR(expr)              \
  do {                                         \
    ::pmp::formats::Status pmp_status_ = (expr); \
    if (!pmp_status_.is_ok()) return pmp_status_; \
  } while (0)
