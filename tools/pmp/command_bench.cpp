#include "cli.hpp"
namespace pmp::cli {
void register_bench(CLI::App&) {}
}  // namespace pmp::cli
