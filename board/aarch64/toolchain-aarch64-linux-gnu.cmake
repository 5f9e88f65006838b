# CMake toolchain file: cross-build for a generic 64-bit ARM Linux board
# (aarch64, e.g. a Raspberry Pi 5 class board) with Debian's cross compiler
# (package g++-aarch64-linux-gnu).
#
#   cmake -S . -B build-aarch64 -G Ninja \
#     -DCMAKE_TOOLCHAIN_FILE=board/aarch64/toolchain-aarch64-linux-gnu.cmake \
#     -DHULLCAP_CORE_ONLY=ON
#
# Header-only dependencies (Eigen, Catch2 v2) are architecture independent:
# the host's /usr/include copies are used as they are. Libraries (OpenCV,
# libcamera, libsystemd) must come from Debian's arm64 packages through
# multiarch (dpkg --add-architecture arm64); see board/aarch64/README.md.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)

set(HULLCAP_CROSS_TRIPLE aarch64-linux-gnu)
set(CMAKE_C_COMPILER   ${HULLCAP_CROSS_TRIPLE}-gcc)
set(CMAKE_CXX_COMPILER ${HULLCAP_CROSS_TRIPLE}-g++)

# Libraries and programs: the cross sysroot (/usr/aarch64-linux-gnu) and the
# arm64 multiarch folders; headers may also come from the host's /usr (for
# the header-only packages) — CMake's find_* search these roots.
set(CMAKE_FIND_ROOT_PATH /usr/${HULLCAP_CROSS_TRIPLE} /usr/lib/${HULLCAP_CROSS_TRIPLE} /)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE BOTH)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE BOTH)
set(CMAKE_LIBRARY_ARCHITECTURE ${HULLCAP_CROSS_TRIPLE})

# pkg-config: the arm64 .pc files, never the host's amd64 ones.
set(ENV{PKG_CONFIG_LIBDIR} /usr/lib/${HULLCAP_CROSS_TRIPLE}/pkgconfig:/usr/share/pkgconfig)

# Tests built here run under user-mode qemu; CTest and catch_discover_tests
# use this to start them (qemu-user-static; -L: the cross runtime libraries).
find_program(HULLCAP_QEMU_AARCH64 NAMES qemu-aarch64-static qemu-aarch64)
if(HULLCAP_QEMU_AARCH64)
  set(CMAKE_CROSSCOMPILING_EMULATOR ${HULLCAP_QEMU_AARCH64} -L /usr/${HULLCAP_CROSS_TRIPLE})
endif()

# Cortex-A76 class (Pi 5) is ARMv8.2-A; armv8-a keeps older boards working.
# -ffp-contract=off: GCC fuses a*b+c into one FMA on aarch64 by default (not
# on x86-64 without -mfma); the fused results differ in the last bit, and a
# formatted rig then differed from the host build (seen in core/test_rig).
# Off, the board computes what the host computes.
set(CMAKE_CXX_FLAGS_INIT "-march=armv8-a -ffp-contract=off")
set(CMAKE_C_FLAGS_INIT "-march=armv8-a -ffp-contract=off")
