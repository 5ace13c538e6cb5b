#include "cli.hpp"
namespace pmp::cli {
void register_bench_sampling(CLI::App*) {}
}  // namespace pmp::cli
