#include "pmp/train/build_info.hpp"

#include <ATen/Parallel.h>
#include <dlfcn.h>
#include <torch/version.h>

namespace pmp::train {

namespace {

// The configuration string of the OpenBLAS LibTorch loaded (see policy.cpp: pmp does not link
// OpenBLAS itself), or a note when the BLAS in use is another library.
std::string blas_config() {
  using GetConfig = char* (*)();
  auto fn = reinterpret_cast<GetConfig>(dlsym(RTLD_DEFAULT, "openblas_get_config"));
  return fn != nullptr ? std::string(fn()) : std::string("not OpenBLAS");
}

}  // namespace

DependencyVersions dependency_versions() {
  return {
      {"libtorch", TORCH_VERSION},
      {"openblas", blas_config()},
      {"torch-intra-op-threads", std::to_string(at::get_num_threads())},
  };
}

}  // namespace pmp::train
