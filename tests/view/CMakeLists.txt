# The viewer: its HTTP API through a real client, and the page in headless Chromium.
pmp_add_test(view_server_test server_test.cpp
             LIBS pmp::view pmp::formats pmp::preprocess pmp::evaluate PkgConfig::HTTPLIB
                  ${OpenCV_LIBS})
target_include_directories(view_server_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
# Chromium is a Debian package the setup script installs; the test fails (not skips) without it.
find_program(PMP_CHROMIUM NAMES chromium chromium-browser)
pmp_add_test(view_browser_test browser_test.cpp LIBS pmp::formats pmp::evaluate ${OpenCV_LIBS}
             COST 30)
target_include_directories(view_browser_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(view_browser_test PRIVATE
                           PMP_CHROMIUM="$<IF:$<BOOL:${PMP_CHROMIUM}>,${PMP_CHROMIUM},>")
pmp_add_test(view_bench_test bench_view_test.cpp LIBS nlohmann_json::nlohmann_json)
add_dependencies(view_bench_test pmp)
add_dependencies(view_browser_test pmp)
