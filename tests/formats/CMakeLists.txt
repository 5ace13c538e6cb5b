pmp_add_test(formats_codec_test codec_test.cpp LIBS pmp::formats)
pmp_add_test(formats_stats_test stats_test.cpp LIBS pmp::formats)
pmp_add_test(formats_dataset_test dataset_test.cpp LIBS pmp::formats)
pmp_add_test(formats_synthetic_test synthetic_test.cpp LIBS pmp::formats)
pmp_add_test(formats_npy_test npy_test.cpp LIBS pmp::formats)
pmp_add_test(formats_summary_test summary_test.cpp LIBS pmp::formats)
pmp_add_test(formats_log_test log_test.cpp LIBS pmp::formats)
# The checked-in format-1 dataset (tests/formats/data/format1) is read in place.
target_compile_definitions(formats_log_test PRIVATE PMP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
pmp_add_test(formats_conformance_test conformance_test.cpp LIBS pmp::formats)
# The conformance corpus (tests/data/conformance) is copied from the source tree and read.
target_compile_definitions(formats_conformance_test PRIVATE PMP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
