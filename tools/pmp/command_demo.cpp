#include "cli.hpp"
namespace pmp::cli {
void register_demo(CLI::App&) {}
}  // namespace pmp::cli
