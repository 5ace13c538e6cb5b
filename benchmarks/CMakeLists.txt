# Benchmarks: library code shared by `pmp bench ...` and the standalone Google Benchmark programs.
add_library(pmp_bench_lib STATIC
  formats/format_bench.cpp
  preprocess/pointmap_bench.cpp
  preprocess/fill_depth_bench.cpp
  preprocess/sampling_bench.cpp)
target_include_directories(pmp_bench_lib PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(pmp_bench_lib PUBLIC pmp::formats pmp::preprocess PRIVATE zstd::libzstd_shared PkgConfig::LZ4 pmp_warnings)

if(PMP_BUILD_BENCHMARKS)
  # The same measurements as `pmp bench format`, as Google Benchmark cases.
  add_executable(pmp_format_gbench formats/format_gbench.cpp)
  target_link_libraries(pmp_format_gbench PRIVATE pmp_bench_lib benchmark::benchmark pmp_warnings)
endif()
