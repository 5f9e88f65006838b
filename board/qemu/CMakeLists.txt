# hullcap-board: the `hullcap` program cut down to the commands the emulated
# board runs inside its VM (vivid-feed, and v4l2-check when it needs no
# OpenCV). The full `hullcap` links OpenCV, whose libraries (~290 MB with
# their dependencies) would not fit a small initramfs; this one links only
# core, hal and the studio. Same sources as tools/, same command registry.
set(board_tool_srcs
  ${PROJECT_SOURCE_DIR}/tools/src/main.cpp
  ${PROJECT_SOURCE_DIR}/tools/src/cli.cpp
  ${PROJECT_SOURCE_DIR}/tools/src/cmd_vivid_feed.cpp)
set(v4l2_check ${PROJECT_SOURCE_DIR}/tools/src/cmd_v4l2_check.cpp)
if(EXISTS ${v4l2_check})
  file(READ ${v4l2_check} v4l2_check_text)
  if(NOT v4l2_check_text MATCHES "opencv|hullcap/tools/|firmware/")
    list(APPEND board_tool_srcs ${v4l2_check})
  endif()
endif()
add_executable(hullcap-board ${board_tool_srcs})
target_include_directories(hullcap-board PRIVATE ${PROJECT_SOURCE_DIR}/tools/src)
target_link_libraries(hullcap-board PRIVATE hullcap_sim hullcap_hal hullcap_core)
target_compile_definitions(hullcap-board PRIVATE HULLCAP_SOURCE_DIR_DEFAULT="${PROJECT_SOURCE_DIR}")
hullcap_warnings(hullcap-board)
