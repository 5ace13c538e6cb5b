pmp_add_test(formats_codec_test codec_test.cpp LIBS pmp::formats)
pmp_add_test(formats_stats_test stats_test.cpp LIBS pmp::formats)
pmp_add_test(formats_dataset_test dataset_test.cpp LIBS pmp::formats)
