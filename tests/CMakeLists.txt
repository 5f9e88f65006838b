# Every test is registered with CTest.
#  - tests/<area>/test_*.cpp: one Catch2 executable per file (so a test file
#    builds and fails on its own), each TEST_CASE discovered as a CTest test.
#  - tests/<area>/test_*.py: run with Debian's /usr/bin/python3 (it sees
#    python3-can, python3-canmatrix, python3-pexpect); exit 77 means skipped.
#  - tests/<area>/test_*.sh: run with bash; exit 77 means skipped.
# Test programs find things through these environment variables:
#   HULLCAP_SOURCE_DIR, HULLCAP_SHARED_DIR (../shared), HULLCAP_BIN_DIR,
#   HULLCAP_TEST_TMP (a scratch folder in the build tree).
find_package(Catch2 2 REQUIRED)
list(APPEND CMAKE_MODULE_PATH ${Catch2_DIR})
include(Catch)

set(HULLCAP_SHARED_DIR "${PROJECT_SOURCE_DIR}/../shared" CACHE PATH "The shared/ folder beside the project")
set(test_tmp ${CMAKE_BINARY_DIR}/test-tmp)
file(MAKE_DIRECTORY ${test_tmp})
set(test_env
  HULLCAP_SOURCE_DIR=${PROJECT_SOURCE_DIR}
  HULLCAP_SHARED_DIR=${HULLCAP_SHARED_DIR}
  HULLCAP_BIN_DIR=${CMAKE_BINARY_DIR}/bin
  HULLCAP_TEST_TMP=${test_tmp})

add_library(hullcap_catch_main OBJECT catch_main.cpp)
target_link_libraries(hullcap_catch_main PUBLIC Catch2::Catch2)

if(HULLCAP_CORE_ONLY)
  set(areas core)
else()
  set(areas core hal sim firmware tools system)
endif()

foreach(area ${areas})
  file(GLOB cpp_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${area}/test_*.cpp)
  foreach(src ${cpp_tests})
    get_filename_component(name ${src} NAME_WE)
    if(HULLCAP_CORE_ONLY)
      # The core-only (ARM cross) build has no OpenCV: tests that compare
      # against OpenCV are left out there (and listed).
      file(READ ${src} test_text)
      if(test_text MATCHES "#include <opencv2/")
        message(STATUS "core-only build: ${name} needs OpenCV, left out")
        continue()
      endif()
    endif()
    add_executable(${name} ${src} $<TARGET_OBJECTS:hullcap_catch_main>)
    target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
    target_compile_definitions(${name} PRIVATE
      HULLCAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
      HULLCAP_SHARED_DIR="${HULLCAP_SHARED_DIR}"
      HULLCAP_BIN_DIR="${CMAKE_BINARY_DIR}/bin"
      HULLCAP_TEST_TMP="${test_tmp}")
    if(HULLCAP_CORE_ONLY)
      target_link_libraries(${name} PRIVATE hullcap_core Catch2::Catch2)
    else()
      target_link_libraries(${name} PRIVATE hullcap_tools hullcap_firmware hullcap_sim hullcap_hal hullcap_core ${OpenCV_LIBS} Catch2::Catch2)
      target_include_directories(${name} SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
    endif()
    set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
    hullcap_warnings(${name})
    catch_discover_tests(${name} TEST_PREFIX "${area}/${name}: " PROPERTIES ENVIRONMENT "${test_env}")
  endforeach()
  file(GLOB script_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${area}/test_*.py ${CMAKE_CURRENT_SOURCE_DIR}/${area}/test_*.sh)
  foreach(src ${script_tests})
    get_filename_component(name ${src} NAME)
    if(src MATCHES "\\.py$")
      add_test(NAME "${area}/${name}" COMMAND /usr/bin/python3 ${src})
    else()
      add_test(NAME "${area}/${name}" COMMAND bash ${src})
    endif()
    set_tests_properties("${area}/${name}" PROPERTIES ENVIRONMENT "${test_env}" SKIP_RETURN_CODE 77 TIMEOUT 900)
  endforeach()
endforeach()

# core/ stays free of OpenCV and OS headers (architecture rule).
add_test(NAME core/purity COMMAND ${CMAKE_COMMAND} -DCORE_DIR=${PROJECT_SOURCE_DIR}/core -P ${CMAKE_CURRENT_SOURCE_DIR}/core/core_purity.cmake)
add_test(NAME core/purity-detects-violation COMMAND ${CMAKE_COMMAND} -DCORE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/core/purity_fixture -P ${CMAKE_CURRENT_SOURCE_DIR}/core/core_purity.cmake)
set_tests_properties(core/purity-detects-violation PROPERTIES WILL_FAIL TRUE)

# libFuzzer fuzzers (clang-14, a project of their own): short run as a test.
add_subdirectory(fuzz)
