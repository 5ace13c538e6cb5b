#include "pmp/ingest/build_info.hpp"

#include <hdf5.h>
#include <zlib.h>

#include <Eigen/Core>

namespace pmp::ingest {

DependencyVersions dependency_versions() {
  unsigned major = 0, minor = 0, release = 0;
  H5get_libversion(&major, &minor, &release);
  return {
      {"hdf5", std::to_string(major) + "." + std::to_string(minor) + "." + std::to_string(release)},
      {"zlib", zlibVersion()},
      {"eigen", std::to_string(EIGEN_WORLD_VERSION) + "." + std::to_string(EIGEN_MAJOR_VERSION) +
                    "." + std::to_string(EIGEN_MINOR_VERSION)},
  };
}

}  // namespace pmp::ingest
