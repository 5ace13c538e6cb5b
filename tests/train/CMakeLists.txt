pmp_add_test(train_policy_test diffusion_test.cpp policy_test.cpp explain_test.cpp LIBS pmp::train OWN_PCH)
# The LibTorch tests' one precompiled header (LibTorch's ABI define rules out the shared
# GoogleTest one): train_trainer_test and evaluate_serve_test reuse it.
target_precompile_headers(train_policy_test PRIVATE <torch/torch.h> <gtest/gtest.h>
                          <gmock/gmock.h> <nlohmann/json.hpp> <filesystem> <map> <string> <vector>)
target_compile_definitions(train_policy_test PRIVATE PMP_GOLDEN_DIR="${CMAKE_CURRENT_SOURCE_DIR}/golden"
  PMP_POLICY_REFERENCE_SCRIPT="${PROJECT_SOURCE_DIR}/benchmarks/train/policy_reference.py")
pmp_add_test(train_trainer_test trainer_test.cpp LIBS pmp::train OWN_PCH)
target_precompile_headers(train_trainer_test REUSE_FROM train_policy_test)
add_dependencies(train_trainer_test pmp)
