# core: the algorithms. Standard library and Eigen only (no OpenCV, no OS
# headers, no threads, files or logging); tests/core/core_purity.cmake checks.
hullcap_library(hullcap_core ${CMAKE_CURRENT_SOURCE_DIR} PUBLIC_DEPS Eigen3::Eigen)
