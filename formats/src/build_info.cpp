#include "pmp/formats/build_info.hpp"

#include <lz4.h>
#include <zstd.h>

#include <nlohmann/json.hpp>
#include <opencv2/core/utility.hpp>

namespace pmp::formats {

DependencyVersions dependency_versions() {
  return {
      {"zstd", ZSTD_versionString()},
      {"lz4", LZ4_versionString()},
      {"opencv", cv::getVersionString()},
      {"nlohmann-json", std::to_string(NLOHMANN_JSON_VERSION_MAJOR) + "." +
                            std::to_string(NLOHMANN_JSON_VERSION_MINOR) + "." +
                            std::to_string(NLOHMANN_JSON_VERSION_PATCH)},
  };
}

}  // namespace pmp::formats
