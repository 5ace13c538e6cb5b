#include "cli.hpp"
namespace pmp::cli {
void register_preprocess_clouds(CLI::App*) {}
void register_export_ply(CLI::App&) {}
}  // namespace pmp::cli
