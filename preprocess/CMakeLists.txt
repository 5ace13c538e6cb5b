# Point maps, depth repair, FPS/KNN, statistics — issue 4.
pmp_add_library(preprocess
  SOURCES src/build_info.cpp
  PUBLIC_DEPS pmp::formats
  PRIVATE_DEPS Eigen3::Eigen ${OpenCV_LIBS} ${PCL_LIBRARIES} CHOLMOD::CHOLMOD)
target_include_directories(pmp_preprocess SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS} ${PCL_INCLUDE_DIRS})
target_compile_definitions(pmp_preprocess PRIVATE ${PCL_DEFINITIONS})
