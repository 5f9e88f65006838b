# The simulated board: the virtual studio that renders what real cameras would
# deliver, with exact ground truth. Not part of core.
hullcap_library(hullcap_sim ${CMAKE_CURRENT_SOURCE_DIR} PUBLIC_DEPS hullcap_hal hullcap_core)
