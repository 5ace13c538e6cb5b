#include "cli.hpp"
namespace pmp::cli {
void register_preprocess(CLI::App& app) {
  auto* pre = app.add_subcommand("preprocess", "Compute point maps, clouds and statistics");
  register_preprocess_fill_depth(pre);
  register_preprocess_clouds(pre);
}
}  // namespace pmp::cli
