cmake_minimum_required(VERSION 3.25)
project(hullcap VERSION 0.1.0 LANGUAGES C CXX)

# hullcap: firmware of a markerless motion-capture box (see README.md).
# Folders and the one-way dependencies (docs/architecture in ../shared/docs):
#   core  <- hal <- firmware,   board -> hal/core,   tools -> core/board/hal
# Each folder is one library target with public headers under
# include/hullcap/<part>/ and private sources under src/.

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)

# HULLCAP_CORE_ONLY: build core/ and its unit tests alone (the ARM
# cross-build runs these under qemu-aarch64).
option(HULLCAP_CORE_ONLY "Build only core/ and its tests" OFF)
option(HULLCAP_BUILD_TESTS "Build the tests" ON)
# HULLCAP_FIRMWARE_ONLY: core, hal, board and hullcapd without OpenCV, tools
# or tests (the ARM cross-build of the box's program, board/aarch64/).
option(HULLCAP_FIRMWARE_ONLY "Build only what hullcapd needs (no OpenCV, tools, tests)" OFF)

include(cmake/Hullcap.cmake)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)

add_subdirectory(core)
if(NOT HULLCAP_CORE_ONLY)
  if(NOT HULLCAP_FIRMWARE_ONLY)
    find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d video videoio objdetect aruco)
  endif()
  find_package(Threads REQUIRED)
  add_subdirectory(hal)
  add_subdirectory(board)
  add_subdirectory(firmware)
  if(NOT HULLCAP_FIRMWARE_ONLY)
    add_subdirectory(tools)
  endif()
endif()

if(HULLCAP_BUILD_TESTS AND NOT HULLCAP_FIRMWARE_ONLY)
  enable_testing()
  add_subdirectory(tests)
endif()
