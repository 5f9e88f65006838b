# tests/fuzz: libFuzzer fuzzers for the readers that take outside input:
# the console line (editor + interpreter), the configuration file parser,
# the candump log reader, the BVH reader, the YUV4MPEG2 (.y4m) parser and the MJPEG-AVI indexer. Built with Debian's clang-14
# (-fsanitize=fuzzer,address,undefined) as a small project of its own,
# because the main build uses g++.
#
# Two roles for this one file:
#  - included by the main build (tests/CMakeLists.txt: add_subdirectory(fuzz)):
#    registers the CTest test "fuzz/short-run", which configures and builds
#    this folder with clang++-14 into <build>/fuzz and runs each fuzzer for
#    a few seconds (run_fuzzers.sh). SKIPPED (77) without clang-14.
#  - on its own, for longer runs (docs/console.md, "Fuzzing"):
#      cmake -S tests/fuzz -B build/fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++-14
#      cmake --build build/fuzz && build/fuzz/fuzz_console_line -max_total_time=600 build/fuzz/corpus/console_line
cmake_minimum_required(VERSION 3.25)

if(CMAKE_PROJECT_NAME STREQUAL "hullcap")
  if(HULLCAP_CORE_ONLY)
    return()
  endif()
  add_test(NAME fuzz/short-run
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/run_fuzzers.sh ${CMAKE_BINARY_DIR}/fuzz 3)
  set_tests_properties(fuzz/short-run PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 900)
  return()
endif()

project(hullcap_fuzz LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
get_filename_component(root ${CMAKE_CURRENT_SOURCE_DIR}/../.. ABSOLUTE)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)

set(sanitize -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
# The project's sources under test, built once with the sanitizers (but
# without the fuzzer main).
add_library(fuzz_subject STATIC
  ${root}/core/src/can_protocol.cpp
  ${root}/core/src/config_format.cpp
  ${root}/core/src/bvh.cpp
  ${root}/hal/src/file_io.cpp
  ${root}/hal/src/y4m.cpp
  ${root}/hal/src/avi_mjpeg.cpp
  ${root}/hal/src/mjpeg.cpp
  ${root}/firmware/src/settings.cpp
  ${root}/firmware/src/config_store.cpp
  ${root}/firmware/src/console.cpp)
target_include_directories(fuzz_subject PUBLIC ${root}/core/include ${root}/hal/include ${root}/firmware/src)
target_link_libraries(fuzz_subject PUBLIC Eigen3::Eigen)
target_compile_options(fuzz_subject PUBLIC -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined)
target_link_options(fuzz_subject PUBLIC -fsanitize=address,undefined)

foreach(name console_line config_parser candump_line bvh y4m avi_mjpeg)
  add_executable(fuzz_${name} fuzz_${name}.cpp)
  target_link_libraries(fuzz_${name} PRIVATE fuzz_subject)
  target_compile_options(fuzz_${name} PRIVATE ${sanitize})
  target_link_options(fuzz_${name} PRIVATE ${sanitize})
endforeach()
