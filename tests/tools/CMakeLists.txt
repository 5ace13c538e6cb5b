# Tests that run the pmp command itself (PMP_BINARY is set by pmp_add_test).
pmp_add_test(tools_cli_test cli_test.cpp LIBS pmp::formats)
add_dependencies(tools_cli_test pmp)
pmp_add_test(tools_preprocess_cli_test preprocess_cli_test.cpp LIBS pmp::formats)
add_dependencies(tools_preprocess_cli_test pmp)
pmp_add_test(tools_bench_loader_cli_test bench_loader_cli_test.cpp LIBS pmp::formats)
add_dependencies(tools_bench_loader_cli_test pmp)
pmp_add_test(tools_bench_sim_test bench_sim_test.cpp LIBS pmp_bench_lib)
add_dependencies(tools_bench_sim_test pmp)
# `pmp bench train`'s measurement against a stand-in pmp script (torch-free).
pmp_add_test(tools_bench_train_test bench_train_test.cpp LIBS pmp_bench_lib)
