#!/bin/bash
# `hullcap render` on a small studio folder (2 cameras, 3 frames, 20 empty
# frames): per-frame panels, contact sheet, threshold plots; bad input gets
# a one-line error and exit 2.
set -u
bin="${HULLCAP_BIN_DIR:?}/hullcap"
tmp="${HULLCAP_TEST_TMP:?}/render_cli.$$"
rm -rf "$tmp"; mkdir -p "$tmp"
trap 'rm -rf "$tmp"' EXIT
fail=0
check() { if ! eval "$1"; then echo "FAIL: $2"; fail=1; else echo "ok: $2"; fi; }

"$bin" studio --sequence linear_walk --frames 3 --cameras 0,4 --empty 20 --out "$tmp/s" > /dev/null 2> "$tmp/e"
check "[ $? -eq 0 ]" "studio folder rendered ($(head -c 200 "$tmp/e"))"
"$bin" render --studio "$tmp/s" --camera 0 --out "$tmp/r" > "$tmp/o" 2> "$tmp/e"
rc=$?
check "[ $rc -eq 0 ]" "render runs (exit $rc: $(head -c 300 "$tmp/e"))"
for f in frame_0000.png frame_0002.png contact_sheet.png thresholds_cam0.png thresholds_top.png; do
  check "[ -s '$tmp/r/$f' ]" "wrote $f"
done
"$bin" render --studio "$tmp/s" --camera 1 --masks truth --frames 1 --no-video --out "$tmp/r2" > /dev/null 2> "$tmp/e"
check "[ $? -eq 0 ] && [ -s '$tmp/r2/frame_0001.png' ] && [ ! -e '$tmp/r2/frame_0000.png' ]" "one frame, true masks, top camera"

printf 'frame,time_s,root_x\n0,0,1\n' > "$tmp/short.csv"
"$bin" render --studio "$tmp/s" --poses "$tmp/short.csv" --out "$tmp/bad" > /dev/null 2> "$tmp/e"
rc=$?
check "[ $rc -eq 2 ] && [ $(wc -l < "$tmp/e") -eq 1 ] && grep -q 'short.csv:line 1' '$tmp/e' && [ ! -e '$tmp/bad' ]" \
  "poses CSV without the DOF columns: exit 2, file and line named ($(cat "$tmp/e"))"
"$bin" render --studio "$tmp/nowhere" --out "$tmp/bad" > /dev/null 2> "$tmp/e"
check "[ $? -eq 2 ] && grep -q 'nowhere' '$tmp/e' && [ ! -e '$tmp/bad' ]" "missing studio folder: exit 2"
"$bin" render --studio "$tmp/s" --frames 7 --out "$tmp/bad" > /dev/null 2> "$tmp/e"
check "[ $? -eq 2 ] && grep -q 'frame 7' '$tmp/e'" "frame not in the folder: exit 2"
exit $fail
