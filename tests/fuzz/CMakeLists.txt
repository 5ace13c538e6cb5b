# The reader fuzz target: a libFuzzer binary with PMP_FUZZ (clang), and a replay test always.
add_executable(format_reader_fuzz_replay format_reader_fuzz.cpp fuzz_replay_main.cpp)
target_link_libraries(format_reader_fuzz_replay PRIVATE pmp::formats pmp_warnings)
# Checkpoints and log records are parsed by private formats code (formats/src).
target_include_directories(format_reader_fuzz_replay PRIVATE ${PROJECT_SOURCE_DIR}/formats/src)
add_test(NAME FuzzReplay.FormatReaderSurvivesMutatedInputs
         COMMAND format_reader_fuzz_replay 20000)
set_tests_properties(FuzzReplay.FormatReaderSurvivesMutatedInputs PROPERTIES TIMEOUT 300)

if(PMP_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "PMP_FUZZ needs clang: CC=clang CXX=clang++")
  endif()
  add_executable(format_reader_fuzz format_reader_fuzz.cpp)
  target_compile_options(format_reader_fuzz PRIVATE -fsanitize=fuzzer)
  target_link_libraries(format_reader_fuzz PRIVATE pmp::formats -fsanitize=fuzzer)
  target_include_directories(format_reader_fuzz PRIVATE ${PROJECT_SOURCE_DIR}/formats/src)
endif()
