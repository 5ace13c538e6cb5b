#include "cli.hpp"
namespace pmp::cli {
void register_preprocess_fill_depth(CLI::App*) {}
}  // namespace pmp::cli
