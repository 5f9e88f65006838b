#!/bin/bash
# `hullcap studio` end to end: a cheap render (2 frames, 1 camera) writes
# every promised file; bad input gets a one-line error, exit 2, and leaves
# nothing behind.
set -u
bin="${HULLCAP_BIN_DIR:?}/hullcap"
tmp="${HULLCAP_TEST_TMP:?}/studio_cli.$$"
rm -rf "$tmp"; mkdir -p "$tmp"
trap 'rm -rf "$tmp"' EXIT
fail=0
check() { if ! eval "$1"; then echo "FAIL: $2"; fail=1; else echo "ok: $2"; fi; }

out="$tmp/run"
"$bin" studio --sequence run --frames 2 --cameras 0 --empty 3 --seed 7 --out "$out" > "$tmp/stdout" 2> "$tmp/stderr"
rc=$?
check "[ $rc -eq 0 ]" "studio renders (exit $rc: $(head -c 300 "$tmp/stderr"))"
for f in studio.json ground_truth.csv mesh.json mesh_vertices.f32 rig.rig contact_sheet.png contact_sheet_masks.png \
         cam0/frame_0000.png cam0/frame_0001.yuyv cam0/silhouette_0001.png cam0/shadow_0000.png cam0/empty.yuyv; do
  check "[ -s '$out/$f' ]" "wrote $f"
done
check "[ $(stat -c %s "$out/cam0/frame_0000.yuyv") -eq $((640*480*2)) ]" "YUYV frame is 640x480x2 bytes"
check "[ $(stat -c %s "$out/cam0/empty.yuyv") -eq $((3*640*480*2)) ]" "3 empty frames back to back"
check "[ $(wc -l < "$out/ground_truth.csv") -eq 3 ]" "ground truth: header + 2 frames"
check "head -1 '$out/ground_truth.csv' | grep -q 'frame,time_s,root_x,root_y,root_z,pelvis_rotation'" "ground truth names the DOF"
check "grep -q \"$out\" '$tmp/stdout'" "prints where it wrote"
check "[ ! -e '$out.tmp' ]" "no temporary folder left"

# Same seed, same bytes (a second run replaces the first output).
cp "$out/cam0/frame_0001.yuyv" "$tmp/first.yuyv"
"$bin" studio --sequence run --frames 2 --cameras 0 --empty 0 --seed 7 --out "$out" > /dev/null 2>&1
check "cmp -s '$tmp/first.yuyv' '$out/cam0/frame_0001.yuyv'" "deterministic for a seed"

# Bad input: exit 2, one line naming the place, nothing written.
expect_bad() {  # description, pattern, args...
  local what="$1" pattern="$2"; shift 2
  "$bin" studio "$@" > "$tmp/o" 2> "$tmp/e"
  local rc=$?
  check "[ $rc -eq 2 ]" "$what: exit 2 (got $rc)"
  check "[ $(wc -l < "$tmp/e") -eq 1 ]" "$what: one-line error"
  check "grep -q -- '$pattern' '$tmp/e'" "$what: error names '$pattern' ($(cat "$tmp/e"))"
  check "[ ! -e '$tmp/bad' ] && [ ! -e '$tmp/bad.tmp' ]" "$what: nothing written"
}
expect_bad "unknown sequence" "no_such_walk" --sequence no_such_walk --out "$tmp/bad"
printf 'hullcap-rig 1\nunits length=m image=px\ncamera c0\n  size 640 480\n  focal abc 1\n' > "$tmp/broken.rig"
expect_bad "malformed rig" "broken.rig" --sequence run --rig "$tmp/broken.rig" --out "$tmp/bad"
printf 'HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n' > "$tmp/broken.bvh"
expect_bad "malformed BVH" "broken.bvh" --motion "$tmp/broken.bvh" --out "$tmp/bad"
expect_bad "both inputs" "exactly one" --sequence run --motion x.bvh --out "$tmp/bad"
expect_bad "bad number" "frames" --sequence run --frames -3 --out "$tmp/bad"
expect_bad "unknown option" "--colour" --sequence run --colour red --out "$tmp/bad"
mkdir -p "$tmp/precious"; echo keep > "$tmp/precious/notes.txt"
"$bin" studio --sequence run --frames 1 --cameras 0 --empty 0 --out "$tmp/precious" > /dev/null 2> "$tmp/e"
rc=$?
check "[ $rc -eq 2 ] && [ -f '$tmp/precious/notes.txt' ]" "refuses to replace a folder that is not a studio output (exit $rc)"
exit $fail
