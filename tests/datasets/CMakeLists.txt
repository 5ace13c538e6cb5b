# Streaming reader tests (datasets/).
pmp_add_test(datasets_config_test config_test.cpp LIBS pmp::datasets)
pmp_add_test(datasets_sampler_test sampler_test.cpp LIBS pmp::datasets)
pmp_add_test(datasets_augment_test augment_test.cpp LIBS pmp::datasets)
pmp_add_test(datasets_loader_test loader_test.cpp LIBS pmp::datasets)
