// Runs the pmp binary from a test and captures its exit code, stdout and stderr.
#pragma once

#include <sys/wait.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "test_support.hpp"

namespace pmp::testing {

struct Outcome {
  int rc = -1;
  std::string out, err;
};

/// The pmp binary under test: $PMP_BINARY, which pmp_add_test sets for every test ctest runs;
/// "" when unset (a test binary started by hand). Tests assert it is set, with this message:
/// a skipped CLI test would hide that nothing was checked.
inline std::string pmp_binary() {
  const char* binary = std::getenv("PMP_BINARY");
  return binary ? binary : "";
}
inline constexpr const char* kNoPmpBinary =
    "PMP_BINARY is not set: run through ctest, or set it to build/tools/pmp";

/// Single-quotes `s` for /bin/sh.
inline std::string quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

/// Runs `binary args` (args already shell-quoted where needed) with stdin closed; stdout and
/// stderr go through files in `scratch`.
inline Outcome run_pmp(const std::string& binary, const std::filesystem::path& scratch,
                       const std::string& args) {
  const auto out = scratch / "stdout", err = scratch / "stderr";
  const std::string command = quote(binary) + " " + args + " >" + quote(out.string()) + " 2>" +
                              quote(err.string()) + " </dev/null";
  const int status = std::system(command.c_str());
  Outcome r;
  r.rc = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  r.out = read_all(out);
  r.err = read_all(err);
  return r;
}

}  // namespace pmp::testing
