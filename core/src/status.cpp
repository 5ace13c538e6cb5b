#include "pmp/core/status.hpp"

#include <cstdio>
#include <cstdlib>
#include <new>
#include <stdexcept>
#include <system_error>

#include "pmp/core/error.hpp"

namespace pmp {

const char* status_code_name(StatusCode code) {
  switch (code) {
    case StatusCode::kOk:
      return "ok";
    case StatusCode::kInvalidArgument:
      return "invalid argument";
    case StatusCode::kNotFound:
      return "not found";
    case StatusCode::kCorrupt:
      return "corrupt";
    case StatusCode::kUnsupported:
      return "unsupported";
    case StatusCode::kIoError:
      return "i/o error";
    case StatusCode::kAlreadyExists:
      return "already exists";
    case StatusCode::kBusy:
      return "busy";
    case StatusCode::kOutOfMemory:
      return "out of memory";
    case StatusCode::kFailed:
      return "failed";
    case StatusCode::kInternal:
      return "internal error";
  }
  return "unknown";
}

namespace detail {
void die_on_value_of_error(const Status& status) {
  std::fprintf(stderr, "pmp: value() of a failed Result: %s: %s\n", status_code_name(status.code),
               status.message.c_str());
  std::abort();
}
}  // namespace detail

void throw_status(const Status& status) {
  if (status.ok()) throw Error(StatusCode::kInternal, "throw_status called with an OK Status");
  throw Error(status);
}

Status status_of_current_exception() {
  try {
    throw;
  } catch (const Error& e) {
    return make_error(e.code(), e.what());
  } catch (const std::bad_alloc&) {
    return make_error(StatusCode::kOutOfMemory, "out of memory");
  } catch (const std::invalid_argument& e) {
    return make_error(StatusCode::kInvalidArgument, e.what());
  } catch (const std::system_error& e) {
    return make_error(StatusCode::kIoError, e.what());
  } catch (const std::runtime_error& e) {
    return make_error(StatusCode::kFailed, e.what());
  } catch (const std::exception& e) {
    return make_error(StatusCode::kInternal, e.what());
  } catch (...) {
    return make_error(StatusCode::kInternal, "an exception that is not a std::exception");
  }
}

}  // namespace pmp
