# Charts and picture grids drawn by pmp (loss curves, success rates, rollout frames): OpenCV
# raster + PNG/GIF output. No LibTorch, so reports and their tests also build without it.
pmp_add_library(plot
  SOURCES src/canvas.cpp src/charts.cpp src/images.cpp
  PRIVATE_DEPS pmp::core ${OpenCV_LIBS})
target_include_directories(pmp_plot SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
