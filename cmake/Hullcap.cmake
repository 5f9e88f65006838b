# Helpers shared by every folder's CMakeLists.txt.

# Warnings on and fatal for the project's own code (not for third-party headers,
# which come in as SYSTEM includes).
function(hullcap_warnings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Werror)
endfunction()

# hullcap_library(NAME DIR [DEPS ...]): one library per folder; sources are
# every .cpp under DIR/src, public headers under DIR/include.
function(hullcap_library name dir)
  cmake_parse_arguments(ARG "" "" "PUBLIC_DEPS;PRIVATE_DEPS" ${ARGN})
  file(GLOB_RECURSE srcs CONFIGURE_DEPENDS ${dir}/src/*.cpp)
  if(NOT srcs)
    # A folder with headers only (so far): an interface target.
    add_library(${name} INTERFACE)
    target_include_directories(${name} INTERFACE ${dir}/include)
    target_link_libraries(${name} INTERFACE ${ARG_PUBLIC_DEPS})
    return()
  endif()
  add_library(${name} STATIC ${srcs})
  target_include_directories(${name} PUBLIC ${dir}/include PRIVATE ${dir}/src)
  target_link_libraries(${name} PUBLIC ${ARG_PUBLIC_DEPS} PRIVATE ${ARG_PRIVATE_DEPS})
  set_target_properties(${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
  hullcap_warnings(${name})
endfunction()
