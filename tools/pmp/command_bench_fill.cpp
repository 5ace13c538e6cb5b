#include "cli.hpp"
namespace pmp::cli {
void register_bench_fill_depth(CLI::App*) {}
}  // namespace pmp::cli
