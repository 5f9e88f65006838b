# hal: thin interfaces to the outside world and their Linux backends.
hullcap_library(hullcap_hal ${CMAKE_CURRENT_SOURCE_DIR} PUBLIC_DEPS hullcap_core Threads::Threads)
