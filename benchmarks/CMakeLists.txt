# Benchmarks: library code shared by `pmp bench ...` and the standalone Google Benchmark programs.
add_library(pmp_bench_lib STATIC
  formats/format_bench.cpp
  formats/scale_bench.cpp
  preprocess/pointmap_bench.cpp
  preprocess/fill_depth_bench.cpp
  preprocess/sampling_bench.cpp
  datasets/loader_bench.cpp
  sim/sim_bench.cpp
  train/train_bench.cpp
  view/view_bench.cpp)
target_include_directories(pmp_bench_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(pmp_bench_lib PRIVATE
  PMP_CALVIN_BASELINE_SCRIPT="${CMAKE_CURRENT_SOURCE_DIR}/datasets/calvin_npz_baseline.py")
target_link_libraries(pmp_bench_lib PUBLIC pmp::formats pmp::preprocess pmp::datasets
  PRIVATE pmp::sim pmp::view PkgConfig::HTTPLIB zstd::libzstd_shared PkgConfig::LZ4 pmp_warnings)

if(PMP_BUILD_BENCHMARKS)
  # The same measurements as `pmp bench format`, as Google Benchmark cases.
  add_executable(pmp_format_gbench formats/format_gbench.cpp)
  target_link_libraries(pmp_format_gbench PRIVATE pmp_bench_lib benchmark::benchmark pmp_warnings)
endif()

# The policy benchmark needs LibTorch, so it is its own library (pmp_bench_lib builds without
# torch, e.g. in the sanitizer build).
if(PMP_WITH_TORCH)
  add_library(pmp_train_bench_lib STATIC train/policy_bench.cpp)
  target_include_directories(pmp_train_bench_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(pmp_train_bench_lib PUBLIC nlohmann_json::nlohmann_json PRIVATE pmp::train pmp_warnings)
  target_precompile_headers(pmp_train_bench_lib REUSE_FROM pmp_train)  # one torch PCH for all
  target_compile_definitions(pmp_train_bench_lib PRIVATE
    PMP_POLICY_REFERENCE_SCRIPT="${CMAKE_CURRENT_SOURCE_DIR}/train/policy_reference.py")
  # `pmp bench serve`: the policy server's loopback overhead.
  add_library(pmp_serve_bench_lib STATIC evaluate/serve_bench.cpp)
  target_include_directories(pmp_serve_bench_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(pmp_serve_bench_lib PUBLIC pmp_train_bench_lib PRIVATE pmp::inference pmp_warnings)
  target_precompile_headers(pmp_serve_bench_lib REUSE_FROM pmp_train)
endif()
