# hullcap-board: the `hullcap` program cut down to the commands the emulated
# board runs inside its VM (vivid-feed, can-demo, v4l2-check). The full
# `hullcap` links OpenCV, whose libraries (~290 MB with their dependencies)
# would not fit a small initramfs; this one links only core, hal and the
# studio, plus the firmware library (v4l2-check groups frames with the
# box's own frame-set code). Same sources as tools/, same command registry.
# A command is taken only while every header it includes is one of
# cli.hpp, command.hpp, the firmware's frame_set.hpp or a core/hal/sim public
# header (so a later OpenCV dependency drops it from this tool instead of
# breaking the build).
set(board_tool_srcs
  ${PROJECT_SOURCE_DIR}/tools/src/main.cpp
  ${PROJECT_SOURCE_DIR}/tools/src/cli.cpp
  ${PROJECT_SOURCE_DIR}/tools/src/cmd_vivid_feed.cpp)
foreach(cmd cmd_can_demo cmd_v4l2_check)
  set(cmd_src ${PROJECT_SOURCE_DIR}/tools/src/${cmd}.cpp)
  if(NOT EXISTS ${cmd_src})
    continue()
  endif()
  file(STRINGS ${cmd_src} quoted_includes REGEX "^[ \t]*#[ \t]*include[ \t]*\"")
  file(STRINGS ${cmd_src} system_includes REGEX "^[ \t]*#[ \t]*include[ \t]*<(opencv|libcamera)")
  set(cmd_ok TRUE)
  if(system_includes)
    set(cmd_ok FALSE)
  endif()
  foreach(line ${quoted_includes})
    if(NOT line MATCHES "\"(cli\\.hpp|command\\.hpp|frame_set\\.hpp|hullcap/(core|hal|sim)/[a-z_0-9]+\\.hpp)\"")
      set(cmd_ok FALSE)
    endif()
  endforeach()
  if(cmd_ok)
    list(APPEND board_tool_srcs ${cmd_src})
  else()
    message(STATUS "hullcap-board: ${cmd} needs more than core/hal/sim, left out")
  endif()
endforeach()
add_executable(hullcap-board ${board_tool_srcs})
target_include_directories(hullcap-board PRIVATE ${PROJECT_SOURCE_DIR}/tools/src)
target_link_libraries(hullcap-board PRIVATE hullcap_firmware hullcap_sim hullcap_hal hullcap_core)
target_compile_definitions(hullcap-board PRIVATE HULLCAP_SOURCE_DIR_DEFAULT="${PROJECT_SOURCE_DIR}")
hullcap_warnings(hullcap-board)
