#include "cli.hpp"
namespace pmp::cli {
void register_format_commands(CLI::App&) {}
}  // namespace pmp::cli
