// pmp: the command-line entry point. Subcommands are registered by the command_*.cpp files.
#include <cstdio>
#include <exception>

#include "cli.hpp"
#include "pmp/core/error.hpp"

namespace pmp::cli {
int run_chosen(CLI::App& app);
}

int main(int argc, char** argv) {
  using namespace pmp::cli;
  CLI::App app{
      "pmp: multi-modal imitation learning on point maps.\n"
      "Converts robot demonstrations into chunked, verified datasets and works with them."};
  app.require_subcommand(0, 1);
  app.set_version_flag("--version", "pmp 0.1.0");
  register_info(app);
  register_format_commands(app);
  register_bench(app);
  register_demo(app);
  register_eval(app);
  register_generate(app);
  register_ingest(app);
  register_preprocess(app);
  register_export_ply(app);
  register_sim(app);
  register_view(app);
#if PMP_WITH_TORCH
  register_policy(app);   // policy presets|config, bench policy (needs bench registered)
  register_train(app);    // train
  register_serve(app);    // serve, bench serve (needs bench registered)
  register_explain(app);  // explain (Grad-CAM++)
#endif
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return kExitUsage;
  }
  try {
    return run_chosen(app);
  } catch (const UsageError& e) {
    std::fprintf(stderr, "pmp: %s\n", e.what());
    return kExitUsage;
  } catch (const UserError& e) {
    std::fprintf(stderr, "pmp: error: %s\n", e.what());
    return kExitBadInput;
  } catch (...) {
    // Every other failure by its code (core/error.hpp: pmp::Error keeps its own, bad_alloc is
    // out of memory, the libraries' invalid_argument and runtime_error are errors the message
    // explains, anything else a bug): one line, exit 1. Commands need not translate them.
    const pmp::Status s = pmp::status_of_current_exception();
    const char* label = s.code == pmp::StatusCode::kInternal      ? "internal error"
                        : s.code == pmp::StatusCode::kOutOfMemory ? "out of memory"
                                                                  : "error";
    std::fprintf(stderr, "pmp: %s: %s\n", label, s.message.c_str());
    return kExitBadInput;
  }
}
