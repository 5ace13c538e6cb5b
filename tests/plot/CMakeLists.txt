pmp_add_test(plot_test plot_test.cpp LIBS pmp::plot ${OpenCV_LIBS})
target_include_directories(plot_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
