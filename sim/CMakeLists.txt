# Built-in MuJoCo task suite — issue 8.
pmp_add_library(sim
  SOURCES src/build_info.cpp src/render.cpp src/mesh.cpp src/env.cpp src/expert.cpp src/dump.cpp
  PUBLIC_DEPS pmp::core mujoco::mujoco
  PRIVATE_DEPS assimp::assimp Eigen3::Eigen HDF5::HDF5 ZLIB::ZLIB ${OpenCV_LIBS} Threads::Threads)
target_include_directories(pmp_sim SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
