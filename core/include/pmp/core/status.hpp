// Errors as values for pmp's data tier (formats, ingest, preprocess, datasets): Status and
// Result<T>, named as in mcap and absl: `s.ok()` asks, `pmp::OkStatus()` makes.
//
//   pmp::Result<Dataset> ds = Dataset::open(path);
//   if (!ds.ok()) return ds.status();        // or PMP_RETURN_IF_ERROR(...) for a Status
//   use(*ds);
#pragma once

#include <optional>
#include <string>
#include <utility>

namespace pmp {

/// What kind of failure a Status reports. The CLI maps codes to exit codes in one place
/// (tools/pmp/main.cpp): bad input and corrupt data exit 1, misuse exits 2.
enum class StatusCode : int {
  kOk = 0,
  kInvalidArgument,  ///< the caller passed something inconsistent (wrong shape, unknown stream)
  kNotFound,         ///< a dataset, episode, stream or file does not exist
  kCorrupt,          ///< stored bytes fail a checksum, are truncated or do not parse
  kUnsupported,      ///< written by a newer pmp, or a codec/dtype combination not supported
  kIoError,          ///< the operating system refused a read, write, fsync or rename
  kAlreadyExists,    ///< an episode key or stream that must be new already exists
  kBusy,             ///< another writer holds the dataset lock
  kOutOfMemory,      ///< an allocation failed
  /// an operation could not be done with what it was given, for the reason its message names
  /// (the libraries' std::runtime_error: a run without checkpoints, a dataset without a stream)
  kFailed,
  kInternal,  ///< a broken invariant inside pmp (a bug, not bad input)
};

/// Human-readable name of a status code, e.g. "corrupt".
const char* status_code_name(StatusCode code);

/// The result of an operation that returns nothing. The message names the dataset, episode,
/// stream and chunk involved, so it can be shown to a user as it is.
struct [[nodiscard]] Status {
  StatusCode code = StatusCode::kOk;
  std::string message;

  /// True when the operation succeeded.
  bool ok() const { return code == StatusCode::kOk; }
  explicit operator bool() const { return ok(); }
};

/// The successful Status.
inline Status OkStatus() { return {}; }

/// Builds a failed Status.
inline Status make_error(StatusCode code, std::string message) {
  return Status{code, std::move(message)};
}

namespace detail {
/// Prints "pmp: value() of a failed Result: <code>: <message>" and aborts: reading the value of
/// an error is a bug in the caller, never a recoverable condition.
[[noreturn]] void die_on_value_of_error(const Status& status);
}  // namespace detail

/// A value or the Status that explains why there is none.
template <class T>
class [[nodiscard]] Result {
 public:
  Result(T value) : value_(std::move(value)) {}         // NOLINT: implicit by design
  Result(Status status) : status_(std::move(status)) {  // NOLINT: implicit by design
    if (status_.ok()) status_ = make_error(StatusCode::kInternal, "Result made from an OK Status");
  }

  /// True when the Result holds a value.
  bool ok() const { return value_.has_value(); }
  explicit operator bool() const { return ok(); }
  /// OkStatus() when there is a value, else the error.
  const Status& status() const { return status_; }

  T& value() & { return checked(), *value_; }
  const T& value() const& { return checked(), *value_; }
  T&& value() && { return checked(), std::move(*value_); }
  /// The value, or `fallback` when there is none.
  T value_or(T fallback) const& { return ok() ? *value_ : std::move(fallback); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }

 private:
  void checked() const {
    if (!value_.has_value()) detail::die_on_value_of_error(status_);
  }
  std::optional<T> value_;
  Status status_;
};

}  // namespace pmp

/// Returns early from the enclosing function if `expr` (a Status) failed.
#define PMP_RETURN_IF_ERROR(expr)              \
  do {                                         \
    ::pmp::Status pmp_status_ = (expr);        \
    if (!pmp_status_.ok()) return pmp_status_; \
  } while (0)
