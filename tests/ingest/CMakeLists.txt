# Ingest tests. Fixtures are written by the real tools where one exists (NumPy for npz and the
# pickled CALVIN annotations, libhdf5/h5py for HDF5); see tests/ingest/fixtures/.
pmp_add_test(pmp_ingest_driver_test driver_test.cpp LIBS pmp::ingest)
pmp_add_test(pmp_ingest_teleop_test teleop_test.cpp LIBS pmp::ingest ${OpenCV_LIBS})
target_include_directories(pmp_ingest_teleop_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_include_directories(pmp_ingest_teleop_test PRIVATE ${PROJECT_SOURCE_DIR}/ingest/src)
target_compile_definitions(pmp_ingest_teleop_test PRIVATE PMP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
pmp_add_test(pmp_ingest_robomimic_test robomimic_test.cpp LIBS pmp::ingest)
target_compile_definitions(pmp_ingest_robomimic_test PRIVATE PMP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# Writes the JPEG-compressed ALOHA variant from a raw one (OpenCV imencode, libhdf5), as ALOHA's
# recorder does; used by the test and benchmarks/ingest/bench_aloha.sh.
add_executable(pmp_aloha_compress_fixture fixtures/aloha_compress.cpp)
target_link_libraries(pmp_aloha_compress_fixture PRIVATE HDF5::HDF5 ${OpenCV_LIBS})
target_include_directories(pmp_aloha_compress_fixture SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
pmp_add_test(pmp_ingest_aloha_test aloha_test.cpp LIBS pmp::ingest ${OpenCV_LIBS})
target_include_directories(pmp_ingest_aloha_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(pmp_ingest_aloha_test PRIVATE PMP_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  PMP_ALOHA_COMPRESS="$<TARGET_FILE:pmp_aloha_compress_fixture>")
add_dependencies(pmp_ingest_aloha_test pmp_aloha_compress_fixture)
pmp_add_test(pmp_ingest_calvin_test calvin_test.cpp LIBS pmp::ingest ZLIB::ZLIB)
target_include_directories(pmp_ingest_calvin_test PRIVATE ${PROJECT_SOURCE_DIR}/ingest/src)
target_compile_definitions(pmp_ingest_calvin_test PRIVATE
  PMP_CALVIN_FIXTURE="${PROJECT_SOURCE_DIR}/tests/ingest/fixtures/make_calvin.py")
# ROS 2 bags written by independent writers: @mcap/core + @foxglove/rosmsg2-serialization under
# Node (tests/fixtures/node, installed by scripts/setup.sh) and Python's sqlite3 with a
# hand-checked CDR encoder (tests/fixtures/ros2/write_sqlite_bag.py).
pmp_add_test(pmp_ingest_rosbag2_test rosbag2_test.cpp
  LIBS pmp::ingest ${OpenCV_LIBS} SQLite::SQLite3 zstd::libzstd_shared COST 20)
target_include_directories(pmp_ingest_rosbag2_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_include_directories(pmp_ingest_rosbag2_test PRIVATE ${PROJECT_SOURCE_DIR}/ingest/src)
target_compile_definitions(pmp_ingest_rosbag2_test PRIVATE PMP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(pmp_ingest_rosbag2_test pmp)
# GELLO recordings written by Python pickle + NumPy (tests/ingest/fixtures/make_gello.py).
pmp_add_test(pmp_ingest_gello_test gello_test.cpp LIBS pmp::ingest)
target_compile_definitions(pmp_ingest_gello_test PRIVATE PMP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(pmp_ingest_gello_test pmp)
