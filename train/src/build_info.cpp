#include "pmp/train/build_info.hpp"

#include <ATen/Parallel.h>
#include <torch/version.h>

extern "C" char* openblas_get_config();

namespace pmp::train {

DependencyVersions dependency_versions() {
  return {
      {"libtorch", TORCH_VERSION},
      {"openblas", openblas_get_config()},
      {"torch-intra-op-threads", std::to_string(at::get_num_threads())},
  };
}

}  // namespace pmp::train
