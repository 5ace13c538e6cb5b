# Converters from source layouts (teleop logs, ROS 2 bags, GELLO, ALOHA HDF5, CALVIN, robomimic).
pmp_add_library(ingest
  SOURCES
    src/build_info.cpp
    src/driver.cpp
    src/pose.cpp
    src/cameras.cpp
    src/zip_reader.cpp
    src/pickle_reader.cpp
    src/calvin.cpp
    src/hdf5_io.cpp
    src/hdf5_sources.cpp
    src/robomimic.cpp
    src/aloha.cpp
    src/align.cpp
    src/teleop.cpp
    src/teleop_log.cpp
    src/aligned_episode.cpp
    src/mcap_reader.cpp
    src/ros2msg.cpp
    src/bag.cpp
    src/ros_messages.cpp
    src/rosbag2_map.cpp
    src/rosbag2.cpp
    src/gello.cpp
  PUBLIC_DEPS pmp::formats
  PRIVATE_DEPS HDF5::HDF5 ZLIB::ZLIB Eigen3::Eigen ${OpenCV_LIBS} zstd::libzstd_shared
    PkgConfig::LZ4 yaml-cpp SQLite::SQLite3)
target_include_directories(pmp_ingest SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
