# Policies and trainer (LibTorch).
pmp_add_library(train
  SOURCES src/build_info.cpp src/policy_config.cpp src/diffusion.cpp src/encoders.cpp
          src/policy.cpp src/explain.cpp
          # trainer
          src/run_config.cpp src/checkpoint.cpp src/trainer.cpp src/distributed.cpp
  PUBLIC_DEPS pmp::datasets ${TORCH_LIBRARIES} nlohmann_json::nlohmann_json
  PRIVATE_DEPS ${CMAKE_DL_LIBS} yaml-cpp pmp::plot)
target_include_directories(pmp_train SYSTEM PUBLIC ${TORCH_INCLUDE_DIRS})
# LibTorch headers cost ~20 s per translation unit; the library keeps few, large ones.
target_precompile_headers(pmp_train PRIVATE <torch/torch.h>)
# c10d's Gloo process group (headers from libgloo-dev; symbols in libtorch_cpu), and NCCL when
# LibTorch was built with CUDA.
set_source_files_properties(src/distributed.cpp PROPERTIES COMPILE_DEFINITIONS USE_C10D_GLOO=1)
if(TORCH_CUDA_LIBRARIES OR TARGET torch_cuda)
  set_property(SOURCE src/distributed.cpp APPEND PROPERTY COMPILE_DEFINITIONS USE_C10D_NCCL=1
               PMP_WITH_NCCL=1)
endif()
