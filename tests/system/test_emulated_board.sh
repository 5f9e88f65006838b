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
# The host's reference for test 3: the same fitting as hullcapd (obe, 40 mm
# voxels, with the silhouette term as hullcapd's default fit.silhouettes) on the same
# sequence, every frame once, natively (hullcap eval; per-frame errors).
# Runs beside the VM.
host_eval_csv="$work/host-eval.csv"
rm -f "$host_eval_csv"
if [[ -x "$bin/hullcap" ]]; then
  nice "$bin/hullcap" eval --sequence linear_walk --voxel-mm 40 --mode obe \
    --csv "$host_eval_csv" > "$work/host-eval.log" 2>&1 &
  host_eval_pid=$!
fi

bash "$src/board/qemu/run-emulated-board.sh" --work "$work" --bin-dir "$bin" \
  --tests "${HULLCAP_BOARD_TESTS:-v4l2 can loop faults}" --seconds "$seconds" \
  --timeout "${HULLCAP_BOARD_TIMEOUT:-420}"
status=$?
[[ -n "${host_eval_pid:-}" ]] && wait "$host_eval_pid"
[[ $status -eq 77 ]] && exit 77
out="$work/share/out"
# Test 1 as the project's V4L2 backend reported it (one line per check).
[[ -f "$out/v4l2-check.log" ]] && sed 's/^/guest: /' "$out/v4l2-check.log"
dbc="$src/data/can/hullcap.dbc"
# Every host check's lines also go to host-checks.txt for the summary.
checks="$work/host-checks.txt"
: > "$checks"
check() { "$@" 2>&1 | tee -a "$checks"; return "${PIPESTATUS[0]}"; }
# Host side of test 2: can-utils' recording decoded with the project's DBC
# by python3-can + python3-canmatrix, compared with what the sender encoded.
if [[ -f "$out/can-demo.truth.csv" ]]; then
  check /usr/bin/python3 "$src/board/qemu/check_can_log.py" --name can-demo --log "$out/can-demo.candump.log" \
    --dbc "$dbc" --truth "$out/can-demo.truth.csv" --csv "$out/can-demo.decoded.csv" || status=1
fi
# Host side of test 3: hullcapd's angles (can-utils' recording, decoded with
# the DBC) against the ground truth of the frames vivid looped to it, before
# the first fault; test 4: degraded state and recovery as seen on the bus.
if [[ -f "$out/box.candump.log" ]]; then
  fault_start=$(sed -n 's/^fault: start at //p' "$out/box.events")
  # The whole recording against hullcapd's own log of what it sent: only
  # frames logged while vcan0 was down (between the guest's marker frames)
  # may be missing, as many cycles as hullcapd counted as dropped.
  check /usr/bin/python3 "$src/board/qemu/check_can_log.py" --name box --log "$out/box.candump.log" \
    --emitted "$out/box.hullcapd-can.log" --dbc "$dbc" --csv "$out/box.decoded.csv" || status=1
  # The posture error is measured against the obe goal and printed beside
  # the host's eval on the same frames, not asserted: under software
  # emulation single runs spread (vivid's frame drops, a re-initialisation
  # from a partial set). HULLCAP_BOARD_JUDGE_POSTURE=1 asserts it.
  measure_only=--measure-only
  [[ "${HULLCAP_BOARD_JUDGE_POSTURE:-0}" == 1 ]] && measure_only=
  host_eval_arg=()
  if [[ -s "$host_eval_csv" ]]; then
    host_eval_arg=(--host-eval "$host_eval_csv")
  elif [[ -x "$bin/hullcap" ]]; then
    echo "TRACK-CHECK host-eval NOT-CHECKED hullcap eval gave no per-frame errors: $(tail -1 "$work/host-eval.log" 2>/dev/null)" | tee -a "$checks"
  else
    echo "TRACK-CHECK host-eval NOT-CHECKED $bin/hullcap (with eval) not built: no host figure beside the box's" | tee -a "$checks"
  fi
  if [[ -s "$out/box.decoded.csv" ]]; then
    check /usr/bin/python3 "$src/board/qemu/check_tracking.py" --decoded "$out/box.decoded.csv" \
      --feed-log "$out/box.feed.log" --truth "$work/share/in/frames/truth.txt" --pairs "$out/box.pairs.txt" \
      --tool "$bin/hullcap-board" --until "${fault_start:-1e18}" --min-pairs "${HULLCAP_BOARD_MIN_PAIRS:-5}" \
      "${host_eval_arg[@]}" $measure_only || status=1
  fi
  if grep -q "^fault: vcan0 down" "$out/box.events"; then
    check /usr/bin/python3 "$src/board/qemu/check_faults.py" --out "$out" --dbc "$dbc" --name box || status=1
  fi
fi
# The result, honestly: what passed, failed, was measured only or could not
# be checked (each listed above with its reason).
count() { cat "$checks" "$work/console.log" 2>/dev/null | tr -d '\r' | grep -cE "$1"; }
echo "emulated board: checks passed $(count '^(HULLCAP-TEST [^ ]+|[A-Z]+-CHECK [^ ]+) PASS')," \
  "failed $(count '^(HULLCAP-TEST [^ ]+|[A-Z]+-CHECK [^ ]+) FAIL')," \
  "measured only $(count '^[A-Z]+-CHECK [^ ]+ MEASURED')," \
  "not checked $(count '^(HULLCAP-TEST [^ ]+ SKIP|[A-Z]+-CHECK [^ ]+ NOT-CHECKED)')" \
  "(exit $status)"
echo "emulated board: console log and every recording in $work"
exit $status
