pmp_add_test(train_policy_test diffusion_test.cpp policy_test.cpp LIBS pmp::train)
target_precompile_headers(train_policy_test PRIVATE <torch/torch.h>)
target_compile_definitions(train_policy_test PRIVATE PMP_GOLDEN_DIR="${CMAKE_CURRENT_SOURCE_DIR}/golden")
