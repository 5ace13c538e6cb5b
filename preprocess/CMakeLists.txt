# Point maps, depth repair, FPS/KNN, statistics.
pmp_add_library(preprocess
  SOURCES
    src/build_info.cpp
    src/pipeline.cpp
    src/pointmap.cpp
    src/fill_depth.cpp
    src/sampling.cpp
    src/sampling_pcl.cpp
    src/normalizers.cpp
    src/ply.cpp
  PUBLIC_DEPS pmp::formats
  PRIVATE_DEPS Eigen3::Eigen ${OpenCV_LIBS} ${PCL_LIBRARIES} CHOLMOD::CHOLMOD)
target_include_directories(pmp_preprocess SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS} ${PCL_INCLUDE_DIRS})
target_compile_definitions(pmp_preprocess PRIVATE ${PCL_DEFINITIONS})
