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
out="$work/share/out"
dbc="$src/data/can/hullcap.dbc"
# Host side of test 2: can-utils' recording decoded with the project's DBC
# by python3-can + python3-canmatrix, compared with what the sender encoded.
if [[ -f "$out/can-demo.truth.csv" ]]; then
  /usr/bin/python3 "$src/board/qemu/check_can_log.py" --name can-demo --log "$out/can-demo.candump.log" \
    --dbc "$dbc" --truth "$out/can-demo.truth.csv" --csv "$out/can-demo.decoded.csv" 2>&1 || status=1
fi
exit $status
