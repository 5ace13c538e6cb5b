#include "cli.hpp"
namespace pmp::cli {
void register_generate(CLI::App&) {}
}  // namespace pmp::cli
