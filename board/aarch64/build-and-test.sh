#!/usr/bin/env bash
# build-and-test.sh: cross-build core/ and its unit tests for aarch64 with
# Debian's g++-aarch64-linux-gnu and run them under qemu-aarch64-static.
#
#   bash board/aarch64/build-and-test.sh [BUILD_DIR] [--firmware]   (make test-arm)
#
# --firmware: also cross-build hullcapd (HULLCAP_FIRMWARE_ONLY=ON: core, hal,
# board/sim, firmware; no OpenCV; libsystemd/libcamera/libturbojpeg are
# optional in hal and absent without their arm64 packages) into
# BUILD_DIR-firmware and run `hullcapd --help` under qemu-aarch64.
# Exit 0 when every cross-built core test passed under qemu, 77 (with a
# "SKIPPED:" reason) when the cross compiler or qemu-user is missing.
set -uo pipefail
src=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$src/build-aarch64}
firmware=0
[[ "${2:-}" == "--firmware" ]] && firmware=1
jobs=${JOBS:-$(nproc)}
skip() { echo "SKIPPED: $*"; exit 77; }
command -v aarch64-linux-gnu-g++ >/dev/null || skip "aarch64-linux-gnu-g++ not installed (Debian package g++-aarch64-linux-gnu)"
command -v qemu-aarch64-static >/dev/null || skip "qemu-aarch64-static not installed (Debian package qemu-user-static)"

t0=$(date +%s)
cmake -S "$src" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_TOOLCHAIN_FILE="$src/board/aarch64/toolchain-aarch64-linux-gnu.cmake" \
  -DHULLCAP_CORE_ONLY=ON >"$build.configure.log" 2>&1 || { cat "$build.configure.log"; echo "test-arm: FAIL: configure"; exit 1; }
nice cmake --build "$build" -j "$jobs" || { echo "test-arm: FAIL: cross-build"; exit 1; }
t1=$(date +%s)

# Show that what was built is ARM code, then run the tests under qemu-user.
first=$(find "$build/tests" -maxdepth 1 -type f -name 'test_*' -perm -u+x | head -1)
[[ -n "$first" ]] || { echo "test-arm: FAIL: no test program was built"; exit 1; }
file "$first" | sed "s|$build/||"
(cd "$build" && ctest --output-on-failure -j "$jobs" --timeout 600)
status=$?
t2=$(date +%s)
echo "test-arm: cross-build $((t1 - t0)) s, tests under qemu-aarch64 $((t2 - t1)) s"
if [[ $firmware == 1 ]]; then
  fw="$build-firmware"
  cmake -S "$src" -B "$fw" -G Ninja -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_TOOLCHAIN_FILE="$src/board/aarch64/toolchain-aarch64-linux-gnu.cmake" \
    -DHULLCAP_FIRMWARE_ONLY=ON >"$fw.configure.log" 2>&1 || { cat "$fw.configure.log"; echo "test-arm: FAIL: firmware configure"; exit 1; }
  nice cmake --build "$fw" --target hullcapd -j "$jobs" || { echo "test-arm: FAIL: firmware cross-build"; exit 1; }
  file "$fw/bin/hullcapd" | sed "s|$fw/||"
  if qemu-aarch64-static -L /usr/aarch64-linux-gnu "$fw/bin/hullcapd" --help | head -1 | grep -q '^usage: hullcapd'; then
    echo "test-arm: hullcapd (aarch64) runs under qemu-aarch64: --help OK"
  else
    echo "test-arm: FAIL: the aarch64 hullcapd did not run under qemu-aarch64"; status=1
  fi
  echo "test-arm: firmware cross-build $(( $(date +%s) - t2 )) s"
fi
exit $status
