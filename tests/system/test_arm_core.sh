#!/usr/bin/env bash
# The ARM cross-build (issue 7): core/ and its unit tests built with Debian's
# g++-aarch64-linux-gnu (board/aarch64/toolchain-aarch64-linux-gnu.cmake,
# HULLCAP_CORE_ONLY=ON) and run under qemu-aarch64-static. Same as
# `make test-arm`; the build folder stays in the test scratch area so a
# repeated run only rebuilds what changed.
# Exit 77 (skipped, with the reason) without the cross compiler or qemu-user,
# and by default: a fresh cross-build of core and its tests took 3.5 min of
# CPU (870 s wall on the shared 2-core machine, 2026-12-12), over the ~3 min
# a test in `make test` may cost. HULLCAP_TEST_ARM=1 runs it here.
set -uo pipefail
if [[ "${HULLCAP_TEST_ARM:-0}" != 1 ]]; then
  echo "SKIPPED: the ARM cross-build is not part of make test (3.5 min of CPU); run 'make test-arm' or set HULLCAP_TEST_ARM=1"
  exit 77
fi
src=${HULLCAP_SOURCE_DIR:?}
tmp=${HULLCAP_TEST_TMP:?}
JOBS=${JOBS:-2} exec bash "$src/board/aarch64/build-and-test.sh" "$tmp/aarch64-core"
