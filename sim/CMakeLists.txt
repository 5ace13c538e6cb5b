# The built-in MuJoCo task suite: scenes, experts, rendering and demo dumps. Each task is one
# file under src/tasks/ behind the table in src/tasks/registry.cpp.
pmp_add_library(sim
  SOURCES src/build_info.cpp src/render.cpp src/mesh.cpp src/env.cpp src/expert.cpp src/dump.cpp
          src/tasks/registry.cpp src/tasks/common.cpp
          src/tasks/pick_color.cpp src/tasks/pick_shape.cpp src/tasks/stack_blocks.cpp
          src/tasks/place_on_pad.cpp src/tasks/open_drawer.cpp src/tasks/close_drawer.cpp
          src/tasks/press_button.cpp
  PUBLIC_DEPS pmp::core mujoco::mujoco
  PRIVATE_DEPS pmp::plot assimp::assimp Eigen3::Eigen HDF5::HDF5 ZLIB::ZLIB ${OpenCV_LIBS} Threads::Threads)
target_include_directories(pmp_sim SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
# Internal headers (env_impl.hpp, scene_constants.hpp, tasks/task.hpp) for src/ and src/tasks/.
target_include_directories(pmp_sim PRIVATE $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/src>)
