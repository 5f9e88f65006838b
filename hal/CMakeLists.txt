# hal: thin interfaces to the outside world and their Linux backends.
hullcap_library(hullcap_hal ${CMAKE_CURRENT_SOURCE_DIR} PUBLIC_DEPS hullcap_core Threads::Threads)
# Optional system libraries of the hal backends (firmware helper): libsystemd
# (sd_notify watchdog), libcamera (camera backend), libturbojpeg (MJPEG).
find_package(PkgConfig QUIET)
if(PkgConfig_FOUND AND TARGET hullcap_hal)
  get_target_property(hullcap_hal_type hullcap_hal TYPE)
  if(NOT hullcap_hal_type STREQUAL "INTERFACE_LIBRARY")
    foreach(dep libsystemd libcamera libturbojpeg)
      string(TOUPPER ${dep} dep_upper)
      pkg_check_modules(HULLCAP_${dep_upper} IMPORTED_TARGET QUIET ${dep})
      if(HULLCAP_${dep_upper}_FOUND)
        target_link_libraries(hullcap_hal PRIVATE PkgConfig::HULLCAP_${dep_upper})
        target_compile_definitions(hullcap_hal PRIVATE HULLCAP_HAVE_${dep_upper}=1)
      endif()
    endforeach()
  endif()
endif()
