#!/usr/bin/env bash
# The emulated board (issue 7): Debian's kernel with the vcan and vivid
# drivers booted under qemu (board/qemu/), running the project's real V4L2
# and SocketCAN code. Guest tests print HULLCAP-TEST markers; the CAN
# recording made by can-utils' candump inside the VM is decoded here on the
# host with the project's DBC by python3-can + python3-canmatrix.
# Exit 77 (skipped, "SKIPPED: reason") where qemu or the kernel package is
# not available; never a silent pass.
set -uo pipefail
src=${HULLCAP_SOURCE_DIR:?}
bin=${HULLCAP_BIN_DIR:?}
tmp=${HULLCAP_TEST_TMP:?}
work="$tmp/emulated-board"
seconds=${HULLCAP_BOARD_SECONDS:-4}

bash "$src/board/qemu/run-emulated-board.sh" --work "$work" --bin-dir "$bin" \
  --tests "${HULLCAP_BOARD_TESTS:-v4l2 can loop faults}" --seconds "$seconds" \
  --timeout "${HULLCAP_BOARD_TIMEOUT:-270}"
status=$?
[[ $status -eq 77 ]] && exit 77
if [[ -f "$work/share/out/candump.log" ]]; then
  # Host side of test 2: decode can-utils' recording with the project's DBC.
  /usr/bin/python3 "$src/board/qemu/check_can_log.py" --work "$work" --source "$src" || status=1
fi
exit $status
