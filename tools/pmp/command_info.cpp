// `pmp info`: the versions of every library pmp was built with, and the thread setup.
#include <cstdio>
#include <nlohmann/json.hpp>
#include <thread>

#include "cli.hpp"
#include "pmp/formats/build_info.hpp"
#include "pmp/ingest/build_info.hpp"
#include "pmp/preprocess/build_info.hpp"
#include "pmp/sim/build_info.hpp"
#ifdef PMP_WITH_TORCH
#include "pmp/train/build_info.hpp"
#endif

namespace pmp::cli {

void register_info(CLI::App& app) {
  auto* sub = app.add_subcommand("info", "Show the libraries pmp was built against");
  auto json = std::make_shared<bool>(false);
  sub->add_flag("--json", *json, "Print JSON");
  set_body(sub, [json] {
    nlohmann::ordered_json out;
    out["pmp"] = "0.1.0";
    out["hardware_threads"] = std::thread::hardware_concurrency();
    auto add = [&](const char* lib, const DependencyVersions& deps) {
      for (const auto& [name, version] : deps)
        out["libraries"][name] = {{"version", version}, {"used_by", lib}};
    };
    add("formats", formats::dependency_versions());
    add("ingest", ingest::dependency_versions());
    add("preprocess", preprocess::dependency_versions());
    add("sim", sim::dependency_versions());
#ifdef PMP_WITH_TORCH
    add("train", train::dependency_versions());
#endif
    if (*json) {
      std::printf("%s\n", out.dump(2).c_str());
      return kExitOk;
    }
    std::printf("pmp %s (%u hardware threads)\n", out["pmp"].get<std::string>().c_str(),
                std::thread::hardware_concurrency());
    for (const auto& [name, info] : out["libraries"].items())
      std::printf("  %-16s %-40s (%s)\n", name.c_str(), info["version"].get<std::string>().c_str(),
                  info["used_by"].get<std::string>().c_str());
    return kExitOk;
  });
}

}  // namespace pmp::cli
