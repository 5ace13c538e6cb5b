// Shared plumbing of the pmp subcommands: registration, exit codes, errors, output.
#pragma once

#include <functional>
#include <stdexcept>
#include <string>

#include <CLI/CLI.hpp>

#include "pmp/formats/status.hpp"

namespace pmp::cli {

/// Exit codes of every pmp command.
inline constexpr int kExitOk = 0;
inline constexpr int kExitBadInput = 1;  ///< bad data or a failed check; one line on stderr
inline constexpr int kExitUsage = 2;     ///< bad flags or arguments

/// A failure the user caused (bad file, failed verification): printed as one line, exit 1.
struct UserError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// Throws UserError with the status message if `status` failed.
void check(const formats::Status& status);
template <class T>
T check(formats::Result<T> result) {
  if (!result.is_ok()) check(result.status());
  return std::move(result).value();
}

/// A subcommand's body, run after parsing; returns the exit code.
using CommandBody = std::function<int()>;

/// Registers `app`'s subcommand body; main() runs the one the user chose.
void set_body(CLI::App* sub, CommandBody body);

/// True when stdout is a terminal (progress bars are drawn only then).
bool stdout_is_terminal();

// Each command file registers its subcommands here.
void register_info(CLI::App& app);
void register_format_commands(CLI::App& app);  // inspect, verify, export, render
void register_bench(CLI::App& app);
void register_demo(CLI::App& app);
void register_generate(CLI::App& app);

}  // namespace pmp::cli
