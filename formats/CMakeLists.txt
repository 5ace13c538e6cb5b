pmp_add_library(formats
  SOURCES
    src/build_info.cpp
    src/types.cpp
    src/codec.cpp
    src/stats.cpp
    src/manifest.cpp
    src/episode_table.cpp
    src/checkpoint.cpp
    src/storage.cpp
    src/upgrade.cpp
    src/reader.cpp
    src/writer.cpp
    src/merge.cpp
    src/repair.cpp
    src/file_io.cpp
    src/npy.cpp
    src/synthetic.cpp
    src/render.cpp
    src/summary.cpp
    src/identity.cpp
  PUBLIC_DEPS pmp::core nlohmann_json::nlohmann_json
  PRIVATE_DEPS pmp::plot zstd::libzstd_shared PkgConfig::LZ4 ${OpenCV_LIBS} Threads::Threads)
target_include_directories(pmp_formats SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
