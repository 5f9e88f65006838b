#!/usr/bin/env bash
# The ARM cross-build (issue 7): core/ and its unit tests built with Debian's
# g++-aarch64-linux-gnu (board/aarch64/toolchain-aarch64-linux-gnu.cmake,
# HULLCAP_CORE_ONLY=ON) and run under qemu-aarch64-static. Same as
# `make test-arm`; the build folder stays in the test scratch area so a
# repeated run only rebuilds what changed.
# Exit 77 (skipped, with the reason) without the cross compiler or qemu-user.
set -uo pipefail
src=${HULLCAP_SOURCE_DIR:?}
tmp=${HULLCAP_TEST_TMP:?}
JOBS=${JOBS:-2} exec bash "$src/board/aarch64/build-and-test.sh" "$tmp/aarch64-core"
