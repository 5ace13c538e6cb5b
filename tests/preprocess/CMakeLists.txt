pmp_add_test(preprocess_pipeline_test pipeline_test.cpp LIBS pmp::preprocess)
pmp_add_test(preprocess_pointmap_test pointmap_test.cpp LIBS pmp::preprocess)
pmp_add_test(preprocess_fill_depth_test fill_depth_test.cpp LIBS pmp::preprocess)
pmp_add_test(preprocess_sampling_test sampling_test.cpp LIBS pmp::preprocess)
