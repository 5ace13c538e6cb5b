#include "pmp/preprocess/build_info.hpp"

#include <cholmod.h>
#include <pcl/pcl_config.h>

namespace pmp::preprocess {

DependencyVersions dependency_versions() {
  int cholmod[3] = {0, 0, 0};
  cholmod_version(cholmod);  // run-time version of the linked library
  return {
      {"pcl", PCL_VERSION_PRETTY},
      {"cholmod", std::to_string(cholmod[0]) + "." + std::to_string(cholmod[1]) + "." +
                      std::to_string(cholmod[2])},
  };
}

}  // namespace pmp::preprocess
