# Converters from source layouts (teleop logs, ALOHA HDF5, CALVIN, robomimic) — issue 3.
pmp_add_library(ingest
  SOURCES src/build_info.cpp
  PUBLIC_DEPS pmp::formats
  PRIVATE_DEPS HDF5::HDF5 ZLIB::ZLIB Eigen3::Eigen)
