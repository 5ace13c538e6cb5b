#include "cli.hpp"
namespace pmp::cli {
void register_bench_pointmap(CLI::App*) {}
}  // namespace pmp::cli
