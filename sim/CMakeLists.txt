# Built-in MuJoCo task suite — issue 8.
pmp_add_library(sim
  SOURCES src/build_info.cpp
  PUBLIC_DEPS pmp::formats
  PRIVATE_DEPS mujoco::mujoco assimp::assimp Eigen3::Eigen)
