#include "pmp/sim/build_info.hpp"

#include <assimp/version.h>
#include <mujoco/mujoco.h>

namespace pmp::sim {

DependencyVersions dependency_versions() {
  const int mj = mj_version();  // e.g. 222 for 2.2.2
  return {
      {"mujoco", std::to_string(mj / 100) + "." + std::to_string(mj / 10 % 10) + "." +
                     std::to_string(mj % 10)},
      {"assimp", std::to_string(aiGetVersionMajor()) + "." + std::to_string(aiGetVersionMinor()) +
                     "." + std::to_string(aiGetVersionPatch())},
  };
}

}  // namespace pmp::sim
