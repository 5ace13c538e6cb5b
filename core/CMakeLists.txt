# pmp's base library: status and errors, portable randomness, geometry records, JSON field
# reads, text, files and time. Depends on nothing of pmp's; everything else depends on it.
pmp_add_library(core
  SOURCES src/status.cpp src/file.cpp src/geometry.cpp src/json_reader.cpp src/text.cpp
          src/time.cpp
  PUBLIC_DEPS nlohmann_json::nlohmann_json)
