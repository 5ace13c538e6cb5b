# The single `pmp` command: thin subcommands over the libraries.
add_executable(pmp
  pmp/main.cpp
  pmp/cli.cpp
  pmp/command_info.cpp
  pmp/command_format.cpp
  pmp/command_bench.cpp
  pmp/command_demo.cpp
  pmp/command_generate.cpp
  pmp/command_ingest.cpp
  pmp/command_ingest_calvin.cpp
  pmp/command_ingest_robomimic.cpp
  pmp/command_ingest_aloha.cpp
  pmp/command_ingest_teleop.cpp
  pmp/command_ingest_rosbag2.cpp
  pmp/command_ingest_gello.cpp
  pmp/command_preprocess.cpp
  pmp/command_preprocess_fill.cpp
  pmp/command_preprocess_clouds.cpp
  pmp/command_bench_pointmap.cpp
  pmp/command_bench_fill.cpp
  pmp/command_bench_sampling.cpp
  pmp/command_bench_loader.cpp
  pmp/command_eval.cpp
  pmp/command_sim.cpp
  pmp/command_bench_sim.cpp
  pmp/command_bench_train.cpp
  pmp/command_view.cpp
  pmp/command_bench_view.cpp)
target_include_directories(pmp PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
# CLI11 and nlohmann/json cost ~8 s of compile per translation unit (more under ASan); every
# command file includes them, so they are parsed once.
target_precompile_headers(pmp PRIVATE <CLI/CLI.hpp> <nlohmann/json.hpp> <filesystem> <map>
                          <string> <vector>)
# Even with the header precompiled, each command file spends ~10 s instantiating the same CLI11
# and JSON code; compiled in batches of 8 (a unity build) the 28 files take a sixth of the time
# (measured: 8 files, 91 s one by one, 15 s as one). File-local names must therefore be unique
# across the command files.
set_target_properties(pmp PROPERTIES UNITY_BUILD ${PMP_UNITY_BUILD} UNITY_BUILD_BATCH_SIZE 8)
target_link_libraries(pmp PRIVATE pmp::formats pmp::ingest pmp::preprocess pmp::datasets pmp::sim
                      pmp::evaluate pmp::view pmp::plot pmp_bench_lib CLI11::CLI11 pmp_warnings)
if(PMP_WITH_TORCH)
  target_sources(pmp PRIVATE pmp/command_policy.cpp pmp/command_train.cpp pmp/command_serve.cpp
                 pmp/command_explain.cpp)
  target_link_libraries(pmp PRIVATE pmp::train pmp::inference pmp_train_bench_lib pmp_serve_bench_lib)
  target_compile_definitions(pmp PRIVATE PMP_WITH_TORCH=1)
endif()
