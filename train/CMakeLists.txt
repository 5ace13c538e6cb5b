# Policies and trainer (LibTorch) — issues 6 and 7.
pmp_add_library(train
  SOURCES src/build_info.cpp
  PUBLIC_DEPS pmp::datasets
  PRIVATE_DEPS ${TORCH_LIBRARIES} PkgConfig::OPENBLAS)
target_include_directories(pmp_train SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
