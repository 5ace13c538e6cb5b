# `pmp view`: a read-only local web server over a dataset, a training run or an evaluation
# output, with the page it serves (view/web/) and three.js embedded in the library, so that
# nothing is fetched at run time.
set(PMP_VIEW_ASSETS
  index.html=${CMAKE_CURRENT_SOURCE_DIR}/web/index.html
  app.js=${CMAKE_CURRENT_SOURCE_DIR}/web/app.js
  style.css=${CMAKE_CURRENT_SOURCE_DIR}/web/style.css
  three.min.js=${PMP_THREE_JS_DIR}/build/three.min.js
  OrbitControls.js=${PMP_THREE_JS_DIR}/examples/js/controls/OrbitControls.js)
# The assets go in with the assembler's .incbin (no hex dump to compile): assets.cpp is
# generated with one entry per file and recompiles when any of them changes.
set(PMP_VIEW_ASSET_FILES)
set(PMP_VIEW_ASSET_ENTRIES "")
set(PMP_VIEW_ASSET_INCBINS "")
set(index 0)
foreach(entry ${PMP_VIEW_ASSETS})
  string(REPLACE "=" ";" parts ${entry})
  list(GET parts 0 name)
  list(GET parts 1 file)
  list(APPEND PMP_VIEW_ASSET_FILES ${file})
  string(APPEND PMP_VIEW_ASSET_INCBINS
         "    \".global pmp_view_asset_${index}_begin\\n pmp_view_asset_${index}_begin:\\n\"\n"
         "    \".incbin \\\"${file}\\\"\\n\"\n"
         "    \".global pmp_view_asset_${index}_end\\n pmp_view_asset_${index}_end:\\n\"\n")
  string(APPEND PMP_VIEW_ASSET_ENTRIES
         "extern \"C\" const char pmp_view_asset_${index}_begin[], pmp_view_asset_${index}_end[];\n"
         "const Asset kAsset${index}{\"${name}\", {pmp_view_asset_${index}_begin, size_t(pmp_view_asset_${index}_end - pmp_view_asset_${index}_begin)}};\n")
  math(EXPR index "${index} + 1")
endforeach()
set(PMP_VIEW_ASSET_LIST "")
math(EXPR last "${index} - 1")
foreach(i RANGE ${last})
  string(APPEND PMP_VIEW_ASSET_LIST "&kAsset${i}, ")
endforeach()
configure_file(src/assets.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/assets.cpp @ONLY)
set_source_files_properties(${CMAKE_CURRENT_BINARY_DIR}/assets.cpp PROPERTIES
                            OBJECT_DEPENDS "${PMP_VIEW_ASSET_FILES}" SKIP_UNITY_BUILD_INCLUSION ON)

pmp_add_library(view
  SOURCES src/catalog.cpp src/dataset_pages.cpp src/frames.cpp src/results_pages.cpp
          src/server.cpp ${CMAKE_CURRENT_BINARY_DIR}/assets.cpp
  PUBLIC_DEPS pmp::core
  PRIVATE_DEPS pmp::formats pmp::preprocess pmp::plot pmp::evaluate PkgConfig::HTTPLIB
               ${OpenCV_LIBS} Threads::Threads)
target_include_directories(pmp_view PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_include_directories(pmp_view SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
