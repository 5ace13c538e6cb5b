# Policies and trainer (LibTorch) — issues 6 and 7.
pmp_add_library(train
  SOURCES src/build_info.cpp src/policy_config.cpp src/diffusion.cpp src/encoders.cpp
          src/policy.cpp
  PUBLIC_DEPS pmp::datasets ${TORCH_LIBRARIES} nlohmann_json::nlohmann_json
  PRIVATE_DEPS PkgConfig::OPENBLAS)
target_include_directories(pmp_train SYSTEM PUBLIC ${TORCH_INCLUDE_DIRS})
# LibTorch headers cost ~20 s per translation unit; the library keeps few, large ones.
target_precompile_headers(pmp_train PRIVATE <torch/torch.h>)
