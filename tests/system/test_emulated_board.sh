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
seconds=${HULLCAP_BOARD_SECONDS:-2}

# Test 3's input, made on the host (natively, ~4 s of CPU): the studio's
# frames of the paper's linear walk (25 empty-room frames, then 42 of
# motion, 5 cameras, 640x480 YUYV) and their ground truth, plus the rig.
mkdir -p "$work/share/in/frames"
if [[ -x "$bin/hullcap-board" ]]; then
  "$bin/hullcap-board" vivid-feed --render-to "$work/share/in/frames" --sequence linear_walk --empty 25 \
    --shared "${HULLCAP_SHARED_DIR:?}" --truth "$work/share/in/frames/truth.txt" 2>&1 | tail -2 || true
fi
cp "$src/data/rigs/paper-5cam.rig" "$work/share/in/paper-5cam.rig"

bash "$src/board/qemu/run-emulated-board.sh" --work "$work" --bin-dir "$bin" \
  --tests "${HULLCAP_BOARD_TESTS:-v4l2 can loop faults}" --seconds "$seconds" \
  --timeout "${HULLCAP_BOARD_TIMEOUT:-420}"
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
# Host side of test 3: hullcapd's angles (can-utils' recording, decoded with
# the DBC) against the ground truth of the frames vivid looped to it, before
# the first fault; test 4: degraded state and recovery as seen on the bus.
if [[ -f "$out/box.candump.log" ]]; then
  fault_start=$(sed -n 's/^fault: start at //p' "$out/box.events")
  /usr/bin/python3 "$src/board/qemu/check_can_log.py" --name box --log "$out/box.candump.log" \
    --emitted "$out/box.hullcapd-can.log" --until "${fault_start:-1e18}" --emitted-advisory \
    --dbc "$dbc" --csv "$out/box.decoded.csv" 2>&1 || status=1
  # The obe goal is judged only where the box runs near its real speed (KVM,
  # the same rule as run-emulated-board.sh); under TCG it is measured.
  measure_only=--measure-only
  accel=${HULLCAP_BOARD_ACCEL:-}
  if [[ -z "$accel" && -r /dev/kvm && -w /dev/kvm ]] && grep -qwE 'vmx|svm' /proc/cpuinfo; then accel=kvm; fi
  [[ "$accel" == kvm ]] && measure_only=""
  if [[ -s "$out/box.decoded.csv" ]]; then
    /usr/bin/python3 "$src/board/qemu/check_tracking.py" --decoded "$out/box.decoded.csv" \
      --feed-log "$out/box.feed.log" --truth "$work/share/in/frames/truth.txt" --pairs "$out/box.pairs.txt" \
      --tool "$bin/hullcap-board" --until "${fault_start:-1e18}" --min-pairs "${HULLCAP_BOARD_MIN_PAIRS:-5}" \
      $measure_only 2>&1 || status=1
  fi
  if grep -q "^fault: vcan0 down" "$out/box.events"; then
    /usr/bin/python3 "$src/board/qemu/check_faults.py" --out "$out" --dbc "$dbc" --name box 2>&1 || status=1
  fi
fi
echo "emulated board: console log and every recording in $work"
exit $status
