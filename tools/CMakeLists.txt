# tools: the host program `hullcap` with subcommands. Each subcommand lives in
# its own tools/src/cmd_*.cpp and registers itself (tools/src/command.hpp).
file(GLOB_RECURSE tool_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
list(FILTER tool_srcs EXCLUDE REGEX ".*/main\\.cpp$")
add_library(hullcap_tools STATIC ${tool_srcs})
target_include_directories(hullcap_tools PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(hullcap_tools PUBLIC hullcap_firmware hullcap_sim hullcap_hal hullcap_core ${OpenCV_LIBS})
target_include_directories(hullcap_tools SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(hullcap_tools PRIVATE HULLCAP_SOURCE_DIR_DEFAULT="${PROJECT_SOURCE_DIR}")
hullcap_warnings(hullcap_tools)
add_executable(hullcap ${CMAKE_CURRENT_SOURCE_DIR}/src/main.cpp)
# Subcommands register through static objects: keep every object file.
target_link_libraries(hullcap PRIVATE "$<LINK_LIBRARY:WHOLE_ARCHIVE,hullcap_tools>")
hullcap_warnings(hullcap)
